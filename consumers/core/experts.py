"""Experts: online learners of P(success | sigma), each a pure fold over (sigma, outcome).

One small protocol, river's vocabulary (:class:`Learner`): ``learn_one(sigma, success)``,
``predict_proba_one(sigma) -> {True: p, False: 1 - p} | None``, ``to_state()`` (JSON,
floats as ``float.hex``: exact) and ``from_state(d)``. Every learner here

* validates first (:func:`~imrisk.consumers.core.model.as_features`): a refused sigma or
  label raises :class:`~imrisk.consumers.core.model.ModelInputError` and leaves the state
  unchanged;
* never mutates its input;
* is deterministic plain-float arithmetic (no numpy reductions, no randomness), so a
  replay of the same outcomes in the same order rebuilds it bit for bit, and a state
  round-trip predicts identically (``tests/test_experts_conformance.py``).

The experts (names are the Prediction's column suffixes, ``p_success_<name>``):

``gnb``
    The paper's model: :class:`~imrisk.consumers.core.model.RiskModel`, unchanged
    (river's GaussianNB on sigma, bit for bit).
``gnb_log``
    Gaussian naive Bayes on ``log(max(sigma, LOG_FLOOR))`` (:class:`LogGNB`). Real sigma is
    log-normal-like, so its log is near Gaussian per class, which the GNB assumes.
``lr``, ``lr_log``
    Online **Bayesian** logistic regression (:class:`BayesLogit`) on standardised sigma
    and on standardised log sigma: a full-covariance Gaussian posterior over the seven
    weights, updated per outcome by the Spiegelhalter & Lauritzen (1990) step (the
    extended Kalman filter for the logistic likelihood, i.e. one Newton step of an online
    Laplace approximation), predicting with MacKay's (1992) probit approximation of the
    posterior predictive ``sigmoid(mu / sqrt(1 + pi v / 8))``. Why not river's
    ``linear_model.LogisticRegression``: it is plain SGD with one learning rate for all
    weights; on our simulator's streams it captured 10-23 % of the skill sigma allows over
    1000 outcomes (issue #14), because the correlated, differently-scaled features need a
    second-order step. The Kalman step is scale-aware (full covariance), has no learning
    rate, and the predictive is shrunk towards 1/2 while the posterior is wide, so it is
    honest from the first outcome.
``base``
    The running base rate, Beta(1, 1)-smoothed: ``(successes + 1) / (n + 2)``
    (:class:`BaseRate`), the "ignore sigma" reference every other expert must beat.
``tol``
    The grasp-tolerance model (:class:`ToleranceExpert`): the interaction succeeds when
    every axis's pose error ``e_i ~ N(0, sigma_i^2)`` is within an unknown tolerance
    ``t_i``, so ``P(success | sigma) = p0 prod_i erf(t_i / (sqrt 2 sigma_i))``; the seven
    parameters (``p0`` and the tolerances) are learned by the same Kalman step, on the
    model's logit linearised at the posterior mean. On the simulator it is the model
    class nearest the sigma-only oracle, and it converges from tens of outcomes.
``twin`` (optional: a predictor started with ``--twin``)
    The physics twin (:class:`TwinExpert`): before the task, a simulation worker ran K
    pick-and-places with offsets drawn from N(0, sigma^2) (a ``Twin`` event, k successes);
    its probability is the Beta-smoothed success fraction ``(k + a) / (K + a + b)``, usable
    from the first interaction. It needs no outcome: it is the sigma-only oracle's Monte
    Carlo estimate. The Beta prior is empirical Bayes over the twins already learned:
    ``a = c q``, ``b = c (1 - q)`` where ``q`` is a Bayesian logistic regression on
    standardised sigma and log sigma fitted to the earlier twins' *simulated* outcomes (K
    per interaction, so it converges ~K times faster than a model of real outcomes) and
    ``c`` the prior strength its residuals support. Before any twin is learned this is
    Beta(1, 1): ``(k + 1) / (K + 2)``.

The sigma = 0 floor
-------------------
``LOG_FLOOR = 1e-6`` (a micrometre, a microradian): ``log(max(sigma, 1e-6))``. Real ROS
covariances carry exact zeros for axes that were not estimated; the floor keeps them finite.
Standardised features are clipped to ``[-Z_CLIP, Z_CLIP]`` (8), so a floored zero among
centimetre-scale sigma cannot produce an arbitrarily large logit.
"""

from __future__ import annotations

import math
from functools import lru_cache
from collections.abc import Mapping
from typing import Any, Protocol, Sequence, runtime_checkable

from imrisk.consumers.core.kalman import MAX_D, flat, kernels, rows
from imrisk.consumers.core.model import ModelInputError, RiskModel, _check_label, as_features
from imrisk.schemas.events import EXPERT_NAMES

