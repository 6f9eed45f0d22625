"""`imrisk mission run`: a whole mission on one machine, embedded.

This process is the zenoh router (listening on loopback), and runs the recorder and
the predictor in-process; K simulation workers run as separate processes (one pybullet
each) that connect to it. Other machines can join the same mission by connecting to
``--listen`` (more `imrisk sim-worker`s, vessel systems subscribing to predictions).

Isolation: the embedded recorder and predictor serve this mission only, and the workers
it starts are bound to it (``imrisk sim-worker --mission``): another mission that reaches
this endpoint never gets its tasks run here, and this mission never uses another's
workers. A busy ``--listen`` endpoint fails at once (exit 2, naming it);
``--listen tcp/127.0.0.1:0`` takes a free port and prints the endpoint it bound.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

from imrisk.ops import heap
from imrisk.ops.procs import stop_all
from imrisk.schemas.vocabulary import PROTOCOLS


def add_arguments(parent: argparse.ArgumentParser) -> None:
    actions = parent.add_subparsers(dest="action", metavar="ACTION", required=True)
    p = actions.add_parser(
        "run", help="run one mission: detections -> predictions -> simulated outcomes -> store",
        description="Run one mission on this machine: this process is the router and runs the recorder and the "
                    "predictor; --workers pybullet workers run as processes (or --connect drives a mission on a "
                    "running `imrisk up`). Prints a summary; the mission is in --store for `imrisk report`.")
    p.add_argument("--store", default="store", help="store directory (Parquet + MCAP; created if missing; default ./store)")
    p.add_argument("--interactions", type=int, default=1000, help="interactions in the mission (default 1000, the paper's)")
    p.add_argument("--workers", type=int, default=2, help="simulation worker processes to start (default 2; 0 = use workers already on the bus)")
    p.add_argument("--seed", type=int, default=0,
                   help="seed of the perception sampler (default 0). The same seed and config give the same mission: "
                        "pooling two such missions counts it twice (`imrisk report` warns)")
    p.add_argument("--perception", choices=["sampled", "candidates", "perfect"], default="sampled",
                   help="sampled: eq. 8-10 (Dataset 1); candidates: eq. 11 biased candidate sets (Dataset 2); perfect: σ = 0")
    p.add_argument("--candidates-file", default=None, help="real candidate set (.npz, see producers/perception.py) for --perception candidates")
    p.add_argument("--in-flight", type=int, default=None, help="interactions whose physics run at once (default = workers)")
    p.add_argument("--protocol", choices=PROTOCOLS, default="prequential",
                   help="prequential: the paper's protocol (default); live: each task waits for its prediction")
    p.add_argument("--mission-id", default=None, help="mission id (default m-<UTC time>)")
    p.add_argument("--listen", default="tcp/127.0.0.1:7447",
                   help="endpoint this mission's router listens on (default tcp/127.0.0.1:7447; port 0: a free port, "
                        "printed)")
    p.add_argument("--connect", default=None, metavar="ENDPOINT",
                   help="drive a mission on a running pipeline (imrisk up) instead of embedding router, recorder and predictor")
    p.add_argument("--zenoh-config", default=None, metavar="FILE",
                   help="zenoh json5 config for --connect (e.g. the TLS/user config of a locked-down router); "
                        "also given to the workers this command starts")
    p.add_argument("--policy", default=None, metavar="FILE", help="decision policy JSON (see README: consequence cost and thresholds)")
    p.add_argument("--rerun", default=None, metavar="save:FILE|spawn|connect:ADDR", help="stream the mission to rerun")
    p.add_argument("--resume", default=None, metavar="MISSION",
                   help="continue MISSION after any outage: read what the store/history holds and run only what has "
                        "no outcome (same --interactions/--seed/--perception as the first run)")
    p.add_argument("--wait-workers-s", type=float, default=60.0, metavar="S",
                   help="wait up to S seconds for the simulation workers to join before the first task "
                        "(default 60; with --workers 0, for one worker of this mission or of none)")
    p.add_argument("--deadline-s", type=float, default=600.0, metavar="S",
                   help="a task with no outcome for S seconds fails the mission (default 600: a shorter partition "
                        "only makes it wait, with its status on the progress bar and in the log)")
    p.add_argument("--ack-deadline", type=float, default=30.0, metavar="S",
                   help="detections and the plan that no recorder acknowledges within S seconds (a put the router "
                        "dropped, e.g. refused by an ACL; no recorder) raise an `unacknowledged` Alert naming the key "
                        "and seqs, shown on the progress bar and in the summary (default 30; 0: off)")
    p.add_argument("--twin", type=int, default=0, metavar="K",
                   help="physics twin (off by default, 0): before each task a worker runs K simulations with offsets "
                        "drawn from N(0, sigma^2) and the predictor adds their Beta-smoothed success fraction as an "
                        "expert, usable from interaction 1; costs K simulations per interaction (K = 32: ~33x the "
                        "physics of a plain interaction; ops/bench/bench_twin.py). With --connect the pipeline's "
                        "predictor must run with --twin (imrisk up --twin)")
    from .cmd_predictor import add_hold_arguments
    add_hold_arguments(p)
    p.add_argument("--json", action="store_true", help="print one JSON summary object instead of text")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _check(args: argparse.Namespace) -> None:
    """What MissionPlan cannot see (it validates interactions, in-flight, perception, protocol)."""
    from imrisk.schemas.errors import ConfigError

    from .cmd_predictor import check_hold_arguments
    check_hold_arguments(args)
    if args.workers < 0 or args.workers > 64:
        raise ConfigError("must be 0..64", field="--workers", value=args.workers)
    if args.zenoh_config and not args.connect:
        raise ConfigError("only with --connect (the embedded mission is its own router)", field="--zenoh-config",
                          value=args.zenoh_config)
    if args.resume is not None and args.mission_id is not None and args.mission_id != args.resume:
        raise ConfigError("--resume names the mission already", field="--mission-id", value=args.mission_id)
    if not args.deadline_s > 0:
        raise ConfigError("must be > 0", field="--deadline-s", value=args.deadline_s)
    if not (args.ack_deadline >= 0 and args.ack_deadline < float("inf")):
        raise ConfigError("must be a number of seconds >= 0 (0: off)", field="--ack-deadline", value=args.ack_deadline)
    if not args.wait_workers_s > 0:
        raise ConfigError("must be > 0", field="--wait-workers-s", value=args.wait_workers_s)
    if args.candidates_file and args.perception != "candidates":
        raise ConfigError("only with --perception candidates", field="--candidates-file", value=args.candidates_file)


def run(args: argparse.Namespace) -> int:
    _check(args)
    from imrisk.storage.layout import store_dir
    if not args.connect:  # the embedded recorder writes there (with --connect the pipeline's does)
        store_dir(args.store, create=True)
    from imrisk.consumers.services.predictor_service import PredictorService
    from imrisk.consumers.services.recorder import Recorder
    from imrisk.producers.mission import MissionDriver, MissionPlan
    from imrisk.storage.compaction import CompactionPolicy

    from .policy import load_policies

    mission_id = args.resume or args.mission_id or "m-" + dt.datetime.now(dt.timezone.utc).strftime("%Y%m%d-%H%M%S")
    in_flight = args.in_flight if args.in_flight is not None else max(1, args.workers)
    plan = MissionPlan(mission_id, interactions=args.interactions, seed=args.seed, perception=args.perception,
                       in_flight=in_flight, protocol=args.protocol, candidates_file=args.candidates_file,
                       twin_k=args.twin,
                       # its own workers' outcomes only (with --workers 0: whichever workers are on the bus)
                       outcome_sources=_worker_prefix(mission_id) if args.workers > 0 else "")
    default_policy, policies = load_policies(args.policy)
    store = Path(args.store)
    procs: list[subprocess.Popen] = []
    signal.signal(signal.SIGTERM, _interrupt)  # stop like Ctrl-C: workers ended, store flushed
    if args.connect:
        return _run_connected(args, plan)
    with _open_router(args.listen) as bus:
        endpoint = _bound_endpoint(bus, args.listen)
        if endpoint != args.listen or not args.json:
            print(f"mission {mission_id}: listening on {endpoint}", file=sys.stderr, flush=True)
        # its driver always announces the plan: events of this mission wait (bounded) for it
        recorder = Recorder(bus, store, mission_id=mission_id, compaction=CompactionPolicy(), require_plan=True).start()
        history = None
        if args.resume:  # the predictor rebuilds from what this store holds, as `imrisk predictor` does
            from imrisk.schemas.transport.history import fetch_history
            history = lambda kind: fetch_history(bus, mission_id, kind, timeout_s=10.0)  # noqa: E731
        predictor = PredictorService(bus, mission_id=mission_id, protocol=args.protocol, policies=policies,
                                     default_policy=default_policy, hold_alert_s=args.hold_alert,
                                     hold_timeout_s=args.hold_timeout, history=history, require_plan=True,
                                     twin=plan.twin_k > 0).start()
        heap.settle()  # start-up state out of every later collection (ops/heap.py)
        rerun = None
        if args.rerun:
            from imrisk.consumers.services.rerun_live import attach_live
            rerun = attach_live(bus, mission_id, args.rerun)
        try:
            driver = MissionDriver(bus, plan, progress=not args.no_progress and not args.json,
                                   resume=bool(args.resume), deadline_s=args.deadline_s,
                                   ack_deadline_s=args.ack_deadline or None)
            driver.announce()  # before the workers start: from now on the mission's bounds hold
            procs += _spawn_workers(args.workers, endpoint, mission_id)
            driver.wait_for_workers(max(1, args.workers), timeout_s=args.wait_workers_s)
            summary = driver.run()
            t_idle = time.monotonic()
            summary["predictor_idle"] = predictor.wait_idle(60)  # False: it still held something after 60 s
            summary["idle_wait_s"] = round(time.monotonic() - t_idle, 3)
            predictor.close(final_metrics=True)
            time.sleep(0.2)
            recorder.flush()
        finally:
            stop_all(procs)
            if rerun is not None:
                rerun.close()
            predictor.close(final_metrics=False)
            recorder.close()
        summary.update(_models_summary(predictor.core.metrics_event(k, mission_id) for k in predictor.core.models))
        summary["predictor"] = dict(predictor.core.counts)
        # events of interactions the plan did not announce: held, then dead-lettered
        summary["unannounced"] = {"recorder": recorder.intake.counters["rejects.unannounced"],
                                  "predictor": sum(s.counters["rejects.unannounced"] for s in predictor.subscribers)}
        summary["unannounced_held_peak"] = {"recorder": recorder.intake.held_peak,
                                            "predictor": max(s.held_peak for s in predictor.subscribers)}
        summary["store"] = str(store)
    if args.json:
        print(json.dumps(summary))
    else:
        _print_summary(summary)
    return 0


def _interrupt(*_) -> None:
    raise KeyboardInterrupt


def _open_router(listen: str):
    """The mission's router session; a busy endpoint is a clear, typed error at once."""
    from imrisk.schemas.errors import BusError, ConfigError
    from imrisk.schemas.transport.bus import ADMINSPACE_READ, Bus, BusConfig

    extra = ADMINSPACE_READ if listen.endswith(":0") else {}
    try:
        return Bus.open(BusConfig(mode="router", listen=(listen,), extra=extra), component="mission")
    except BusError as err:
        if "already in use" in str(err):
            raise ConfigError("the endpoint is busy (another mission run or router?): pick another port, or "
                              "tcp/127.0.0.1:0 for a free one", reason="endpoint_busy", field="--listen",
                              value=listen) from None
        raise


