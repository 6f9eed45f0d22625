"""The risk model: river's Gaussian Naive Bayes over the 6-DOF pose sigma (paper eq. 2-4).

``RiskModel`` learns ``P(success | sigma)`` online, one outcome at a time, and answers
before each task. Everything here is pure: no bus, no files, no clock.

Guarantees
----------
* **Learning is river's.** ``learn_one`` calls ``river.naive_bayes.GaussianNB.learn_one``
  with the six features in the fixed order of :data:`FEATURES`; the per-class running
  means, M2 sums (``Var._S``) and class counts are river's own objects.
* **The fast path is river's arithmetic.** ``predict_proba_one`` does not call river's
  ``predict_proba_one`` (~150 µs, two thirds in ``scipy.special.logsumexp`` call
  overhead) but repeats its exact float operations in the same order from cached
  per-class ``(mean, sqrt(S / n))`` pairs: ``log(1e-9 + pdf)`` per feature (ddof = 0, a
  zero variance gives pdf 0), plain left-to-right summation (Python 3.11 ``sum``), prior
  ``log(count / total)``, and scipy's two-element logsumexp branch (max, ``np.exp``,
  ``np.log1p``, the tie case ``log(2)``). The test suite compares it with river
  bit for bit (``==``, |Δp| = 0) over random streams; see ``tests/test_model_equivalence.py``.
* **No invented numbers.** ``predict_proba_one`` returns ``None`` while the model is
  ``"untrained"`` (river answers ``{}``) or ``"one_class"`` (river answers ``{c: 1.0}``
  for the only class seen: a certainty learned from no contrast at all). ``status``
  says which. ``river_compatible_proba_one`` reproduces river's answer in every state.
* **Probabilities are river's, unnormalised by us.** ``p[True]`` and ``p[False]`` are
  each ``exp(jll_c - lse)``; they sum to 1 within a few ulps, not exactly. Use
  ``p[False]`` as P(failure), not ``1 - p[True]``, when bit-equality with river matters.
* **Inputs are never mutated**; a sigma is a mapping with exactly the six names or a
  length-6 sequence (tuple, list, numpy array) in :data:`FEATURES` order, every value
  finite and >= 0 (a standard deviation). Anything else raises :class:`ModelInputError`.

Out-of-distribution (OOD) score
-------------------------------
The GNB is generative, so it has an evidence ``log p(sigma) = logsumexp_c(log P(c) +
Σ_f log(1e-9 + pdf_cf(sigma_f)))`` (:meth:`RiskModel.log_evidence`; the 1e-9 floor is
river's, so each feature contributes at least ``log 1e-9 ≈ -20.7``).
:meth:`RiskModel.ood_score` standardises it against the running mean and standard
deviation of the evidence that each *learned* sample had under the model just before it
was learned (prequential: a sample never scores itself)::

    ood_score = (mean_ref - log_evidence(sigma)) / std_ref

i.e. "how many reference standard deviations less likely than the detections this
model has learned from". Reference values are collected only once the model has seen
both classes and ``ood_warmup`` outcomes (the first models are too narrow to be a
reference); the score is ``None`` until ``ood_min_reference`` values exist. The flag is
``ood_score > ood_threshold`` (default 4.0; the in-distribution false-flag rate measured
on eq.-8 data is in ``tests/test_model_ood.py``). The evidence is skewed (a long tail on
the unlikely side), so the score is a ranking with a practical threshold, not a
calibrated p-value.

What OOD can and cannot see: it looks at sigma only. A detection whose sigma is far
outside anything learned (e.g. 10× larger) is flagged. But the paper's Dataset 2 failure
(section 5.4) was a *biased mean with a tight spread*: the detector was precise but
wrong, so its sigma is small and sits inside the learned range; the evidence is
ordinary and it is NOT flagged (a test pins this limit). Catching that needs ground truth
or an independent pose check, not this score.

Snapshots
---------
``to_state()`` is a JSON-serialisable dict with every float as ``float.hex`` (exact);
``RiskModel.from_state(d)`` rebuilds river's objects from it and predicts bit-identically,
and keeps learning identically. Pickle round-trips too (river's objects are pickled; the
fast-path cache is rebuilt on load).
"""

from __future__ import annotations

from imrisk.schemas.errors import SchemaError

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
from river import naive_bayes, proba