__all__ = [
    "LOG_FLOOR", "Z_CLIP", "Learner", "Standardizer", "BayesLogit", "LogisticExpert", "LogGNB", "BaseRate",
    "EXPERT_NAMES", "make_experts", "expert_from_state", "sigmoid", "logit", "probit_predictive", "kalman_gains",
    "TwinExpert", "ToleranceExpert",
]

LOG_FLOOR = 1e-6
Z_CLIP = 8.0
_PI_8 = math.pi / 8.0
_LOG_2PI = math.log(2.0 * math.pi)



def sigmoid(z: float) -> float:
    if z >= 0.0:
        return 1.0 / (1.0 + math.exp(-z))
    e = math.exp(z)
    return e / (1.0 + e)


def logit(p: float, clip: float = 1e-6) -> float:
    """``log(p / (1 - p))`` with p clipped to ``[clip, 1 - clip]`` (finite for 0 and 1)."""
    p = clip if p < clip else (1.0 - clip if p > 1.0 - clip else p)
    return math.log(p / (1.0 - p))


_LOG_MEMO: tuple = ((), ())


def _log_features(xs: Sequence[float]) -> tuple[float, ...]:
    """``log(max(x, LOG_FLOOR))`` per feature. The last answer for a list is kept (a pure
    function of ``xs``): ``gnb_log`` and ``lr_log`` ask it for the same sigma when predicting
    and learning."""
    global _LOG_MEMO
    if type(xs) is not list:
        return tuple([math.log(x if x > LOG_FLOOR else LOG_FLOOR) for x in xs])
    memo = _LOG_MEMO
    if memo[0] == xs:
        return memo[1]
    out = tuple([math.log(x if x > LOG_FLOOR else LOG_FLOOR) for x in xs])
    _LOG_MEMO = (list(xs), out)
    return out


def _h(x: float) -> str:
    return float(x).hex()


def _u(s: str) -> float:
    return float.fromhex(s)


def _check_state(d: Mapping[str, Any], fmt: str) -> None:
    if not isinstance(d, Mapping) or d.get("format") != fmt:
        raise ModelInputError(f"not a {fmt} snapshot", reason="unknown_kind", field="format",
                              value=d.get("format") if isinstance(d, Mapping) else type(d).__name__)


@runtime_checkable
class Learner(Protocol):
    """The protocol every expert follows (river's names)."""

    def learn_one(self, sigma: Mapping[str, float] | Sequence[float], success: bool) -> None: ...

    def predict_proba_one(self, sigma: Mapping[str, float] | Sequence[float]) -> dict[bool, float] | None: ...

    def to_state(self) -> dict: ...


# ----------------------------------------------------------------------------- building blocks

def _check_dim(d: Any) -> None:
    """A model's dimension: an int in [1, MAX_D] (its steps are written out per d)."""
    if type(d) is not int or not 1 <= d <= MAX_D:
        raise ModelInputError(f"a dimension is an integer in [1, {MAX_D}]", reason="out_of_range", field="d", value=d)


class _RiverStyle:
    """river's ``learn_one``/``predict_proba_one`` of an expert, from its ``learn_xs``
    and ``p_one`` over validated features."""

    def learn_one(self, sigma, success) -> None:
        self.learn_xs(as_features(sigma), _check_label(success))

    def predict_proba_one(self, sigma) -> dict[bool, float] | None:
        p = self.p_one(as_features(sigma))
        return None if p is None else {True: p, False: 1.0 - p}


class Standardizer:
    """Running per-feature mean and standard deviation (Welford), ``z = (x - mean) / sd``.

    ``transform`` uses the statistics of what was added *before* (a sample never
    standardises itself); ``z = 0`` while a feature has fewer than 2 values or zero
    spread, and ``|z| <= Z_CLIP``.
    """

    def __init__(self, d: int) -> None:
        _check_dim(d)
        self.d = d
        self.n = 0
        self.mean = [0.0] * d
        self.m2 = [0.0] * d

    def add(self, x: Sequence[float]) -> None:
        self.n += 1
        _standardizer_kernels(self.d)[0](self.mean, self.m2, x, self.n)

    def add_by_loop(self, x: Sequence[float]) -> None:
        """The reference of :meth:`add` (its kernel is this loop written out)."""
        self.n += 1
        n = self.n
        mean, m2 = self.mean, self.m2
        for k in range(self.d):
            xk = x[k]
            delta = xk - mean[k]
            mk = mean[k] = mean[k] + delta / n
            m2[k] += delta * (xk - mk)

    def transform(self, x: Sequence[float]) -> list[float]:
        n1 = self.n - 1
        if n1 < 1:
            return [0.0] * self.d
        return _standardizer_kernels(self.d)[1](self.mean, self.m2, x, n1)

    def transform_by_loop(self, x: Sequence[float]) -> list[float]:
        """The reference of :meth:`transform`."""
        n1 = self.n - 1
        if n1 < 1:
            return [0.0] * self.d
        mean, m2, sqrt = self.mean, self.m2, math.sqrt
        out = []
        for k in range(self.d):
            var = m2[k] / n1
            if not var > 1e-24:
                out.append(0.0)
                continue
            z = (x[k] - mean[k]) / sqrt(var)
            out.append(Z_CLIP if z > Z_CLIP else (-Z_CLIP if z < -Z_CLIP else z))
        return out

    def to_state(self) -> dict:
        return {"d": self.d, "n": self.n, "mean": [_h(v) for v in self.mean], "m2": [_h(v) for v in self.m2]}

    @classmethod
    def from_state(cls, d: Mapping[str, Any]) -> "Standardizer":
        s = cls(int(d["d"]))
        s.n = int(d["n"])
        s.mean = [_u(v) for v in d["mean"]]
        s.m2 = [_u(v) for v in d["m2"]]
        if len(s.mean) != s.d or len(s.m2) != s.d:
            raise ModelInputError("standardizer vectors do not match d", reason="bad_snapshot", field="mean", value=len(s.mean))
        return s