def _bound_endpoint(bus, listen: str) -> str:
    """`listen` itself, or with port 0 the endpoint the OS bound."""
    if not listen.endswith(":0"):
        return listen
    from imrisk.schemas.errors import BusError
    host = listen.rsplit(":", 1)[0]
    for loc in bus.locators():
        if loc.rsplit(":", 1)[0] == host:
            return loc
    raise BusError("could not read the port the router bound", reason="no_locator", field="--listen", value=listen)


def _worker_prefix(mission_id: str) -> str:
    """What the sources of the workers `_spawn_workers` starts begin with (`incarnation_id`
    keeps the first 57 characters of ``<mission>-sim<k>``): the plan's ``outcome_sources``."""
    return f"{mission_id}-sim"[:57]


def _spawn_workers(n: int, endpoint: str, mission_id: str, zenoh_config: str | None = None) -> list[subprocess.Popen]:
    """K workers bound to this mission (they serve no other)."""
    zc = ["--zenoh-config", zenoh_config] if zenoh_config else []
    return [subprocess.Popen([sys.executable, "-m", "imrisk.ops.cli", "sim-worker", "--connect", endpoint,
                              "--id", f"{_worker_prefix(mission_id)}{k + 1}", "--mission", mission_id] + zc,
                             stdout=subprocess.DEVNULL) for k in range(n)]