__all__ = [
    "FEATURES",
    "STATUS_OK",
    "STATUS_UNTRAINED",
    "STATUS_ONE_CLASS",
    "ModelInputError",
    "Assessment",
    "RiskModel",
    "as_features",
]

#: Feature names, in the order river sees them (units in the names: metres, radians).
FEATURES: tuple[str, ...] = (
    "sigma_x_m",
    "sigma_y_m",
    "sigma_z_m",
    "sigma_roll_rad",
    "sigma_pitch_rad",
    "sigma_yaw_rad",
)

STATUS_OK = "ok"
STATUS_UNTRAINED = "untrained"
STATUS_ONE_CLASS = "one_class"

STATE_FORMAT = "imrisk.consumers.model.RiskModel"
STATE_VERSION = 1

# river/naive_bayes/gaussian.py: _PDF_EPS = 10e-10 (== 1e-9), and its log.
_PDF_EPS = 10e-10
_LOG_PDF_EPS = math.log(_PDF_EPS)
# river/utils/math.py norm_pdf divides by math.sqrt(2.0 * math.pi).
_SQRT_TAU = math.sqrt(2.0 * math.pi)
_NP_LOG2 = float(np.log(2.0))
_NP_EXP = np.exp
_NP_LOG1P = np.log1p
_ISFINITE = math.isfinite


class ModelInputError(SchemaError, ValueError):
    """A sigma or label the model refuses (never learned from, never predicted on).

    The project's error shape: ``reason`` (snake_case counter key), ``field`` (the
    feature or argument at fault) and ``value``; the message shows both.
    """

    def __init__(self, message: str, *, reason: str, field: str = "", value: Any = None):
        SchemaError.__init__(self, message, reason=reason, field=field, value=value)


def _check_value(name: str, v: Any) -> float:
    try:
        f = float(v)
    except (TypeError, ValueError):
        raise ModelInputError("a sigma component must be a real number", reason="wrong_type", field=name, value=v) from None
    if not _ISFINITE(f):
        raise ModelInputError("a sigma component must be finite", reason="non_finite", field=name, value=v)
    if f < 0.0:
        raise ModelInputError("a standard deviation cannot be negative", reason="negative_sigma", field=name, value=v)
    return f


def as_features(sigma: Mapping[str, float] | Sequence[float]) -> list[float]:
    """Validate a sigma and return its six values as floats in :data:`FEATURES` order.

    Accepts a mapping with exactly the six names (extra or missing names are refused:
    a missing sigma component is not "zero uncertainty") or a length-6 sequence.
    The input is not modified.
    """
    if isinstance(sigma, Mapping):
        if len(sigma) != 6 or any(k not in sigma for k in FEATURES):
            missing = [k for k in FEATURES if k not in sigma]
            extra = [k for k in sigma if k not in FEATURES]
            raise ModelInputError(
                f"sigma needs exactly {list(FEATURES)}; missing {missing}, unexpected {extra}",
                reason="missing_field" if missing else "unexpected_field",
                field=(missing or extra)[0] if (missing or extra) else "sigma",
                value=sorted(map(str, sigma)),
            )
        return [_check_value(k, sigma[k]) for k in FEATURES]
    if isinstance(sigma, (str, bytes)):
        raise ModelInputError("sigma must be a mapping or a sequence of 6 numbers", reason="wrong_type", field="sigma", value=sigma)
    try:
        n = len(sigma)  # type: ignore[arg-type]
    except TypeError:
        raise ModelInputError("sigma must be a mapping or a sequence of 6 numbers", reason="wrong_type", field="sigma", value=sigma) from None
    if n != 6:
        raise ModelInputError(f"sigma has 6 components {list(FEATURES)}, got {n}", reason="wrong_length", field="sigma", value=n)
    return [_check_value(k, v) for k, v in zip(FEATURES, sigma)]


def _check_label(success: Any) -> bool:
    if isinstance(success, (bool, np.bool_)):
        return bool(success)
    raise ModelInputError("the outcome must be a bool (True = success, False = failure)", reason="wrong_type", field="success", value=success)