@lru_cache(maxsize=None)
def _standardizer_kernels(d: int):
    """(add, transform) of a d-feature :class:`Standardizer`, its loops written out (the
    same float operations in the same order; ``tests/test_experts_conformance.py``)."""
    add = ["def add(mean, m2, x, n):", f"    {', '.join(f'x{k}' for k in range(d))}, = x"]
    tr = ["def transform(mean, m2, x, n1):", f"    {', '.join(f'x{k}' for k in range(d))}, = x"]
    for k in range(d):
        add += [f"    dl = x{k} - mean[{k}]", f"    mk = mean[{k}] = mean[{k}] + dl / n", f"    m2[{k}] += dl * (x{k} - mk)"]
        tr += [f"    var = m2[{k}] / n1",
               f"    if not var > 1e-24:", f"        z{k} = 0.0", "    else:",
               f"        z = (x{k} - mean[{k}]) / _sqrt(var)",
               f"        z{k} = _ZC if z > _ZC else (-_ZC if z < -_ZC else z)"]
    tr.append(f"    return [{', '.join(f'z{k}' for k in range(d))}]")
    scope = {"_sqrt": math.sqrt, "_ZC": Z_CLIP}
    exec(compile("\n".join(add) + "\n\n" + "\n".join(tr) + "\n", f"<Standardizer d={d}>", "exec"), scope)
    return scope["add"], scope["transform"]


def probit_predictive(a: float, v: float) -> float:
    """MacKay's (1992) predictive of a logistic model with ``phi . w ~ N(a, v)``."""
    return sigmoid(a / math.sqrt(1.0 + _PI_8 * v))


def kalman_gains(a: float, v: float, y: bool) -> tuple[float, float]:
    """The scalars of one Spiegelhalter & Lauritzen step at ``phi . m = a``, ``phi^T S phi = v``:
    ``(g, c)`` with ``m <- m + g u`` and ``S <- S - c u u^T`` (``u = S phi``)."""
    p = sigmoid(a)
    h = p * (1.0 - p)
    denom = 1.0 + h * v
    return ((1.0 if y else 0.0) - p) / denom, h / denom


