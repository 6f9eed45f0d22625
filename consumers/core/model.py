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
  ``log(count / total)``, and scipy's two-element logsumexp branch (max, ``exp``,
  ``log1p``, the tie case ``log(2)``), with the C library's ``exp``/``log1p``. Those are
  the ones numpy calls on any x86-64 without AVX-512. On an AVX-512 host, numpy 2.x (and so
  river) uses vector versions that differ in the last bit, so there river's own numbers
  are host-dependent and these are not: a replay rebuilds the same bits on every machine.
  The test suite compares it with river bit for bit (``==``, |Δp| = 0) over random
  streams, with numpy's AVX-512 paths off (``tests/conftest.py``); see
  ``tests/test_model_equivalence.py``.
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

Out-of-distribution (OOD): two tests, one flag
----------------------------------------------
A detection can be unlike what a model learned from in two directions, and each has
its own test. ``ood_flag`` is set when either fires; :attr:`Assessment.ood_reason` (and
so the Prediction's ``reason``) names which.

**Evidence test (high side: sigma unlikely, e.g. far too large).** The GNB is
generative, so it has an evidence ``log p(sigma) = logsumexp_c(log P(c) +
Σ_f log(1e-9 + pdf_cf(sigma_f)))`` (:meth:`RiskModel.log_evidence`; the 1e-9 floor is
river's, so each feature contributes at least ``log 1e-9 ≈ -20.7``).
:meth:`RiskModel.evidence_score` standardises it against the running mean and standard
deviation of the evidence that each *learned* sample had under the model just before it
was learned (prequential: a sample never scores itself)::

    evidence_score = (mean_ref - log_evidence(sigma)) / std_ref

i.e. "how many reference standard deviations less likely than the detections this
model has learned from". Reference values are collected only once the model has seen
both classes and ``ood_warmup`` outcomes (the first models are too narrow to be a
reference); the score is ``None`` until ``ood_min_reference`` values exist. It fires
when ``evidence_score > ood_threshold`` (default 4.0). The evidence is skewed (a long
tail on the unlikely side), so this is a ranking with a practical threshold, not a
calibrated p-value.

The evidence test cannot see the paper's Dataset 2 failure (section 5.4): a detector
that is precise but wrong (biased mean, tight spread) reports a *small* sigma, and a
small sigma is high density under the learned Gaussians (eq.-8 sigma is half-normal,
densest at 0): its evidence is ordinary.

**Precision test (low side: sigma smaller than learned on every axis at once).** The
model keeps, per axis, the empirical distribution of every sigma it has learned from
(:class:`~imrisk.consumers.core.sigma_histogram.SigmaHistogram`: fixed log-spaced bins,
integer counts, part of the fold). For a query, with ``F_k`` the smoothed empirical CDF
of axis ``k``::

    m = max_k F_k(sigma_k)        precision_p = m ** 6

``precision_p`` is the probability that a detection like the learned ones has *all six*
components at or below their ``m``-quantile, assuming the six are independent (naive
Bayes' own assumption; true for eq. 8). Under that assumption it is uniform on [0, 1]
for in-distribution detections, so the flag ``precision_p < ood_precision_alpha``
(default 1e-3) has a false-flag rate of about ``ood_precision_alpha``. The default
candidate sets of :func:`~imrisk.producers.perception.generate_candidates` give
``F ≈ 0.11`` (xyz) and ``≈ 0.2`` (rpy), so ``precision_p ≈ 1e-4`` (measured: at most
6e-4). The p-value is ``None`` until ``ood_precision_min_n`` outcomes are learned
(default 80: when the evidence score becomes defined with the default warm-up).
Measured rates are in ``tests/test_model_ood.py``.

Limits of the precision test: it says "more precise than anything learned", not
"wrong"; a genuinely better sensor is flagged too, until its outcomes are learned (then
its sigma is in the histogram and the flag stops: for the default candidate sets half
of them are unflagged after about ``0.22 n`` such outcomes, n = outcomes learned before
them). Correlated axes (one scale factor driving all six, as a distance-dependent
detector might) break the independence behind ``m ** 6``: with fully correlated axes
the false-flag rate is ``alpha ** (1/6)`` (32 % at 1e-3; a test pins this limit).

**One score.** ``ood_score`` (:meth:`RiskModel.ood_score`, the Prediction's field) is
the larger of the two on one scale: the evidence score (reference standard deviations)
and the precision p-value as a standard-normal quantile, ``precision_z =
scipy.stats.norm.isf(precision_p)`` (computed as ``-scipy.special.ndtri(p)``, the same
function). ``None`` while neither is defined. Each test keeps its own threshold
(evidence ``> 4.0``; precision ``p < 1e-3``, i.e. ``precision_z > 3.09``), so use
``ood_flag``, not a threshold on ``ood_score``, to decide.

Snapshots
---------
``to_state()`` is a JSON-serialisable dict with every float as ``float.hex`` (exact);
``RiskModel.from_state(d)`` rebuilds river's objects from it and predicts bit-identically,
and keeps learning identically; the sigma histogram is integer counts (exact). Snapshots
of state_version 1 (before the precision test) are refused: they lack the histogram, so
rebuild the model from the log instead. Pickle round-trips too (river's objects are
pickled; the fast-path cache is rebuilt on load).
"""

from __future__ import annotations

from imrisk.schemas.errors import SchemaError
from imrisk.schemas.fastinit import written_out_init
from imrisk.schemas.vocabulary import SIGMA_NAMES

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
from river import naive_bayes, proba
from scipy.special import ndtri

from imrisk.consumers.core.sigma_histogram import SigmaHistogram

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

#: Feature names, in the order river sees them: the contract's σ names.
FEATURES: tuple[str, ...] = SIGMA_NAMES

STATUS_OK = "ok"
STATUS_UNTRAINED = "untrained"
STATUS_ONE_CLASS = "one_class"

STATE_FORMAT = "imrisk.consumers.core.model.RiskModel"
STATE_VERSION = 2  # 2: the sigma histogram and precision-test parameters

# river/naive_bayes/gaussian.py: _PDF_EPS = 10e-10 (== 1e-9), and its log.
_PDF_EPS = 10e-10
_LOG_PDF_EPS = math.log(_PDF_EPS)
# river/utils/math.py norm_pdf divides by math.sqrt(2.0 * math.pi).
_SQRT_TAU = math.sqrt(2.0 * math.pi)
# scipy's logsumexp takes exp and log1p from numpy. On x86-64 without AVX-512 those are the C
# library's, and the same as math's. On an AVX-512 machine numpy 2.x uses its own vector
# exp/log1p, which differ in the last bit for ~5 % of arguments. So the same fold gave other
# bits there, and a replay on another host did not rebuild the same numbers. These are the
# C library's on every machine: the numbers of every non-AVX-512 host, everywhere
# (tests/test_model_equivalence.py compares with river under numpy without its AVX-512
# paths, as tests/conftest.py runs it).
_LOG2 = math.log(2.0)
_EXP = math.exp
_LOG1P = math.log1p
_ISFINITE = math.isfinite
_INF = math.inf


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
    if type(sigma) is tuple and len(sigma) == 6:  # a Detection's sigma: six floats, each checked as below
        x0, x1, x2, x3, x4, x5 = sigma
        if (type(x0) is float and type(x1) is float and type(x2) is float and type(x3) is float
                and type(x4) is float and type(x5) is float and 0.0 <= x0 < _INF and 0.0 <= x1 < _INF
                and 0.0 <= x2 < _INF and 0.0 <= x3 < _INF and 0.0 <= x4 < _INF and 0.0 <= x5 < _INF):
            return [x0, x1, x2, x3, x4, x5]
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


@written_out_init  # one a prediction
@dataclass(frozen=True, slots=True)
class Assessment:
    """Everything the predictor knows about one sigma, computed in one pass.

    ``status``: "ok" | "untrained" | "one_class". ``p_success``/``p_failure`` are None
    unless status is "ok". ``log_evidence`` is None only when untrained.
    ``model_version``: outcomes learned before this assessment.

    OOD (module docstring): ``ood_evidence_score`` (None until the evidence reference is
    ready), ``ood_precision_p`` (None until ``ood_precision_min_n`` outcomes are learned),
    ``ood_score`` the larger of the evidence score and ``norm.isf(ood_precision_p)`` (None
    while both are), ``ood_flag`` set when either test fires, ``ood_tests`` the tests
    that fired (``"evidence"``, ``"precision"``), ``ood_reason`` them in words ("" if none).
    """

    status: str
    model_version: int
    p_success: float | None
    p_failure: float | None
    log_evidence: float | None
    ood_score: float | None
    ood_flag: bool
    ood_evidence_score: float | None = None
    ood_precision_p: float | None = None
    ood_tests: tuple[str, ...] = ()
    ood_reason: str = ""


def _hex(x: float) -> str:
    return float(x).hex()


def _unhex(s: str) -> float:
    return float.fromhex(s)


class RiskModel:
    """Online P(success | sigma) with river's GaussianNB; see the module docstring.

    Parameters
    ----------
    ood_threshold
        Evidence test: flag when ``evidence_score`` exceeds this (reference standard
        deviations). Default 4.0.
    ood_warmup
        Outcomes learned before the evidence reference starts collecting. Default 50.
    ood_min_reference
        Reference values needed before ``evidence_score`` is defined. Default 30.
    ood_precision_alpha
        Precision test: flag when ``precision_p`` is below this, in (0, 1); the
        false-flag rate it stands for under independent axes. Default 1e-3.
    ood_precision_min_n
        Outcomes learned before ``precision_p`` is defined (>= 1). Default 80.
    """

    def __init__(self, *, ood_threshold: float = 4.0, ood_warmup: int = 50, ood_min_reference: int = 30,
                 ood_precision_alpha: float = 1e-3, ood_precision_min_n: int = 80) -> None:
        if not (_ISFINITE(float(ood_threshold)) and ood_threshold > 0):
            raise ModelInputError("must be a finite number > 0", reason="out_of_range", field="ood_threshold", value=ood_threshold)
        if int(ood_warmup) != ood_warmup or ood_warmup < 0:
            raise ModelInputError("must be an integer >= 0", reason="out_of_range", field="ood_warmup", value=ood_warmup)
        if int(ood_min_reference) != ood_min_reference or ood_min_reference < 2:
            raise ModelInputError("must be an integer >= 2", reason="out_of_range", field="ood_min_reference", value=ood_min_reference)
        if not (0.0 < float(ood_precision_alpha) < 1.0):
            raise ModelInputError("must be a number in (0, 1)", reason="out_of_range", field="ood_precision_alpha", value=ood_precision_alpha)
        if int(ood_precision_min_n) != ood_precision_min_n or ood_precision_min_n < 1:
            raise ModelInputError("must be an integer >= 1", reason="out_of_range", field="ood_precision_min_n", value=ood_precision_min_n)
        self.ood_threshold = float(ood_threshold)
        self.ood_warmup = int(ood_warmup)
        self.ood_min_reference = int(ood_min_reference)
        self.ood_precision_alpha = float(ood_precision_alpha)
        self.ood_precision_min_n = int(ood_precision_min_n)
        self._gnb = naive_bayes.GaussianNB()
        # Evidence test reference: Welford over pre-learn log evidence.
        self._ref_n = 0
        self._ref_mean = 0.0
        self._ref_m2 = 0.0
        # Precision test reference: every learned sigma, per axis.
        self._hist = SigmaHistogram()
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
        # the last assessment's (features, jll, lse) while nothing was learned since: the
        # learning step's pre-learn log evidence is that lse (the same numbers, not recomputed)
        self._memo: tuple | None = None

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
        self._version = int(total)  # `version`: changes with the counts, so read here

    # --------------------------------------------------------------- learning
    @property
    def version(self) -> int:
        """Number of outcomes learned so far (river's class counts, summed when they change)."""
        return self._version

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
        sample's log evidence under the current model feeds the evidence reference (once
        the model has both classes and ``ood_warmup`` outcomes); its sigma is counted in
        the precision test's histogram.
        """
        self.learn_xs(as_features(sigma), _check_label(success))

    def learn_xs(self, xs: list[float], y: bool) -> None:
        """:meth:`learn_one` of features already validated by :func:`as_features` (a list of
        six floats) and a bool label: the predictor validates once per detection."""
        if len(self._labels) == 2 and self.version >= self.ood_warmup:
            memo = self._memo
            le = memo[2] if memo is not None and memo[0] == xs else self._lse(self._jll(xs))
            self._ref_n += 1
            d = le - self._ref_mean
            self._ref_mean += d / self._ref_n
            self._ref_m2 += d * (le - self._ref_mean)
        self._hist.add(xs)
        self._gnb.learn_one(dict(zip(FEATURES, xs)), y)
        if y not in self._labels:
            self._labels.append(y)
            self._params.append(self._class_params(y))
        else:
            self._params[self._labels.index(y)] = self._class_params(y)
        self._refresh_priors()
        self._memo = None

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
            return 0.0 + _LOG2 + a
        if a > b:
            return _LOG1P(_EXP(b - a)) + a
        return _LOG1P(_EXP(a - b)) + b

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

    def p_success_xs(self, xs: list[float]) -> float | None:
        """``predict_proba_one(xs)[True]`` of features already validated by :func:`as_features`
        (None while not "ok"); the numbers are kept, as :meth:`assess_xs` keeps them, for the
        learning step's evidence reference when it learns this ``xs`` next."""
        if len(self._labels) != 2:
            return None
        jll = self._jll(xs)
        lse = self._lse(jll)
        self._memo = (list(xs), jll, lse)
        return math.exp(jll[self._labels.index(True)] - lse)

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
        """The evidence test's running reference: ``n``, ``mean`` and ``std`` of learned log evidence."""
        std = math.sqrt(self._ref_m2 / (self._ref_n - 1)) if self._ref_n > 1 else 0.0
        return {"n": self._ref_n, "mean": self._ref_mean, "std": std}

    @property
    def sigma_histogram(self) -> SigmaHistogram:
        """The precision test's per-axis counts of learned sigma (read it, do not add to it)."""
        return self._hist

    def _evidence_score(self, le: float) -> float | None:
        if self._ref_n < self.ood_min_reference:
            return None
        std = math.sqrt(self._ref_m2 / (self._ref_n - 1))
        if std <= 0.0:
            return None
        return (self._ref_mean - le) / std

    def _precision_p(self, xs: list[float]) -> float | None:
        if self._hist.n < self.ood_precision_min_n:
            return None
        m = self._hist.max_cdf(xs)
        return m * m * m * m * m * m  # m ** 6, six axes

    def evidence_score(self, sigma: Mapping[str, float] | Sequence[float]) -> float | None:
        """Evidence test: standardised negative log evidence (module docstring); None until referenced."""
        le = self.log_evidence(sigma)
        return None if le is None else self._evidence_score(le)

    def precision_p(self, sigma: Mapping[str, float] | Sequence[float]) -> float | None:
        """Precision test: ``(max_k F_k(sigma_k)) ** 6`` (module docstring); None during warm-up."""
        return self._precision_p(as_features(sigma))

    def ood_score(self, sigma: Mapping[str, float] | Sequence[float]) -> float | None:
        """The larger of the evidence score and ``norm.isf(precision_p)``; None while both are undefined."""
        return self.assess(sigma).ood_score

    def is_ood(self, sigma: Mapping[str, float] | Sequence[float]) -> bool:
        """Either test fires (module docstring); False while both are undefined."""
        return self.assess(sigma).ood_flag

    def _ood(self, ev: float | None, pp: float | None) -> tuple[float | None, bool, tuple[str, ...], str]:
        # (ood_score, ood_flag, tests fired, reason) from the two tests' raw values.
        pz = None if pp is None else float(-ndtri(pp))  # == scipy.stats.norm.isf(pp)
        if ev is None:
            score = pz
        else:
            score = ev if pz is None or ev >= pz else pz
        fired_ev = ev is not None and ev > self.ood_threshold
        fired_pp = pp is not None and pp < self.ood_precision_alpha
        if not (fired_ev or fired_pp):
            return score, False, (), ""
        tests: tuple[str, ...] = ()
        words = []
        if fired_ev:
            tests += ("evidence",)
            words.append(f"evidence test: log p(sigma) is {ev:.1f} reference std below the learned detections "
                         f"(> {self.ood_threshold:g})")
        if fired_pp:
            tests += ("precision",)
            words.append(f"precision test: sigma is below the learned values on every axis at once "
                         f"(p={pp:.2g} < {self.ood_precision_alpha:g}); high precision can hide a biased pose "
                         f"(paper 5.4)")
        return score, True, tests, "; ".join(words)

    def assess(self, sigma: Mapping[str, float] | Sequence[float]) -> Assessment:
        """Probabilities, evidence and both OOD tests for one sigma in one pass (same numbers as above)."""
        return self.assess_xs(as_features(sigma))

    def assess_xs(self, xs: list[float]) -> Assessment:
        """:meth:`assess` of features already validated by :func:`as_features`."""
        v = self.version
        if not self._labels:
            return Assessment(STATUS_UNTRAINED, v, None, None, None, None, False)
        jll = self._jll(xs)
        lse = self._lse(jll)
        self._memo = (list(xs), jll, lse)
        ev = self._evidence_score(lse)
        pp = self._precision_p(xs)
        score, flag, tests, why = self._ood(ev, pp)
        if len(self._labels) != 2:
            return Assessment(STATUS_ONE_CLASS, v, None, None, lse, score, flag, ev, pp, tests, why)
        p = {c: math.exp(j - lse) for c, j in zip(self._labels, jll)}
        return Assessment(STATUS_OK, v, p[True], p[False], lse, score, flag, ev, pp, tests, why)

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
                "precision_alpha": _hex(self.ood_precision_alpha),
                "precision_min_n": self.ood_precision_min_n,
            },
            "sigma_histogram": self._hist.to_state(),
        }

    @classmethod
    def from_state(cls, state: Mapping[str, Any]) -> "RiskModel":
        """Rebuild a model from :meth:`to_state`; predictions and further learning are identical."""
        if state.get("format") != STATE_FORMAT:
            raise ModelInputError("not a RiskModel snapshot", reason="unknown_kind", field="format", value=state.get("format"))
        if state.get("state_version") != STATE_VERSION:
            raise ModelInputError(f"supported: {STATE_VERSION}", reason="unknown_version", field="state_version", value=state.get("state_version"))
        ood = state["ood"]
        m = cls(ood_threshold=_unhex(ood["threshold"]), ood_warmup=ood["warmup"], ood_min_reference=ood["min_reference"],
                ood_precision_alpha=_unhex(ood["precision_alpha"]), ood_precision_min_n=ood["precision_min_n"])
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
        m._rebuild_cache()  # (from river's objects just filled: the version below is theirs)
        try:
            m._hist = SigmaHistogram.from_state(state["sigma_histogram"])
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise ModelInputError(f"bad sigma histogram: {exc}", reason="bad_snapshot", field="sigma_histogram",
                                  value=type(state.get("sigma_histogram")).__name__) from None
        if m._hist.n != m.version:
            raise ModelInputError(f"the sigma histogram counts {m._hist.n} outcomes, the classes {m.version}",
                                  reason="bad_snapshot", field="sigma_histogram", value=m._hist.n)
        return m

    def __getstate__(self) -> dict:
        d = self.__dict__.copy()
        for k in ("_labels", "_log_prior", "_params", "_memo", "_version"):
            d.pop(k, None)
        return d

    def __setstate__(self, d: dict) -> None:
        self.__dict__.update(d)
        self._rebuild_cache()

    def __repr__(self) -> str:
        return f"RiskModel(status={self.status!r}, version={self.version}, class_counts={self.class_counts})"
