"""Prequential metrics of P(success) predictions (paper section 4, Tables 1 and 2).

Pure and incremental: feed ``(p_success or None, actual)`` in interaction order, the
prediction being the one made *before* the outcome was learned (prequential, "test then
train"). ``None`` means "no prediction" (the model was untrained or had one class): the
outcome is counted in ``n_outcomes`` but in no score — the paper's first interaction,
which is why it reports 670 of 999.

Conventions
-----------
* Predicted class: success iff ``p_success >= 0.5`` (a tie goes to success).
* Confusion matrix keys are *actual* then *predicted*: ``"FS"`` = actual failure,
  predicted success. Paper Table 1: FF 127, FS 231, SF 98, SS 543.
* Precision/recall are for the success class (paper 5.2: precision 543/774).
* Brier score = mean (p_success - y)^2 with y = 1 for success.
* Log loss = mean -[y log p + (1-y) log(1-p)], p clipped to [eps, 1-eps], eps = 1e-15.
* ECE = Σ_b (n_b/N) |mean(P̂_b) - R_b| over ``ece_bins`` equal-count bins of the predictions
  sorted by P̂ (the *mean* prediction per bin, the usual ECE; Table 2 reports the
  *median*). Computed over every prediction (no warm-up discarded), or over the last
  ``window`` of them; for the paper's view use :func:`calibration_table`.

Equal-count bins: N sorted predictions cut at ``b_i = floor(i N / k + 1/2)``, i = 0..k,
so bin sizes differ by at most one. For N = 899 (999 predictions minus the first 100)
this gives 90,90,90,90,90,89,90,90,90,90 — the paper's Table 2 pattern.

Memory: scores are running sums; ECE and the calibration table need the predictions
themselves, so ``PrequentialMetrics`` keeps them, packed and sorted by p: p (float64), y
(bool) and the arrival index (int32), 13 B a prediction (a list of Python floats and bools
costs ~40); with ``window=W`` at most 1.25 W of them (the predictor keeps
``METRICS_WINDOW`` = 100 000 per metrics: a long mission's memory stays flat).
"""

from __future__ import annotations

from imrisk.schemas.errors import SchemaError

import math
from array import array
from typing import Any, Sequence

import numpy as np

__all__ = [
    "MetricsInputError",
    "PrequentialMetrics",
    "METRICS_WINDOW",
    "equal_count_bounds",
    "expected_calibration_error",
    "calibration_table",
]

LOG_LOSS_EPS = 1e-15
#: The predictor's window: its Metrics' ECE and Table 2 are over the last 100 000 predictions
#: of a model (10 000 a bin), so its memory and each Metrics event's cost stay bounded.
METRICS_WINDOW = 100_000


class MetricsInputError(SchemaError, ValueError):
    """A prediction or outcome the metrics refuse; ``field`` and ``value`` say which."""

    def __init__(self, message: str, *, field: str, value: Any):
        SchemaError.__init__(self, message, reason="out_of_range", field=field, value=value)


def check_p(p: Any, field: str = "p_success") -> float:
    try:
        f = float(p)
    except (TypeError, ValueError):
        raise MetricsInputError("a probability must be a number", field=field, value=p) from None
    if not (0.0 <= f <= 1.0):  # also refuses NaN
        raise MetricsInputError("a probability must be in [0, 1]", field=field, value=p)
    return f


_CM_KEYS = {False: {False: "FF", True: "FS"}, True: {False: "SF", True: "SS"}}  # [actual][predicted]


def check_actual(a: Any) -> bool:
    if isinstance(a, (bool, np.bool_)):
        return bool(a)
    raise MetricsInputError("the outcome must be a bool (True = success)", field="actual", value=a)