class BayesLogit:
    """Bayesian logistic regression, one outcome at a time (features already built).

    Posterior ``N(m, S)`` over the weights, prior ``N(prior_mean, diag(prior_var))``.
    Update (Spiegelhalter & Lauritzen 1990; the extended Kalman filter for the logistic
    likelihood), with ``p = sigmoid(m . phi)``, ``h = p (1 - p)``, ``u = S phi``::

        S <- S - h u u^T / (1 + h phi^T u)        m <- m + u (y - p) / (1 + h phi^T u)

    Predictive (MacKay 1992): ``sigmoid(m . phi / sqrt(1 + pi phi^T S phi / 8))``.
    O(d^2) per call in plain Python floats, written out per d
    (:mod:`~imrisk.consumers.core.kalman`: d = 7, a predict and a learn in ~8 us).
    ``S`` is kept flattened row by row in ``s`` (``S`` reads and sets it as rows).
    """

    def __init__(self, d: int, *, prior_mean: Sequence[float] | None = None, prior_var: Sequence[float] | float = 1.0) -> None:
        _check_dim(d)
        self.d = d
        self.m = [float(v) for v in (prior_mean if prior_mean is not None else [0.0] * d)]
        pv = [float(prior_var)] * d if isinstance(prior_var, (int, float)) else [float(v) for v in prior_var]
        if len(self.m) != d or len(pv) != d or not all(v > 0 for v in pv):
            raise ModelInputError("prior mean and variance need d entries, variances > 0", reason="out_of_range",
                                  field="prior_var", value=pv)
        self.k = kernels(d)
        self.s = [pv[i] if i == j else 0.0 for i in range(d) for j in range(d)]
        self.n = 0
        self._last: tuple | None = None

    @property
    def S(self) -> list[list[float]]:
        """The posterior covariance as rows (a copy; ``s`` is the matrix itself, flattened)."""
        return rows(self.s, self.d)

    @S.setter
    def S(self, value: Sequence[Sequence[float]]) -> None:
        self.s = flat(value)

    def _moments(self, phi: Sequence[float]) -> tuple[float, float, list[float]]:
        a, v, u = self.k.moments(self.m, self.s, phi)
        return a, (v if v > 0.0 else 0.0), u

    def predict(self, phi: Sequence[float]) -> float:
        a, v, u = self._moments(phi)
        self._last = (list(phi), a, v, u)  # a learn on the same phi reuses them (same numbers)
        return probit_predictive(a, v)

    def learn(self, phi: Sequence[float], y: bool) -> None:
        last = self._last
        if last is not None and last[0] == list(phi):
            _, a, v, u = last
        else:
            a, v, u = self._moments(phi)
        self._last = None
        self.step(a, v, u, y)

    def step(self, a: float, v: float, u: list[float], y: bool) -> None:
        """One Kalman step from the moments at the posterior (``a = phi . m`` or a model's
        own linearised logit, ``v = phi^T S phi``, ``u = S phi``) and the outcome ``y``."""
        g, c = kalman_gains(a, v, y)
        self.m, self.s = self.k.update(self.m, self.s, u, g, c)
        self.n += 1

    def __getstate__(self) -> dict:
        d = self.__dict__.copy()
        del d["k"]  # generated functions: rebuilt from d on load
        return d

    def __setstate__(self, d: dict) -> None:
        self.__dict__.update(d)
        self.k = kernels(self.d)

    def to_state(self) -> dict:
        return {"d": self.d, "n": self.n, "m": [_h(v) for v in self.m], "S": [[_h(v) for v in r] for r in self.S]}

    @classmethod
    def from_state(cls, st: Mapping[str, Any]) -> "BayesLogit":
        b = cls(int(st["d"]))
        b.n = int(st["n"])
        b.m = [_u(v) for v in st["m"]]
        S = [[_u(v) for v in r] for r in st["S"]]
        if len(b.m) != b.d or len(S) != b.d or any(len(r) != b.d for r in S):
            raise ModelInputError("posterior shape does not match d", reason="bad_snapshot", field="S", value=len(S))
        b.S = S
        return b


# ----------------------------------------------------------------------------- experts

class LogisticExpert(_RiverStyle):
    """Bayesian logistic regression on standardised sigma (``log_sigma=False``, expert
    ``lr``) or standardised ``log(max(sigma, LOG_FLOOR))`` (``lr_log``), plus a bias.

    Prior: weights ``N(0, 1)`` per standardised feature, bias ``N(0, 4)``. Defined from
    the first call (the prior predictive is 1/2).
    """

    FORMAT = "imrisk.consumers.core.experts.LogisticExpert"

    def __init__(self, *, log_sigma: bool, prior_var: float = 1.0, bias_var: float = 4.0) -> None:
        self.log_sigma = bool(log_sigma)
        self.prior_var = float(prior_var)
        self.bias_var = float(bias_var)
        self.scaler = Standardizer(6)
        self.post = BayesLogit(7, prior_var=[prior_var] * 6 + [bias_var])
        self._last: tuple | None = None

    def _raw(self, xs: list[float]) -> list[float]:
        return _log_features(xs) if self.log_sigma else xs

    def _features(self, xs: list[float]) -> tuple[list[float], list[float]]:
        # (raw, phi); the last answer is reused while the scaler has not moved (same numbers)
        key = (self.scaler.n, tuple(xs))
        last = self._last
        if last is not None and last[0] == key:
            return last[1], last[2]
        raw = self._raw(xs)
        phi = self.scaler.transform(raw) + [1.0]
        self._last = (key, raw, phi)
        return raw, phi

    def p_one(self, xs: list[float]) -> float:
        return self.post.predict(self._features(xs)[1])

    def learn_xs(self, xs: list[float], y: bool) -> None:
        raw, phi = self._features(xs)
        self.post.learn(phi, y)
        self.scaler.add(raw)
        self._last = None

    def to_state(self) -> dict:
        return {"format": self.FORMAT, "log_sigma": self.log_sigma, "prior_var": _h(self.prior_var),
                "bias_var": _h(self.bias_var), "scaler": self.scaler.to_state(), "post": self.post.to_state()}

    @classmethod
    def from_state(cls, d: Mapping[str, Any]) -> "LogisticExpert":
        _check_state(d, cls.FORMAT)
        e = cls(log_sigma=bool(d["log_sigma"]), prior_var=_u(d["prior_var"]), bias_var=_u(d["bias_var"]))
        e.scaler = Standardizer.from_state(d["scaler"])
        e.post = BayesLogit.from_state(d["post"])
        return e


