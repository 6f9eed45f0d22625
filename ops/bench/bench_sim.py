"""Benchmark of the pybullet simulation producer (not a test).

Prints interactions/s with 1 and 2 worker processes (each its own Simulator) on the
same sampled Dataset-1 interactions, physics steps per interaction, the success
rate and failure-mode mix of N sampled interactions (fixed seed) next to the
paper's 641/1000, and the fidelity margin: success/failure agreement between the
default configuration key and its ``-fine`` physics profile (dt/2) on the same
``--fidelity-n`` detections, with every disagreement listed (its estimation offset in
the object frame and both failure modes).  Timings swing between runs; compare the
ratios.

    python -m imrisk.ops.bench.bench_sim [--n 1000] [--seed 0] [--speed-n 200] [--fidelity-n 400]
"""

from __future__ import annotations

import argparse
import collections
import multiprocessing as mp
import os
import time

import numpy as np

from imrisk.producers.mission import MissionPlan, plan_detections
from imrisk.producers.perception import sample_detection
from imrisk.producers.sim import FAILURE_MODES, Simulator
from imrisk.producers.task import DEFAULT_TASK, XI0, relative, xyzrpy_from_pose
from imrisk.producers.registry import CONFIG_KEY, CONFIGS

PAPER_SUCCESS = 641
PAPER_N = 1000

_sim: Simulator | None = None
_sims: dict[str, Simulator] = {}


def _init_worker() -> None:
    global _sim
    _sim = Simulator()


def _run_one(est: np.ndarray) -> tuple[bool, str, int]:
    r = _sim.run(est, XI0)
    return r.success, r.failure_mode, r.steps


def _run_keyed(job: tuple[str, np.ndarray]) -> tuple[bool, str]:
    key, est = job
    if key not in _sims:
        _sims[key] = Simulator(DEFAULT_TASK, CONFIGS[key])
    r = _sims[key].run(est, DEFAULT_TASK.start_pose)
    return r.success, r.failure_mode


def fidelity(n: int, seed: int = 2024, workers: int = 2) -> dict:
    """Agreement of ``CONFIG_KEY`` and ``CONFIG_KEY-fine`` on ``n`` mission detections."""
    ests = [d.estimated_pose.as_array() for d in plan_detections(MissionPlan("fidelity", interactions=n, seed=seed))]
    fine = CONFIG_KEY + "-fine"
    ctx = mp.get_context("spawn")
    with ctx.Pool(workers) as pool:
        res = pool.map(_run_keyed, [(k, e) for k in (CONFIG_KEY, fine) for e in ests], chunksize=10)
    a, b = res[:n], res[n:]
    diff = [dict(i=i + 1, offset=[round(float(x), 4) for x in xyzrpy_from_pose(relative(DEFAULT_TASK.start_pose, ests[i]))],
                 coarse=a[i][1], fine=b[i][1]) for i in range(n) if a[i][0] != b[i][0]]
    return dict(n=n, seed=seed, agree=n - len(diff), agreement=(n - len(diff)) / n,
                success_coarse=sum(s for s, _ in a), success_fine=sum(s for s, _ in b), disagreements=diff)


def _detections(seed: int, n: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [sample_detection(rng, XI0).estimated_pose for _ in range(n)]


def _throughput(ests: list[np.ndarray], workers: int) -> tuple[float, list]:
    ctx = mp.get_context("spawn")
    with ctx.Pool(workers, initializer=_init_worker) as pool:
        pool.map(_run_one, ests[: 2 * workers], chunksize=1)  # warm up (build the worlds)
        t0 = time.perf_counter()
        out = pool.map(_run_one, ests, chunksize=8)
        dt = time.perf_counter() - t0
    return len(ests) / dt, out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1000, help="sampled interactions for the outcome mix (0: skip)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--speed-n", type=int, default=200, help="interactions per throughput run (0: skip)")
    ap.add_argument("--fidelity-n", type=int, default=400, help="detections for the dt vs dt/2 agreement (0: skip)")
    ap.add_argument("--quick", action="store_true", help="--n 200 --speed-n 100 --fidelity-n 100")
    args = ap.parse_args(argv)
    if args.quick:
        args.n, args.speed_n, args.fidelity_n = 200, 100, 100

    if args.speed_n:
        speed_ests = _detections(args.seed + 1, args.speed_n)
        load0 = os.getloadavg()[0]
        rate1, out1 = _throughput(speed_ests, 1)
        rate2, out2 = _throughput(speed_ests, 2)
        assert out1 == out2, "1- and 2-worker runs must give identical outcomes"
        steps = np.array([s for _, _, s in out1])
        print(f"throughput, {args.speed_n} interactions: 1 worker {rate1:.1f}/s, 2 workers {rate2:.1f}/s "
              f"(ratio {rate2 / rate1:.2f}); target >= 20/s with 2 workers: {rate2 / 20:.2f} of target; "
              f"1-min load average {load0:.1f} before, {os.getloadavg()[0]:.1f} after, on {os.cpu_count()} cores")
        print(f"steps/interaction: mean {steps.mean():.0f}, median {np.median(steps):.0f}, "
              f"max {steps.max()} ({steps.mean() * CONFIGS[CONFIG_KEY].dt_s:.2f} s sim time at dt {CONFIGS[CONFIG_KEY].dt_s:.5f} s); "
              f"{1e3 / rate1:.1f} ms/interaction, {1e6 / rate1 / steps.mean():.0f} µs/step on one core")

    if args.n:
        ests = _detections(args.seed, args.n)
        t0 = time.perf_counter()
        _, out = _throughput(ests, 2)
        wall = time.perf_counter() - t0
        succ = sum(s for s, _, _ in out)
        modes = collections.Counter(m for _, m, _ in out)
        print(f"Dataset 1, seed {args.seed}: {succ}/{args.n} successes ({succ / args.n:.3f}); paper "
              f"{PAPER_SUCCESS}/{PAPER_N} ({PAPER_SUCCESS / PAPER_N:.3f}); ratio {succ / args.n / (PAPER_SUCCESS / PAPER_N):.2f}"
              f"  [{wall:.1f} s wall, 2 workers]")
        print("failure modes: " + ", ".join(f"{m} {modes.get(m, 0)}" for m in FAILURE_MODES))
    if args.fidelity_n:
        t0 = time.perf_counter()
        f = fidelity(args.fidelity_n)
        print(f"fidelity {CONFIG_KEY} (dt {CONFIGS[CONFIG_KEY].dt_s:.5f} s) vs {CONFIG_KEY}-fine (dt/2), "
              f"{f['n']} mission detections (seed {f['seed']}): {f['agree']}/{f['n']} agree "
              f"({f['agreement']:.2%}; bar 98.5%); successes {f['success_coarse']} vs {f['success_fine']}"
              f"  [{time.perf_counter() - t0:.0f} s]")
        for d in f["disagreements"]:
            print(f"  #{d['i']}: offset xyz [m] {d['offset'][:3]} rpy [rad] {d['offset'][3:]}: "
                  f"{d['coarse']} at dt, {d['fine']} at dt/2")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
