"""The published probability: calibrated experts, aggregated online with a regret bound.

Per model key an :class:`Ensemble` holds the experts of :mod:`imrisk.consumers.core.experts`,
one online calibrator per expert and one aggregator. For each sigma:

1. every expert gives its raw ``P(success)`` (or ``None`` while it cannot);
2. each raw value is calibrated online (:class:`BayesPlatt`: a Bayesian Platt scaling,
   ``sigmoid(a logit(p) + b)`` with a Gaussian posterior over ``(a, b)`` from the prior
   ``a ~ N(1, 1), b ~ N(0, 1)`` — the identity — updated by the same Kalman step as the
   logistic experts, so it corrects an over-confident GNB within tens of outcomes rather
   than the thousands an SGD Platt needs) — for the two GNBs (over-confident) and
   ``lr_log``; ``base`` (a rate) and ``lr`` are aggregated as they are (measured, see
   ``_UNCALIBRATED``);
3. the aggregator combines the calibrated values into the published probability.

Aggregators (``aggregation=``)
------------------------------
``"mixture"`` (default): the Bayesian mixture / exponentially weighted average forecaster
with learning rate 1 under log loss: ``w_k ∝ Π_t p_{k,t}(y_t)``, ``p = Σ_k w_k p_k``.
Log loss is 1-mixable, so for every sequence and every expert k
(Cesa-Bianchi & Lugosi 2006, Prop. 3.1 / Thm 3.2)::

    Σ_t logloss(p_t, y_t) <= Σ_t logloss(p_{k,t}, y_t) + ln K      (K = 6 experts; 7 with the twin)

An expert that cannot answer yet "sleeps": its log weight moves by the mixture's own log
likelihood (the specialists construction of Freund et al. 1997), which keeps the bound
over the rounds it was awake and leaves its relative weight unchanged.
``"fixed_share"``: the same, then ``w <- (1 - alpha) w + alpha / K`` (Herbster &
Warmuth 1998): regret ``ln K + (T - 1) H(alpha)``-type against the best *switching*
sequence; for drifting data.
``"stack"``: an online Bayesian logistic regression on the calibrated experts' logits
(prior mean ``1/K`` on each: start at the logit average); no worst-case bound, measured.
Measurements behind the default are in ``ops/bench/bench_experts.py``.

Purity: plain floats in a fixed order; the state is ``to_state`` (exact hex floats). The
ensemble learns each outcome once, through :meth:`Ensemble.learn_one`, which assesses the
sigma with the pre-learn state (the same numbers the prediction showed under the
prequential protocol) and then updates the aggregator, the calibrators and the experts.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Sequence

from imrisk.consumers.core.experts import (
    EXPERT_NAMES, BayesLogit, TwinExpert, expert_from_state, kalman_gains, logit, make_experts, probit_predictive,
)
from imrisk.schemas.events import TOL_EXPERT, TWIN_EXPERT
from imrisk.schemas.fastinit import written_out_init
from imrisk.consumers.core.model import ModelInputError, RiskModel, _check_label, as_features

__all__ = ["AGGREGATIONS", "BayesPlatt", "EnsembleView", "Ensemble"]

AGGREGATIONS = ("mixture", "fixed_share", "stack")
P_CLIP = 1e-6  # calibrated and published probabilities stay in [P_CLIP, 1 - P_CLIP]
# Not recalibrated: the base rate (a rate) and the Bayesian logistic regression on sigma.
# Chosen by measurement: on the simulator's oracle streams a Platt layer on `lr` cost
# 0.05-0.07 of the skill captured (cold, 3 seeds; ops/bench/bench_oracle.py); leaving
# `lr_log` uncalibrated as well raised the real-like streams' worst ECE from 0.025 to
# 0.037 (target 0.03; ops/bench/bench_experts.py), so `lr_log` keeps its calibrator.
# The physics twin (``twin=True``) is not recalibrated either: its empirical-Bayes Beta
# prior already is its calibration (ops/bench/bench_twin.py). Nor the grasp-tolerance model
# ``tol``: uncalibrated it captured 0.859 / 0.931 of the skill (cold / warm, mean of 20
# oracle streams) against 0.853 / 0.923 with a Platt layer, and on the 20 real-like streams
# both had the same worst ECE (0.025) and Brier excess over the truth (0.003).
_UNCALIBRATED = ("base", "lr", TWIN_EXPERT, TOL_EXPERT)


def _clip(p: float) -> float:
    return P_CLIP if p < P_CLIP else (1.0 - P_CLIP if p > 1.0 - P_CLIP else p)


class BayesPlatt:
    """Online Bayesian Platt scaling: ``sigmoid(a logit(p) + b)``, posterior over (a, b)
    by the Kalman step of :class:`~imrisk.consumers.core.experts.BayesLogit`, predictive
    by MacKay's probit approximation. Starts at the identity (``a = 1, b = 0``)."""

    def __init__(self, *, slope_var: float = 1.0, bias_var: float = 1.0) -> None:
        self.post = BayesLogit(2, prior_mean=[1.0, 0.0], prior_var=[slope_var, bias_var])
        self._last: tuple | None = None  # (p, a, v, u0, u1) of the last calibrate, for its learn

    # BayesLogit.predict/learn on phi = [logit(p), 1.0], written out for d = 2: the same
    # float operations in the same order (sum() is ((0.0 + x0) + x1); x * 1.0 == x exactly),
    # without the lists (the calibrators run three times per interaction).
    def _moments(self, p: float) -> tuple:
        last = self._last
        if last is not None and last[0] == p:
            return last
        l = logit(p)
        (m0, m1), (s00, s01, s10, s11) = self.post.m, self.post.s
        u0 = 0.0 + s00 * l + s01
        u1 = 0.0 + s10 * l + s11
        v = 0.0 + l * u0 + u1
        last = self._last = (p, 0.0 + m0 * l + m1, v if v > 0.0 else 0.0, u0, u1)
        return last

    def calibrate(self, p: float) -> float:
        _, a, v, _, _ = self._moments(p)
        return _clip(probit_predictive(a, v))

    def learn(self, p: float, y: bool) -> None:
        _, a, v, u0, u1 = self._moments(p)
        self._last = None
        g, c = kalman_gains(a, v, y)
        post = self.post
        m0, m1 = post.m
        post.m = [m0 + u0 * g, m1 + u1 * g]
        s00, s01, s10, s11 = post.s
        c0, c1 = c * u0, c * u1
        post.s = [s00 - c0 * u0, s01 - c0 * u1, s10 - c1 * u0, s11 - c1 * u1]
        post.n += 1

    def to_state(self) -> dict:
        return self.post.to_state()

    @classmethod
    def from_state(cls, d: Mapping[str, Any]) -> "BayesPlatt":
        c = cls()
        c.post = BayesLogit.from_state(d)
        return c