class LogGNB(_RiverStyle):
    """Gaussian naive Bayes on ``log(max(sigma, LOG_FLOOR))``.

    Per class: count and Welford mean/M2 per feature; variance ``M2 / (n - 1)`` plus
    ``var_floor`` (1e-6: a standard deviation of 0.001 e-folds, so an axis that is always
    the floored 0 is a narrow but proper Gaussian); prior ``(n_c + 1) / (n + 2)``. ``None``
    until each class has 2 outcomes.
    """

    FORMAT = "imrisk.consumers.core.experts.LogGNB"

    def __init__(self, *, var_floor: float = 1e-6) -> None:
        self.var_floor = float(var_floor)
        self.stats = {True: Standardizer(6), False: Standardizer(6)}
        self._cache: dict[bool, tuple] = {}  # per class: (its Standardizer, its n, [(mean, var, log 2pi + log var)])

    def _class_terms(self, y: bool, st: Standardizer) -> list[tuple[float, float, float]]:
        c = self._cache.get(y)
        if c is not None and c[0] is st and c[1] == st.n:
            return c[2]
        terms = []
        for k in range(6):
            var = st.m2[k] / (st.n - 1) + self.var_floor
            terms.append((st.mean[k], var, _LOG_2PI + math.log(var)))
        self._cache[y] = (st, st.n, terms)
        return terms

    def p_one(self, xs: list[float]) -> float | None:
        st_t, st_f = self.stats[True], self.stats[False]
        if st_t.n < 2 or st_f.n < 2:
            return None
        z = _log_features(xs)
        total = st_t.n + st_f.n
        jll = []
        for y, st in ((True, st_t), (False, st_f)):
            s = math.log((st.n + 1) / (total + 2))
            # s -= 0.5 * (log 2pi + log var + dlt^2 / var), the first sum cached per class
            for zk, (mean, var, c) in zip(z, self._class_terms(y, st)):
                dlt = zk - mean
                s -= 0.5 * (c + dlt * dlt / var)
            jll.append(s)
        return sigmoid(jll[0] - jll[1])

    def learn_xs(self, xs: list[float], y: bool) -> None:
        self.stats[y].add(_log_features(xs))

    def to_state(self) -> dict:
        return {"format": self.FORMAT, "var_floor": _h(self.var_floor),
                "success": self.stats[True].to_state(), "failure": self.stats[False].to_state()}

    @classmethod
    def from_state(cls, d: Mapping[str, Any]) -> "LogGNB":
        _check_state(d, cls.FORMAT)
        g = cls(var_floor=_u(d["var_floor"]))
        g.stats = {True: Standardizer.from_state(d["success"]), False: Standardizer.from_state(d["failure"])}
        return g


class BaseRate:
    """The running success rate, Beta(a, b)-smoothed (default Beta(1, 1)): ``(s + a) / (n + a + b)``.

    Ignores sigma; defined from the first call (1/2 before any outcome)."""

    FORMAT = "imrisk.consumers.core.experts.BaseRate"

    def __init__(self, *, a: float = 1.0, b: float = 1.0) -> None:
        self.a, self.b = float(a), float(b)
        self.n = 0
        self.successes = 0

    def p_one(self, xs: list[float] | None = None) -> float:
        return (self.successes + self.a) / (self.n + self.a + self.b)

    def learn_xs(self, xs: list[float], y: bool) -> None:
        self.n += 1
        self.successes += 1 if y else 0

    def learn_one(self, sigma, success) -> None:
        xs = as_features(sigma)
        self.learn_xs(xs, _check_label(success))

    def predict_proba_one(self, sigma) -> dict[bool, float] | None:
        as_features(sigma)
        p = self.p_one()
        return {True: p, False: 1.0 - p}

    def to_state(self) -> dict:
        return {"format": self.FORMAT, "a": _h(self.a), "b": _h(self.b), "n": self.n, "successes": self.successes}

    @classmethod
    def from_state(cls, d: Mapping[str, Any]) -> "BaseRate":
        _check_state(d, cls.FORMAT)
        r = cls(a=_u(d["a"]), b=_u(d["b"]))
        r.n, r.successes = int(d["n"]), int(d["successes"])
        return r


class GNBExpert:
    """The paper's GNB as an expert: a view on a :class:`RiskModel` (which the predictor
    owns and learns; ``learn_xs`` here learns it too, so use one or the other)."""

    FORMAT = "imrisk.consumers.core.experts.GNBExpert"

    def __init__(self, model: RiskModel | None = None) -> None:
        self.model = model if model is not None else RiskModel()

    def p_one(self, xs: list[float]) -> float | None:
        return self.model.p_success_xs(xs)

    def learn_xs(self, xs: list[float], y: bool) -> None:
        self.model.learn_xs(xs, y)

    def learn_one(self, sigma, success) -> None:
        self.model.learn_one(sigma, success)

    def predict_proba_one(self, sigma) -> dict[bool, float] | None:
        return self.model.predict_proba_one(sigma)

    def to_state(self) -> dict:
        return {"format": self.FORMAT, "model": self.model.to_state()}

    @classmethod
    def from_state(cls, d: Mapping[str, Any]) -> "GNBExpert":
        _check_state(d, cls.FORMAT)
        return cls(RiskModel.from_state(d["model"]))