def equal_count_bounds(n: int, n_bins: int) -> list[int]:
    """Cut points ``[b_0 = 0, ..., b_k = n]`` of ``n_bins`` equal-count bins (sizes differ by <= 1)."""
    if n_bins < 1:
        raise MetricsInputError("must be >= 1", field="n_bins", value=n_bins)
    if n < n_bins:
        raise MetricsInputError(f"need at least n_bins={n_bins} predictions", field="n", value=n)
    return [(2 * i * n + n_bins) // (2 * n_bins) for i in range(n_bins + 1)]


def _sorted(p: Sequence[float], y: Sequence[bool]) -> tuple[np.ndarray, np.ndarray]:
    pa = np.asarray(p, dtype=float)
    ya = np.asarray(y, dtype=bool)
    order = np.argsort(pa, kind="stable")  # ties keep arrival order
    return pa[order], ya[order]


def expected_calibration_error(p_success: Sequence[float], actual: Sequence[bool], n_bins: int = 10) -> float | None:
    """ECE over equal-count bins with the mean prediction per bin; None if fewer than ``n_bins``."""
    if len(p_success) != len(actual):
        raise MetricsInputError(f"lengths differ ({len(p_success)} vs {len(actual)})", field="actual", value=len(actual))
    if len(p_success) < n_bins:
        return None
    return _ece_sorted(*_sorted(p_success, actual), n_bins)


def _ece_sorted(ps: np.ndarray, ys: np.ndarray, n_bins: int) -> float | None:
    """`expected_calibration_error` of predictions already sorted by p (stable)."""
    if len(ps) < n_bins:
        return None
    b = equal_count_bounds(len(ps), n_bins)
    total = 0.0
    for lo, hi in zip(b[:-1], b[1:]):
        total += (hi - lo) * abs(float(ps[lo:hi].mean()) - float(ys[lo:hi].mean()))
    return total / len(ps)


def calibration_table(
    p_success_list: Sequence[float | None],
    actual_list: Sequence[bool],
    n_bins: int = 10,
    discard_first: int = 100,
) -> list[dict[str, Any]]:
    """The paper's Table 2.

    ``None`` entries (no prediction) are dropped first, then the first ``discard_first``
    predictions *in arrival order* (the initial learning phase). The rest are sorted by
    P̂(success) (stable) and cut into ``n_bins`` equal-count bins. Per bin (1-based
    ``bin``): ``lower``/``upper`` bounds of P̂ as the paper prints them (bin 1:
    ``[min, max]``, later bins ``(previous max, max]``; ``lower_inclusive`` says which),
    ``p_min``/``p_max``, ``n``, ``s`` (successes), ``median_p`` = M(P̂), ``rate`` = R = s/n
    (eq. 12) and ``delta`` = M(P̂) - R.
    """
    if len(p_success_list) != len(actual_list):
        raise MetricsInputError(f"lengths differ ({len(p_success_list)} vs {len(actual_list)})", field="actual_list", value=len(actual_list))
    if discard_first < 0:
        raise MetricsInputError("must be >= 0", field="discard_first", value=discard_first)
    pairs = [(check_p(p), check_actual(a)) for p, a in zip(p_success_list, actual_list) if p is not None]
    pairs = pairs[discard_first:]
    return _table([p for p, _ in pairs], [a for _, a in pairs], n_bins)


def _table(p: Sequence[float], y: Sequence[bool], n_bins: int) -> list[dict[str, Any]]:
    """`calibration_table` of predictions already checked, None-free and past the discard."""
    equal_count_bounds(len(p), n_bins)  # (refuses too few before sorting)
    return _table_sorted(*_sorted(p, y), n_bins)


def _table_sorted(ps: np.ndarray, ys: np.ndarray, n_bins: int) -> list[dict[str, Any]]:
    """`_table` of predictions already sorted by p (stable)."""
    b = equal_count_bounds(len(ps), n_bins)
    rows: list[dict[str, Any]] = []
    for i, (lo, hi) in enumerate(zip(b[:-1], b[1:])):
        bp, by = ps[lo:hi], ys[lo:hi]
        n = hi - lo
        s = int(by.sum())
        med = float(np.median(bp))
        rate = s / n
        rows.append(
            {
                "bin": i + 1,
                "lower": float(bp[0]) if i == 0 else rows[-1]["p_max"],
                "upper": float(bp[-1]),
                "lower_inclusive": i == 0,
                "p_min": float(bp[0]),
                "p_max": float(bp[-1]),
                "n": n,
                "s": s,
                "median_p": med,
                "rate": rate,
                "delta": med - rate,
            }
        )
    return rows


class PrequentialMetrics:
    """Running accuracy, confusion, precision/recall, Brier, log loss and ECE (module docstring).

    ``window``: ECE and the calibration table are over the last ``window`` predictions
    (None: over all of them); the running scores (accuracy, confusion, Brier, log loss) are
    always over every prediction. A window bounds what a long-running predictor keeps
    (at most 1.25 ``window`` predictions, 13 B each) and what each score costs (O(window)),
    whatever the mission's length; the scores over the window do not depend on when the
    kept predictions are compacted."""

    def __init__(self, *, ece_bins: int = 10, window: int | None = None) -> None:
        if ece_bins < 1:
            raise MetricsInputError("must be >= 1", field="ece_bins", value=ece_bins)
        if window is not None and (type(window) is not int or window < 1):
            raise MetricsInputError("must be an integer >= 1, or None", field="window", value=window)
        self.ece_bins = ece_bins
        self.window = window
        self.n_outcomes = 0
        self.n_predicted = 0
        self._correct = 0
        self._cm = {"FF": 0, "FS": 0, "SF": 0, "SS": 0}
        self._brier_sum = 0.0
        self._log_loss_sum = 0.0
        # the predictions kept, in the order a stable sort by p puts them: their arrival index
        # less ``_first`` (int32), p and y (13 B a prediction); the ones since the last score
        # wait in ``_p``/``_y`` (arrival order) and are merged in when a score is asked, so a
        # score costs O(n) contiguous work, not a sort and two gathers
        self._first = 0  # arrival index (among predictions) of the oldest kept
        self._p = array("d")
        self._y = bytearray()
        self._order = np.empty(0, dtype=np.int32)
        self._sp = np.empty(0, dtype=float)
        self._sy = np.empty(0, dtype=bool)

    def update(self, p_success: float | None, actual: bool) -> None:
        """Account one outcome and the prediction made before it (None = no prediction)."""
        y = actual if type(actual) is bool else check_actual(actual)
        if p_success is None:
            self.n_outcomes += 1
            return
        p = p_success if type(p_success) is float and 0.0 <= p_success <= 1.0 else check_p(p_success)
        self.n_outcomes += 1
        self.n_predicted += 1
        pred = p >= 0.5
        self._correct += pred == y
        self._cm[_CM_KEYS[y][pred]] += 1
        t = 1.0 if y else 0.0
        self._brier_sum += (p - t) ** 2
        pc = min(max(p, LOG_LOSS_EPS), 1.0 - LOG_LOSS_EPS)
        self._log_loss_sum -= math.log(pc) if y else math.log(1.0 - pc)
        self._p.append(p)
        self._y.append(y)
        w = self.window
        if w is not None and self.n_predicted - self._first >= w + max(1, w // 4):
            self._compact()

    def _compact(self) -> None:
        """Forget the kept predictions before the last ``window`` (amortised O(1) an update)."""
        self._merge()
        drop = len(self._order) - self.window
        keep = self._order >= drop
        self._order = self._order[keep] - np.int32(drop)
        self._sp, self._sy = self._sp[keep], self._sy[keep]
        self._first += drop

    # --------------------------------------------------------------- scores
    @property
    def confusion(self) -> dict[str, int]:
        """Actual→predicted counts ``{"FF", "FS", "SF", "SS"}`` (a copy)."""
        return dict(self._cm)

    @property
    def accuracy(self) -> float | None:
        return self._correct / self.n_predicted if self.n_predicted else None

    @property
    def precision_success(self) -> float | None:
        d = self._cm["SS"] + self._cm["FS"]
        return self._cm["SS"] / d if d else None

    @property
    def recall_success(self) -> float | None:
        d = self._cm["SS"] + self._cm["SF"]
        return self._cm["SS"] / d if d else None

    @property
    def brier(self) -> float | None:
        return self._brier_sum / self.n_predicted if self.n_predicted else None

    @property
    def log_loss(self) -> float | None:
        return self._log_loss_sum / self.n_predicted if self.n_predicted else None

    def _merge(self) -> None:
        """Merge the waiting predictions into the sorted arrays: sorted (stable) among
        themselves, then inserted after their equals, which is the order
        ``np.argsort(p, kind="stable")`` of all of them gives (ties in arrival order)."""
        if not self._p:
            return
        n_old = len(self._order)
        n = n_old + len(self._p)
        pn = np.array(self._p, dtype=float)  # copies: no view left holding the buffers
        yn = np.array(self._y, dtype=bool)
        self._p, self._y = array("d"), bytearray()
        s = np.argsort(pn, kind="stable")
        pn, yn = pn[s], yn[s]
        at = np.searchsorted(self._sp, pn, side="right")
        self._order = np.insert(self._order, at, np.arange(n_old, n, dtype=np.int32)[s])
        self._sp = np.insert(self._sp, at, pn)
        self._sy = np.insert(self._sy, at, yn)

    def _start(self, discard_first: int = 0) -> int:
        """The arrival index the scores start from: past ``discard_first`` and in the window."""
        w = self.n_predicted - self.window if self.window is not None else 0
        return max(discard_first, w, 0)

    def _by_p(self, discard_first: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """The predictions from arrival ``_start(discard_first)`` on, and their outcomes, in
        the order ``np.argsort(p, kind="stable")`` of just those gives (read-only arrays)."""
        self._merge()
        local = self._start(discard_first) - self._first
        if local <= 0:
            return self._sp, self._sy
        keep = self._order >= local
        return self._sp[keep], self._sy[keep]

    @property
    def ece(self) -> float | None:
        return _ece_sorted(*self._by_p(), self.ece_bins)

    def calibration_table(self, n_bins: int = 10, discard_first: int = 100) -> list[dict[str, Any]]:
        """Table 2 over the predictions seen so far, or the last ``window`` of them (see
        :func:`calibration_table`; the predictions kept are checked and never None)."""
        if discard_first < 0:
            raise MetricsInputError("must be >= 0", field="discard_first", value=discard_first)
        equal_count_bounds(max(0, self.n_predicted - self._start(discard_first)), n_bins)  # refuses too few
        return _table_sorted(*self._by_p(discard_first), n_bins)

    def snapshot(self) -> dict[str, Any]:
        """Plain dict; keys follow the ``Metrics`` event (``cm_fs`` = actual F, predicted S)."""
        cm = self._cm
        return {
            "n_outcomes": self.n_outcomes,
            "n_predicted": self.n_predicted,
            "accuracy": self.accuracy,
            "precision_success": self.precision_success,
            "recall_success": self.recall_success,
            "brier": self.brier,
            "log_loss": self.log_loss,
            "ece": self.ece,
            "cm_ff": cm["FF"],
            "cm_fs": cm["FS"],
            "cm_sf": cm["SF"],
            "cm_ss": cm["SS"],
        }