@dataclass(frozen=True, slots=True)
class Assessment:
    """Everything the predictor knows about one sigma, computed in one pass.

    ``status``: "ok" | "untrained" | "one_class". ``p_success``/``p_failure`` are None
    unless status is "ok". ``log_evidence`` is None only when untrained. ``ood_score`` is
    None until the OOD reference is ready; ``ood_flag`` is then False.
    ``model_version``: outcomes learned before this assessment.
    """

    status: str
    model_version: int
    p_success: float | None
    p_failure: float | None
    log_evidence: float | None
    ood_score: float | None
    ood_flag: bool


def _hex(x: float) -> str:
    return float(x).hex()


def _unhex(s: str) -> float:
    return float.fromhex(s)


class RiskModel:
    """Online P(success | sigma) with river's GaussianNB; see the module docstring.

    Parameters
    ----------
    ood_threshold
        Flag when ``ood_score`` exceeds this (reference standard deviations). Default 4.0.
    ood_warmup
        Outcomes learned before the OOD reference starts collecting. Default 50.
    ood_min_reference
        Reference values needed before ``ood_score`` is defined. Default 30.
    """

    def __init__(self, *, ood_threshold: float = 4.0, ood_warmup: int = 50, ood_min_reference: int = 30) -> None:
        if not (_ISFINITE(float(ood_threshold)) and ood_threshold > 0):
            raise ModelInputError("must be a finite number > 0", reason="out_of_range", field="ood_threshold", value=ood_threshold)
        if int(ood_warmup) != ood_warmup or ood_warmup < 0:
            raise ModelInputError("must be an integer >= 0", reason="out_of_range", field="ood_warmup", value=ood_warmup)
        if int(ood_min_reference) != ood_min_reference or ood_min_reference < 2:
            raise ModelInputError("must be an integer >= 2", reason="out_of_range", field="ood_min_reference", value=ood_min_reference)
        self.ood_threshold = float(ood_threshold)
        self.ood_warmup = int(ood_warmup)
        self.ood_min_reference = int(ood_min_reference)
        self._gnb = naive_bayes.GaussianNB()
        # OOD reference: Welford over pre-learn log evidence.
        self._ref_n = 0
        self._ref_mean = 0.0
        self._ref_m2 = 0.0
        self._rebuild_cache()

    # ------------------------------------------------------------------ cache
    def _rebuild_cache(self) -> None:
        """Recompute the fast-path cache from river's objects (after load/restore)."""
        self._labels: list[bool] = []
        self._log_prior: list[float] = []
        self._params: list[list[tuple[float, float] | None]] = []
        for c in self._gnb.class_counts:
            self._labels.append(c)
            self._params.append(self._class_params(c))
        self._refresh_priors()

    def _class_params(self, c: bool) -> list[tuple[float, float] | None]:
        # Mirrors river.proba.Gaussian.__call__: n > ddof, variance = S / (n - ddof) > 0.
        gs = self._gnb.gaussians.get(c, {})
        out: list[tuple[float, float] | None] = []
        for name in FEATURES:
            g = gs.get(name)
            if g is None:
                out.append(None)
                continue
            var = g._var
            n = var.mean.n
            if n > var.ddof:
                variance = var._S / (n - var.ddof)
                if variance > 0.0:
                    out.append((var.mean._mean, math.sqrt(variance)))
                    continue
            out.append(None)
        return out

    def _refresh_priors(self) -> None:
        counts = self._gnb.class_counts
        total = sum(counts.values())
        self._log_prior = [math.log(counts[c] / total) for c in self._labels]

    # --------------------------------------------------------------- learning
    @property
    def version(self) -> int:
        """Number of outcomes learned so far."""
        return int(sum(self._gnb.class_counts.values()))

    @property
    def class_counts(self) -> dict[bool, int]:
        """Outcomes learned per label (a copy)."""
        return {c: int(n) for c, n in self._gnb.class_counts.items()}

    @property
    def status(self) -> str:
        """"untrained" (nothing learned), "one_class" (one label seen) or "ok"."""
        k = len(self._labels)
        return STATUS_UNTRAINED if k == 0 else (STATUS_ONE_CLASS if k == 1 else STATUS_OK)

    def learn_one(self, sigma: Mapping[str, float] | Sequence[float], success: bool) -> None:
        """Learn one outcome (eq. 4) through river's ``GaussianNB.learn_one``.

        Validates first: a refused input leaves the model unchanged. Before learning, the
        sample's log evidence under the current model feeds the OOD reference (once the
        model has both classes and ``ood_warmup`` outcomes).
        """
        xs = as_features(sigma)
        y = _check_label(success)
        if len(self._labels) == 2 and self.version >= self.ood_warmup:
            le = self._lse(self._jll(xs))
            self._ref_n += 1
            d = le - self._ref_mean
            self._ref_mean += d / self._ref_n
            self._ref_m2 += d * (le - self._ref_mean)
        self._gnb.learn_one(dict(zip(FEATURES, xs)), y)
        if y not in self._labels:
            self._labels.append(y)
            self._params.append(self._class_params(y))
        else:
            self._params[self._labels.index(y)] = self._class_params(y)
        self._refresh_priors()

    # -------------------------------------------------------------- fast path
    def _jll(self, xs: list[float]) -> list[float]:
        # river: log(p_class(c)) + sum(log(1e-9 + pdf_cf(x_f)) for f in x), per class in
        # class_counts order; sum() in 3.11 is plain left-to-right float addition.
        out = []
        log = math.log
        exp = math.exp
        for lp, params in zip(self._log_prior, self._params):
            s = 0.0
            for x, p in zip(xs, params):
                if p is None:
                    s += _LOG_PDF_EPS
                else:
                    z = (x - p[0]) / p[1]
                    s += log(_PDF_EPS + exp(-0.5 * z * z) / _SQRT_TAU / p[1])
            out.append(lp + s)
        return out

    @staticmethod
    def _lse(jll: list[float]) -> float:
        # scipy.special.logsumexp on a 1-d array, specialised to 1 or 2 finite entries:
        # a_max = max; the max entries are taken out and counted (m); s = sum(exp(a - a_max))
        # over the rest / m; out = log1p(s) + log(m) + a_max.
        if len(jll) == 1:
            return jll[0]
        a, b = jll
        if a == b:
            return 0.0 + _NP_LOG2 + a
        if a > b:
            return float(_NP_LOG1P(_NP_EXP(b - a))) + a
        return float(_NP_LOG1P(_NP_EXP(a - b))) + b

    def river_compatible_proba_one(self, sigma: Mapping[str, float] | Sequence[float]) -> dict[bool, float]:
        """Exactly what river's ``predict_proba_one`` returns, in every state.

        ``{}`` when untrained, ``{c: 1.0}`` with one class seen, else both labels. Keys in
        river's order (first label seen first). Prefer :meth:`predict_proba_one`.
        """
        xs = as_features(sigma)
        if not self._labels:
            return {}
        jll = self._jll(xs)
        lse = self._lse(jll)
        return {c: math.exp(j - lse) for c, j in zip(self._labels, jll)}

    def predict_proba_one(self, sigma: Mapping[str, float] | Sequence[float]) -> dict[bool, float] | None:
        """``{True: P(success), False: P(failure)}`` (eq. 3), bit-identical to river.

        ``None`` means "no honest number yet": status is "untrained" or "one_class".
        """
        xs = as_features(sigma)
        if len(self._labels) != 2:
            return None
        jll = self._jll(xs)
        lse = self._lse(jll)
        p = {c: math.exp(j - lse) for c, j in zip(self._labels, jll)}
        return {True: p[True], False: p[False]}

    def river_predict_proba_one(self, sigma: Mapping[str, float] | Sequence[float]) -> dict[bool, float]:
        """The slow reference: river's own ``predict_proba_one`` on the wrapped GNB."""
        return self._gnb.predict_proba_one(dict(zip(FEATURES, as_features(sigma))))

    # --------------------------------------------------------------- evidence
    def log_evidence(self, sigma: Mapping[str, float] | Sequence[float]) -> float | None:
        """``log p(sigma)`` under the GNB (with river's 1e-9 pdf floor); None if untrained."""
        xs = as_features(sigma)
        if not self._labels:
            return None
        return self._lse(self._jll(xs))

    @property
    def ood_reference(self) -> dict[str, float | int]:
        """The running reference: ``n``, ``mean`` and ``std`` of learned log evidence."""
        std = math.sqrt(self._ref_m2 / (self._ref_n - 1)) if self._ref_n > 1 else 0.0
        return {"n": self._ref_n, "mean": self._ref_mean, "std": std}

    def _score(self, le: float) -> float | None:
        if self._ref_n < self.ood_min_reference:
            return None
        std = math.sqrt(self._ref_m2 / (self._ref_n - 1))
        if std <= 0.0:
            return None
        return (self._ref_mean - le) / std

    def ood_score(self, sigma: Mapping[str, float] | Sequence[float]) -> float | None:
        """Standardised negative log evidence (module docstring); None until referenced."""
        le = self.log_evidence(sigma)
        return None if le is None else self._score(le)

    def is_ood(self, sigma: Mapping[str, float] | Sequence[float]) -> bool:
        """``ood_score > ood_threshold``; False while the score is undefined."""
        s = self.ood_score(sigma)
        return s is not None and s > self.ood_threshold

    def assess(self, sigma: Mapping[str, float] | Sequence[float]) -> Assessment:
        """Probabilities, evidence and OOD for one sigma in one pass (same numbers as above)."""
        xs = as_features(sigma)
        v = self.version
        if not self._labels:
            return Assessment(STATUS_UNTRAINED, v, None, None, None, None, False)
        jll = self._jll(xs)
        lse = self._lse(jll)
        score = self._score(lse)
        flag = score is not None and score > self.ood_threshold
        if len(self._labels) != 2:
            return Assessment(STATUS_ONE_CLASS, v, None, None, lse, score, flag)
        p = {c: math.exp(j - lse) for c, j in zip(self._labels, jll)}
        return Assessment(STATUS_OK, v, p[True], p[False], lse, score, flag)

    # -------------------------------------------------------------- snapshots
    def to_state(self) -> dict:
        """A JSON-serialisable, exact snapshot (floats as ``float.hex``)."""
        classes = []
        for c, count in self._gnb.class_counts.items():
            feats = {}
            for name, g in self._gnb.gaussians.get(c, {}).items():
                var = g._var
                feats[name] = {"n": _hex(var.mean.n), "mean": _hex(var.mean._mean), "S": _hex(var._S), "ddof": int(var.ddof)}
            classes.append({"label": bool(c), "count": int(count), "features": feats})
        return {
            "format": STATE_FORMAT,
            "state_version": STATE_VERSION,
            "classes": classes,
            "ood": {
                "threshold": _hex(self.ood_threshold),
                "warmup": self.ood_warmup,
                "min_reference": self.ood_min_reference,
                "ref_n": self._ref_n,
                "ref_mean": _hex(self._ref_mean),
                "ref_m2": _hex(self._ref_m2),
            },
        }

    @classmethod
    def from_state(cls, state: Mapping[str, Any]) -> "RiskModel":
        """Rebuild a model from :meth:`to_state`; predictions and further learning are identical."""
        if state.get("format") != STATE_FORMAT:
            raise ModelInputError("not a RiskModel snapshot", reason="unknown_kind", field="format", value=state.get("format"))
        if state.get("state_version") != STATE_VERSION:
            raise ModelInputError(f"supported: {STATE_VERSION}", reason="unknown_version", field="state_version", value=state.get("state_version"))
        ood = state["ood"]
        m = cls(ood_threshold=_unhex(ood["threshold"]), ood_warmup=ood["warmup"], ood_min_reference=ood["min_reference"])
        gnb = m._gnb
        for cl in state["classes"]:
            label = _check_label(cl["label"])
            count = cl["count"]
            if int(count) != count or count < 1:
                raise ModelInputError("a class count is an integer >= 1", reason="out_of_range", field="count", value=count)
            gnb.class_counts[label] = int(count)
            for name, f in cl["features"].items():
                g = proba.Gaussian()
                g._var.ddof = int(f["ddof"])
                g._var.mean.n = _unhex(f["n"])
                g._var.mean._mean = _unhex(f["mean"])
                g._var._S = _unhex(f["S"])
                gnb.gaussians[label][name] = g
        m._ref_n = int(ood["ref_n"])
        m._ref_mean = _unhex(ood["ref_mean"])
        m._ref_m2 = _unhex(ood["ref_m2"])
        m._rebuild_cache()
        return m

    def __getstate__(self) -> dict:
        d = self.__dict__.copy()
        for k in ("_labels", "_log_prior", "_params"):
            d.pop(k, None)
        return d

    def __setstate__(self, d: dict) -> None:
        self.__dict__.update(d)
        self._rebuild_cache()

    def __repr__(self) -> str:
        return f"RiskModel(status={self.status!r}, version={self.version}, class_counts={self.class_counts})"