class TwinExpert:
    """The physics twin expert: a Twin's ``k`` successes of ``K`` simulations, Beta-smoothed.

    ``p_twin(xs, k, K) = (k + a) / (K + a + b)``, ``a = c q(xs)``, ``b = c (1 - q(xs))``:

    * ``q``: a :class:`BayesLogit` on standardised sigma *and* log sigma (12 features plus a
      bias; weights ``N(0, 1)``, bias ``N(0, 4)``), learned from every earlier twin's K
      simulated outcomes, one Bernoulli step each (the successes spread evenly over the K
      steps: trial j succeeds iff ``floor((j+1) k / K) > floor(j k / K)``, deterministic).
      The standardisation is frozen after ``SCALE_TWINS`` twins: a running scale under a
      Kalman posterior that has already shrunk would mix features of different units
      (measured: the squared error of ``q`` fell 3-10x with it frozen);
    * ``c``: the Beta prior's strength, from the residuals of ``q`` on the earlier twins
      (method of moments). With ``f = k / K``, ``E[(f - q)^2] = E[(p - q)^2] + E[p (1 - p)] / K``
      and ``k (K - k) / (K^2 (K - 1))`` estimates ``p (1 - p) / K`` without bias, so
      ``r = mean((f - q)^2) - mean(k (K - k) / (K^2 (K - 1)))`` estimates how far the true
      p lies from ``q``; a Beta(c q, c (1 - q)) has that variance when
      ``c + 1 = mean(q (1 - q)) / r``. ``c`` is clipped to ``[C_MIN, C_MAX]``; until
      ``SCALE_TWINS`` twins are learned ``q = 1/2`` and ``c = C_MIN = 2``: Beta(1, 1).

    Why the prior: K = 32 simulations alone carry a sampling variance ``p (1 - p) / K``
    (~0.0045 in Brier on the simulator, ~17 % of the gap between the constant and the
    oracle); shrinking towards a model of the twins' own outcomes (K per interaction, so it
    learns ~K times faster than a model of real outcomes) removes most of it
    (``tests/test_twin.py``, ``ops/bench/bench_twin.py``). ``q`` and ``c`` at interaction i
    come from twins 1 … i-1 only (a twin is learned with its interaction's outcome, in
    mission order), so the fold is prequential and a replay rebuilds it bit for bit. Plain
    floats, no randomness.
    """

    FORMAT = "imrisk.consumers.core.experts.TwinExpert"
    C_MIN, C_MAX, SCALE_TWINS = 2.0, 1000.0, 20

    def __init__(self, *, prior_var: float = 1.0, bias_var: float = 4.0) -> None:
        self.scaler = Standardizer(12)
        self.post = BayesLogit(13, prior_var=[prior_var] * 12 + [bias_var])
        self.n = 0  # twins learned
        self.n_resid = 0  # twins in the residual sums (K >= 2, after the scale froze)
        self.sum_d2 = 0.0  # sum of (k/K - q)^2
        self.sum_var = 0.0  # sum of k (K - k) / (K^2 (K - 1))
        self.sum_qq = 0.0  # sum of q (1 - q)

    @staticmethod
    def _raw(xs: list[float]) -> list[float]:
        return list(xs) + list(_log_features(xs))

    def _phi(self, xs: list[float]) -> list[float]:
        return self.scaler.transform(self._raw(xs)) + [1.0]

    def q_one(self, xs: list[float]) -> float:
        """The prior mean: the twin-trained logistic model's P(success | sigma) (1/2 until
        the scale is frozen)."""
        return self.post.predict(self._phi(xs)) if self.n >= self.SCALE_TWINS else 0.5

    def strength(self) -> float:
        if self.n_resid < self.SCALE_TWINS:
            return self.C_MIN
        r = (self.sum_d2 - self.sum_var) / self.n_resid
        qq = self.sum_qq / self.n_resid
        if not r > 0.0:
            return self.C_MAX
        c = qq / r - 1.0
        return self.C_MIN if c < self.C_MIN else (self.C_MAX if c > self.C_MAX else c)

    def p_one(self, xs: list[float], k: int | None = None, n_sims: int | None = None) -> float | None:
        """``(k + a) / (K + a + b)``; None without a twin (``k``/``n_sims`` None or K = 0)."""
        if k is None or not n_sims:
            return None
        q = self.q_one(xs)
        c = self.strength() if self.n >= self.SCALE_TWINS else self.C_MIN
        return (k + c * q) / (n_sims + c)

    def learn_twin(self, xs: list[float], k: int, n_sims: int) -> None:
        """Fold one twin (its sigma, k of K): the residual sums first (with the q it was
        predicted with), then the K Bernoulli steps of the logistic model."""
        if n_sims < 1:
            return
        if n_sims >= 2 and self.n >= self.SCALE_TWINS:
            q = self.q_one(xs)
            f = k / n_sims
            self.sum_d2 += (f - q) * (f - q)
            self.sum_var += k * (n_sims - k) / (n_sims * n_sims * (n_sims - 1))
            self.sum_qq += q * (1.0 - q)
            self.n_resid += 1
        if self.n < self.SCALE_TWINS:
            self.scaler.add(self._raw(xs))
        phi = self._phi(xs)
        for j in range(n_sims):
            self.post.learn(phi, (j + 1) * k // n_sims > j * k // n_sims)
        self.n += 1

    def learn_xs(self, xs: list[float], y: bool) -> None:
        """A real outcome teaches the twin nothing (it is a simulation): no-op."""

    def to_state(self) -> dict:
        return {"format": self.FORMAT, "scaler": self.scaler.to_state(), "post": self.post.to_state(), "n": self.n,
                "n_resid": self.n_resid, "sum_d2": _h(self.sum_d2), "sum_var": _h(self.sum_var),
                "sum_qq": _h(self.sum_qq)}

    @classmethod
    def from_state(cls, d: Mapping[str, Any]) -> "TwinExpert":
        _check_state(d, cls.FORMAT)
        t = cls()
        t.scaler = Standardizer.from_state(d["scaler"])
        t.post = BayesLogit.from_state(d["post"])
        t.n, t.n_resid = int(d["n"]), int(d["n_resid"])
        t.sum_d2, t.sum_var, t.sum_qq = _u(d["sum_d2"]), _u(d["sum_var"]), _u(d["sum_qq"])
        return t


class ToleranceExpert(_RiverStyle):
    """The grasp-tolerance model (expert ``tol``): ``P(success | sigma) = p0 prod_i erf(t_i / (sqrt 2 sigma_i))``.

    The model: the pose error on axis i is ``e_i ~ N(0, sigma_i^2)``, independent across
    axes (what sigma says); the interaction succeeds when every ``|e_i|`` is within an
    unknown tolerance ``t_i`` (a box of tolerances), and otherwise-unexplained failures
    happen at a rate ``1 - p0``. Under it this is exactly P(success | sigma):
    ``P(|e_i| < t_i) = erf(t_i / (sqrt 2 sigma_i))``. An axis the task does not care about
    learns a large ``t_i`` (its factor goes to 1). Seven parameters, each with a physical
    meaning; the learned tolerances are :meth:`tolerances`.

    Why: on the simulator's sigma-only data (``bench oracle``, 6000 sigma x 2 outcomes)
    batch fits scored, in 5-fold cross-validated Brier against the oracle's 0.1807:
    logistic on sigma 0.1856, on log sigma 0.1959, on sigma + log sigma + sigma^2 0.1854,
    this model 0.1834 (``ops/bench/bench_model_classes.py``; on 2000 fresh held-out sigma:
    0.1879, 0.1993, 0.1872 and 0.1835). It is the model class closest to the oracle, and
    its parameters are few and bounded in meaning, so it converges from few outcomes.

    Learning: ``theta = (b, u_1 .. u_6)``, ``p0 = sigmoid(b)``, ``t_i = s_i exp(u_i)`` with
    ``s_i`` the mean sigma_i of the first ``SCALE_OUTCOMES`` outcomes (floored at
    ``LOG_FLOOR``); prior ``b ~ N(2, 4)`` (p0 about 0.88, wide), ``u_i ~ N(0, 1)`` (a
    tolerance within about an e-fold of the typical sigma). The posterior is Gaussian,
    updated per outcome by the extended Kalman filter of :class:`BayesLogit` on the model's
    logit ``eta(theta)``, linearised at the posterior mean (``phi = grad eta``), with
    MacKay's predictive. Until the scale is set the expert sleeps (``None``) and keeps
    those outcomes; then it learns them in order. An axis with ``sigma_i <= LOG_FLOOR`` is
    exact (factor 1). Plain floats, no randomness: a replay rebuilds it bit for bit.
    """

    FORMAT = "imrisk.consumers.core.experts.ToleranceExpert"
    SCALE_OUTCOMES = 20
    _Z_MAX = 6.0  # erf(6) == 1.0 in doubles: the factor is 1 and its gradient 0
    _SQRT2 = math.sqrt(2.0)
    _C = 2.0 / math.sqrt(math.pi)

    def __init__(self, *, bias_mean: float = 2.0, bias_var: float = 4.0, prior_var: float = 1.0) -> None:
        self.bias_mean, self.bias_var, self.prior_var = float(bias_mean), float(bias_var), float(prior_var)
        self.post = BayesLogit(7, prior_mean=[bias_mean] + [0.0] * 6, prior_var=[bias_var] + [prior_var] * 6)
        self.scale: list[float] | None = None
        self.pending: list[tuple[list[float], bool]] = []  # outcomes before the scale is set
        self._last: tuple | None = None

    def _eta(self, xs: Sequence[float]) -> tuple[float, list[float]]:
        """The model's logit at the posterior mean and its gradient in theta."""
        m = self.post.m
        b = m[0]
        p0 = sigmoid(b)
        lp = math.log(p0)
        g = [1.0 - p0]
        sqrt2, c, zmax, erf, exp, log = self._SQRT2, self._C, self._Z_MAX, math.erf, math.exp, math.log
        for i in range(6):
            x = xs[i]
            if not x > LOG_FLOOR:
                g.append(0.0)
                continue
            z = self.scale[i] * exp(m[1 + i]) / (sqrt2 * x)
            if z > zmax:
                g.append(0.0)
                continue
            e = erf(z)
            lp += log(e)
            g.append(c * exp(-z * z) * z / e)
        p = exp(lp)
        q = 1.0 - p
        if not q > 1e-12:
            q = 1e-12
            p = 1.0 - q
        return log(p / q), [gi / q for gi in g]

    def _moments(self, xs: list[float]) -> tuple[float, float, list[float]]:
        last = self._last
        if last is not None and last[0] == xs:
            return last[1]
        a, phi = self._eta(xs)
        v, u = self.post.k.quad(self.post.s, phi)
        mom = (a, v if v > 0.0 else 0.0, u)
        self._last = (list(xs), mom)
        return mom

    def p_one(self, xs: list[float]) -> float | None:
        if self.scale is None:
            return None
        a, v, _ = self._moments(xs)
        return probit_predictive(a, v)

    def _step(self, xs: list[float], y: bool) -> None:
        a, v, u = self._moments(xs)
        self._last = None
        self.post.step(a, v, u, y)

    def learn_xs(self, xs: list[float], y: bool) -> None:
        if self.scale is not None:
            self._step(xs, y)
            return
        self.pending.append((list(xs), bool(y)))
        if len(self.pending) >= self.SCALE_OUTCOMES:
            n = len(self.pending)
            self.scale = []
            for i in range(6):
                s = 0.0
                for px, _ in self.pending:
                    s += px[i]
                s /= n
                self.scale.append(s if s > LOG_FLOOR else LOG_FLOOR)
            pending, self.pending = self.pending, []
            for px, py in pending:
                self._step(px, py)

    def tolerances(self) -> list[float] | None:
        """The learned tolerances ``t_i`` at the posterior mean (sigma's units), or None."""
        if self.scale is None:
            return None
        return [s * math.exp(u) for s, u in zip(self.scale, self.post.m[1:])]

    def to_state(self) -> dict:
        return {"format": self.FORMAT, "bias_mean": _h(self.bias_mean), "bias_var": _h(self.bias_var),
                "prior_var": _h(self.prior_var), "post": self.post.to_state(),
                "scale": None if self.scale is None else [_h(v) for v in self.scale],
                "pending": [[[_h(v) for v in px], py] for px, py in self.pending]}

    @classmethod
    def from_state(cls, d: Mapping[str, Any]) -> "ToleranceExpert":
        _check_state(d, cls.FORMAT)
        t = cls(bias_mean=_u(d["bias_mean"]), bias_var=_u(d["bias_var"]), prior_var=_u(d["prior_var"]))
        t.post = BayesLogit.from_state(d["post"])
        t.scale = None if d["scale"] is None else [_u(v) for v in d["scale"]]
        t.pending = [([_u(v) for v in px], bool(py)) for px, py in d["pending"]]
        if t.post.d != 7 or (t.scale is not None and len(t.scale) != 6) or any(len(px) != 6 for px, _ in t.pending):
            raise ModelInputError("tolerance model needs 7 weights and 6 scales", reason="bad_snapshot", field="scale",
                                  value=None if t.scale is None else len(t.scale))
        return t


_CLASSES = {c.FORMAT: c for c in (LogisticExpert, LogGNB, BaseRate, GNBExpert, TwinExpert, ToleranceExpert)}


def expert_from_state(d: Mapping[str, Any]):
    """Rebuild any expert of this module from its ``to_state``."""
    cls = _CLASSES.get(d.get("format") if isinstance(d, Mapping) else None)
    if cls is None:
        raise ModelInputError("not an expert snapshot", reason="unknown_kind", field="format",
                              value=d.get("format") if isinstance(d, Mapping) else type(d).__name__)
    return cls.from_state(d)


def make_experts(gnb: RiskModel | None = None) -> dict[str, Any]:
    """The default experts, in :data:`EXPERT_NAMES` order (``gnb`` wraps the given model)."""
    return {"gnb": GNBExpert(gnb), "gnb_log": LogGNB(), "lr": LogisticExpert(log_sigma=False),
            "lr_log": LogisticExpert(log_sigma=True), "base": BaseRate(), "tol": ToleranceExpert()}