@written_out_init  # one a prediction
@dataclass(frozen=True, slots=True)
class EnsembleView:
    """One sigma seen by the ensemble. ``raw``/``calibrated``: per expert, None while it
    cannot answer; ``weights``: the aggregator's weight per expert (sum 1 over the experts
    that answered; for ``stack`` the normalised absolute coefficients); ``p_success``: the
    published P(success), None while no expert answers."""

    raw: dict[str, float | None]
    calibrated: dict[str, float | None]
    weights: dict[str, float]
    p_success: float | None


class Ensemble:
    """Experts + calibrators + aggregator of one model key (module docstring).

    ``gnb``: the predictor's :class:`RiskModel` (the ensemble learns it: do not learn it
    elsewhere). ``calibrate=False`` aggregates the raw experts (for measurement).
    ``twin=True`` adds the physics twin expert (:class:`~imrisk.consumers.core.experts.TwinExpert`,
    name ``twin``, last): the caller passes each sigma's twin counts ``(k, K)`` to
    :meth:`assess_xs` and :meth:`learn_xs` (``None``: no twin for it, the expert sleeps).
    The mixture's prior puts half its mass on the twin (it answers from the first
    interaction, the others need outcomes): the regret bound becomes ``ln 2`` against the
    twin and ``ln 12`` against each other expert, instead of ``ln 7`` for all.
    """

    FORMAT = "imrisk.consumers.core.aggregate.Ensemble"

    def __init__(self, gnb: RiskModel | None = None, *, aggregation: str = "mixture", alpha: float = 0.002,
                 calibrate: bool = True, twin: bool = False) -> None:
        if aggregation not in AGGREGATIONS:
            raise ModelInputError(f"must be one of {AGGREGATIONS}", reason="out_of_range", field="aggregation", value=aggregation)
        if not (0.0 <= alpha < 1.0):
            raise ModelInputError("must be in [0, 1)", reason="out_of_range", field="alpha", value=alpha)
        self.aggregation = aggregation
        self.alpha = float(alpha)
        self.calibrate = bool(calibrate)
        self.experts = make_experts(gnb)
        self.twin = bool(twin)
        if self.twin:
            self.experts[TWIN_EXPERT] = TwinExpert()
        self.names: tuple[str, ...] = tuple(self.experts)
        self.calibrators = {k: BayesPlatt() for k in self.names if k not in _UNCALIBRATED}
        self.log_w = {k: 0.0 for k in self.names}
        if self.twin:  # prior mass 1/2 on the twin, 1/2 shared by the others (see the class docstring)
            self.log_w[TWIN_EXPERT] = math.log(len(self.names) - 1)
        k = len(self.names)
        self.stacker = BayesLogit(k + 1, prior_mean=[1.0 / k] * k + [0.0], prior_var=[0.25] * k + [1.0])
        self.n_learned = 0

    @property
    def gnb(self) -> RiskModel:
        return self.experts["gnb"].model

    # ------------------------------------------------------------------ assess
    def _view(self, xs: list[float], gnb_p: Any = False, twin: tuple[int, int] | None = None) -> EnsembleView:
        names = self.names
        cals = self.calibrators if self.calibrate else {}
        raw: dict[str, float | None] = {}
        cal: dict[str, float | None] = {}
        awake = []
        for name, e in self.experts.items():
            if name == TWIN_EXPERT:
                p = None if twin is None else e.p_one(xs, *twin)
            else:
                p = gnb_p if name == "gnb" and gnb_p is not False else e.p_one(xs)
            raw[name] = p
            if p is None:
                cal[name] = None
                continue
            c = cals.get(name)
            cal[name] = c.calibrate(p) if c is not None else _clip(p)
            awake.append(name)
        if not awake:
            return EnsembleView(raw, cal, dict.fromkeys(names, 0.0), None)
        if self.aggregation == "stack":
            phi = [logit(cal[k]) if cal[k] is not None else 0.0 for k in names] + [1.0]
            p = _clip(self.stacker.predict(phi))
            mags = [abs(self.stacker.m[i]) if cal[k] is not None else 0.0 for i, k in enumerate(names)]
            tot = sum(mags)
            w = {k: (m / tot if tot > 0 else 0.0) for k, m in zip(names, mags)}
            return EnsembleView(raw, cal, w, p)
        log_w = self.log_w
        top = max([log_w[k] for k in awake])
        exp = math.exp
        ew = [exp(log_w[k] - top) for k in awake]
        z = sum(ew)
        w = dict.fromkeys(names, 0.0)
        p = 0.0
        for k, e in zip(awake, ew):
            wk = w[k] = e / z
            p += wk * cal[k]
        return EnsembleView(raw, cal, w, _clip(p))

    def assess_xs(self, xs: list[float], gnb_p: float | None | bool = False,
                  twin: tuple[int, int] | None = None) -> EnsembleView:
        """The view of validated features; ``gnb_p``: the GNB's P(success) if the caller has
        it already (``RiskModel.assess(xs).p_success``, the same number), to skip recomputing it;
        ``twin``: this sigma's twin counts ``(k, K)`` (``twin=True`` only)."""
        return self._view(xs, gnb_p, twin)

    def assess(self, sigma: Mapping[str, float] | Sequence[float]) -> EnsembleView:
        return self._view(as_features(sigma))

    def predict_proba_one(self, sigma) -> dict[bool, float] | None:
        p = self.assess(sigma).p_success
        return None if p is None else {True: p, False: 1.0 - p}

    # ------------------------------------------------------------------ learn
    def learn_xs(self, xs: list[float], y: bool, view: EnsembleView | None = None,
                  twin: tuple[int, int] | None = None) -> EnsembleView:
        """Learn one validated outcome; returns the pre-learn view it scored. ``twin``: the
        sigma's twin counts ``(k, K)``, learned into the twin expert after the outcome
        (``view``, if given, must have been assessed with the same counts)."""
        v = view if view is not None else self._view(xs, twin=twin)
        if v.p_success is not None:
            if self.aggregation == "stack":
                phi = [logit(v.calibrated[k]) if v.calibrated[k] is not None else 0.0 for k in self.names] + [1.0]
                self.stacker.learn(phi, y)
            else:
                log = math.log
                log_w = self.log_w
                lp_mix = log(v.p_success if y else 1.0 - v.p_success)
                for k, c in v.calibrated.items():
                    log_w[k] += lp_mix if c is None else log(c if y else 1.0 - c)
                top = max(log_w.values())
                for k in log_w:
                    log_w[k] -= top
                if self.aggregation == "fixed_share" and self.alpha > 0.0:
                    n = len(self.names)
                    z = sum(math.exp(lw) for lw in self.log_w.values())
                    for k in self.names:
                        w = math.exp(self.log_w[k]) / z
                        self.log_w[k] = math.log((1.0 - self.alpha) * w + self.alpha / n)
        for k, c in self.calibrators.items():
            p = v.raw[k]
            if p is not None:
                c.learn(p, y)
        for e in self.experts.values():
            e.learn_xs(xs, y)
        if twin is not None and self.twin:
            self.experts[TWIN_EXPERT].learn_twin(xs, *twin)
        self.n_learned += 1
        return v

    def learn_one(self, sigma, success) -> EnsembleView:
        xs = as_features(sigma)
        return self.learn_xs(xs, _check_label(success))

    # ------------------------------------------------------------------ state
    def to_state(self) -> dict:
        return {"format": self.FORMAT, "aggregation": self.aggregation, "alpha": self.alpha.hex(),
                "calibrate": self.calibrate, "n_learned": self.n_learned, "twin": self.twin,
                "experts": {k: e.to_state() for k, e in self.experts.items()},
                "calibrators": {k: c.to_state() for k, c in self.calibrators.items()},
                "log_w": {k: v.hex() for k, v in self.log_w.items()}, "stacker": self.stacker.to_state()}

    @classmethod
    def from_state(cls, d: Mapping[str, Any]) -> "Ensemble":
        if not isinstance(d, Mapping) or d.get("format") != cls.FORMAT:
            raise ModelInputError("not an Ensemble snapshot", reason="unknown_kind", field="format",
                                  value=d.get("format") if isinstance(d, Mapping) else type(d).__name__)
        twin = bool(d.get("twin", False))
        e = cls(aggregation=d["aggregation"], alpha=float.fromhex(d["alpha"]), calibrate=bool(d["calibrate"]), twin=twin)
        names = EXPERT_NAMES + ((TWIN_EXPERT,) if twin else ())
        if set(d["experts"]) != set(names):
            raise ModelInputError(f"experts must be {names}", reason="bad_snapshot", field="experts", value=sorted(d["experts"]))
        e.experts = {k: expert_from_state(d["experts"][k]) for k in names}
        e.calibrators = {k: BayesPlatt.from_state(v) for k, v in d["calibrators"].items()}
        e.log_w = {k: float.fromhex(v) for k, v in d["log_w"].items()}
        e.stacker = BayesLogit.from_state(d["stacker"])
        e.n_learned = int(d["n_learned"])
        return e
