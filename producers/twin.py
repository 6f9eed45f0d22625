"""The physics twin of a Detection (issue #14): K simulations of the task with offsets
drawn from N(0, sigma^2), before the task runs.

What it answers: "if a part of this task lies at the task's nominal start pose and the
robot plans from an estimate off by an offset ~ N(0, sigma^2) (eq. 9-10), how often does
the pick-and-place succeed?" That is the sigma-only oracle ``p(sigma)`` of Dataset 1
(``ops/bench/bench_oracle.py``) estimated by Monte Carlo; its Beta-smoothed fraction is the
``twin`` expert (``consumers/core/experts.py`` :class:`TwinExpert`).

Limits, by construction:

* the twin never uses the detection's estimated pose (in simulation that would be the
  answer itself: the estimate carries the actual offset); it knows only sigma and the task;
* it assumes the offset is unbiased and Gaussian with the reported sigma: a precise but
  biased estimate (Dataset 2) looks safe to it; the OOD tests are what flag that case;
* it exists only for tasks and configurations in ``producers/registry.py``; any other gives
  a Twin with status ``unavailable``.

Determinism: the offsets come from ``numpy.random.default_rng(seed)`` with
``seed = twin_seed(detection)`` (SHA-256 of the detection's identity), and the simulator
is deterministic (``producers/sim.py``), so any worker, any time, gives the same counts.
"""

from __future__ import annotations

import hashlib
import time
from typing import Iterable

import numpy as np

from imrisk.schemas import Detection, Twin
from imrisk.schemas.errors import ConfigError

from .task import compose, pose_from_xyzrpy

__all__ = ["twin_seed", "twin_offsets", "simulate_offsets", "run_twin", "unavailable_twin"]


def twin_seed(det: Detection) -> int:
    """A uint64 from the detection's identity (mission, interaction, source, seq)."""
    ident = f"{det.mission_id}/{det.interaction_id}/{det.source}/{det.seq}".encode()
    return int.from_bytes(hashlib.sha256(ident).digest()[:8], "big")


def twin_offsets(seed: int, sigma, k: int) -> np.ndarray:
    """(k, 6) offsets ``default_rng(seed).normal(0, 1, (k, 6)) * sigma`` (eq. 9, object frame)."""
    return np.random.default_rng(seed).normal(0.0, 1.0, (k, 6)) * np.asarray(sigma, dtype=float)


def simulate_offsets(sim, offsets: Iterable) -> list[bool]:
    """Success of each offset: the part at the task's start pose, the plan from the start
    pose composed with the offset (eq. 10). ``sim``: a :class:`~imrisk.producers.sim.Simulator`."""
    true = sim.task.start_pose
    return [bool(sim.run(compose(true, pose_from_xyzrpy(off)), true).success) for off in offsets]


def _envelope(det: Detection) -> dict:
    return dict(mission_id=det.mission_id, interaction_id=det.interaction_id, detection_source=det.source,
                detection_seq=det.seq, model_key=det.model_key)


def run_twin(sim, det: Detection, k: int, worker: str = "", outcomes: list | None = None) -> Twin:
    """The Twin of `det`: `k` simulations on `sim` (a Simulator of the detection's task);
    each simulation's success is appended to ``outcomes`` if given."""
    seed = twin_seed(det)
    t0 = time.perf_counter()
    wins = simulate_offsets(sim, twin_offsets(seed, det.sigma, k))
    if outcomes is not None:
        outcomes.extend(wins)
    return Twin(**_envelope(det), status="ok", n_sims=k, n_success=sum(wins), seed=seed,
                sim_s=time.perf_counter() - t0, worker=worker)


def unavailable_twin(det: Detection, err: ConfigError, worker: str = "") -> Twin:
    """The Twin of a detection the simulator does not know (its task or configuration)."""
    return Twin(**_envelope(det), status="unavailable", n_sims=0, n_success=0, seed=twin_seed(det),
                sim_s=None, worker=worker, reason=f"{err.reason}: {err.field}={err.value!r}")