def _run_connected(args: argparse.Namespace, plan) -> int:
    """Drive on a running pipeline: its predictor predicts, its recorder stores."""
    from imrisk.producers.mission import MissionDriver
    from imrisk.schemas.transport.bus import Bus, BusConfig

    latest: dict[str, object] = {}
    procs = _spawn_workers(args.workers, args.connect, plan.mission_id, args.zenoh_config)
    cfg = BusConfig(mode=None if args.zenoh_config else "client", connect=(args.connect,), config_file=args.zenoh_config)
    try:
        with Bus.open(cfg, component="mission") as bus:
            bus.subscribe(f"imrisk/{plan.mission_id}/metrics/*", lambda ev, key: latest.__setitem__(ev.model_key, ev))
            driver = MissionDriver(bus, plan, progress=not args.no_progress and not args.json,
                                   resume=bool(args.resume), deadline_s=args.deadline_s,
                                   ack_deadline_s=args.ack_deadline or None)
            driver.wait_for_workers(max(1, args.workers), timeout_s=args.wait_workers_s)
            summary = driver.run()
            end = time.monotonic() + 15
            while time.monotonic() < end and not any(m.n_outcomes >= plan.interactions for m in latest.values()):
                time.sleep(0.1)
    finally:
        stop_all(procs)
    summary.update(_models_summary(latest.values()))
    summary["store"] = "(the pipeline's recorder)"
    print(json.dumps(summary)) if args.json else _print_summary(summary)
    return 0


def _models_summary(metrics) -> dict:
    """Per model key, from Metrics events (embedded or received): one summary shape for both."""
    out = {}
    for m in metrics:
        out[m.model_key] = {"n_predicted": m.n_predicted, "accuracy": m.accuracy, "brier": m.brier,
                            "log_loss": m.log_loss, "ece": m.ece,
                            "confusion": {"FF": m.cm_ff, "FS": m.cm_fs, "SF": m.cm_sf, "SS": m.cm_ss},
                            "ece_calibrated": json.loads(m.calibration_json).get("ece_calibrated")}
    first = next(iter(out.values()), {})
    return {"accuracy": first.get("accuracy"), "confusion": first.get("confusion"), "models": out}


def _print_summary(s: dict) -> None:
    n = s["interactions"]
    print(f"mission {s['mission_id']}: {n} interactions, {s['successes']} successes "
          f"({s['successes'] / n:.1%}; paper: 641/1000), {s['interactions_per_s']} interactions/s "
          f"on {s['workers']} workers")
    print("failure modes: " + ", ".join(f"{k} {v}" for k, v in s["failure_modes"].items()))
    for key, m in s["models"].items():
        if m["accuracy"] is not None:
            c = m["confusion"]
            print(f"model {key}: prequential accuracy {m['accuracy']:.1%} over {m['n_predicted']} predictions "
                  f"(paper: 67%); confusion FF {c['FF']} FS {c['FS']} SF {c['SF']} SS {c['SS']} "
                  f"(paper: 127 231 98 543); Brier {m['brier']:.3f}")
    for key, what in (s.get("unacknowledged") or {}).items():  # puts no recorder acknowledged
        print(f"UNACKNOWLEDGED {key}: {what} (dropped at the router, or no recorder stored them)")
    print(f"store: {s['store']}  — next: imrisk report --store {s['store']} --mission {s['mission_id']}")
