"""Instructions an interaction, counted by valgrind: the predictor's paths without the machine's noise.

On a shared 2-core VM the same code's timings swing by a third from one run to the next
(docs/speed.md), so a 5 % gain cannot be told from noise by a clock. The instructions a
path executes can: valgrind's cachegrind counts them (``I refs``), and with the
background threads pinned (``OPENBLAS_NUM_THREADS=1``, Arrow's system allocator instead
of its default pool, mimalloc in this pyarrow wheel, ``PYTHONHASHSEED=0``) a per-interaction count repeats to ~0.06 % at
the default ``--n`` (one event a payload). Without the pinning it drifted by up to 25 %. A
figure per payload of ``--rows 15`` rests on fewer payloads, so it resolves to ~0.6 %.

Each path runs in a child process under valgrind: the same setup in every child (the
imports, ``--n`` interactions as pre-encoded payloads and as decoded events, the trusted
metadata warmed as a running service has it, the heap settled as `imrisk predictor`
settles it), then the path over its ``--n`` interactions. A child with no path gives the
setup alone, and each figure is ``(its count - the setup's) / n``:

- ``intake``: the payloads through `batch_intake.feed_many` (256 at a time, admitted
  there), a figure per payload;
- ``core``: `PredictorCore.on_event` over the decoded events;
- ``one_by_one`` (the baseline: the pre-#17 path): each payload through `Intake.feed`
  (`codec.decode`), each event through `on_event`, each output encoded by `codec.encode`;
- ``batched`` (`PredictorService`'s fold): `feed_many` of 256 payloads, `on_event` in
  arrival order, each stream's output stamped and encoded as one payload (`columnar`).

No threads and no zenoh: what imrisk's own code executes (`bench_predictor` measures the
service with both, in CPU seconds). Printed: instructions a unit and batched / one_by_one.
``--rows K``: payloads of K Detections then their K Outcomes, as in `bench_predictor`.

    python -m imrisk.ops.bench.bench_instructions [--n 1000] [--rows 1] [--quick] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor

PATHS = ("intake", "core", "one_by_one", "batched")
CHUNK = 256  # payloads a batch (the service's batch_max)
PINNED = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
          "ARROW_DEFAULT_MEMORY_POOL": "system", "PYTHONHASHSEED": "0"}
_IREFS = re.compile(r"I\s+refs:\s+([\d,]+)")


def instructions(stderr: str) -> int:
    """The ``I refs`` count of a cachegrind run's report (ValueError if it holds none)."""
    m = _IREFS.search(stderr)
    if m is None:
        raise ValueError(f"no 'I refs' line in valgrind's report: {stderr[-400:]!r}")
    return int(m.group(1).replace(",", ""))


def _child(path: str, n: int, rows: int) -> None:
    """One counted run: the common setup, then ``path`` over ``n`` interactions (``none``: setup only)."""
    from dataclasses import replace

    from imrisk.consumers.core.predictor import PredictorCore
    from imrisk.ops import heap
    from imrisk.ops.bench.bench_predictor import M, _payloads
    from imrisk.schemas import codec, columnar, decode
    from imrisk.schemas.batch_intake import feed_many
    from imrisk.schemas.events import stamp_events
    from imrisk.schemas.intake import Intake

    items = _payloads(n, rows=rows)
    events = [e for p, _ in items for e in decode(p)]
    feed_many(Intake(lambda ev, key: None, component="warm"), items[:2 * CHUNK])  # metadata a service has seen
    intake = Intake(lambda ev, key: None, component="bench")
    core = PredictorCore("live", metrics_every=10**9)
    heap.settle()
    if path == "intake":
        for lo in range(0, len(items), CHUNK):
            feed_many(intake, items[lo:lo + CHUNK])
    elif path == "core":
        for ev in events:
            core.on_event(ev)
    elif path == "one_by_one":
        seqs: dict[str, int] = {}
        for payload, key in items:
            for ev in intake.feed(payload, key):
                for out in core.on_event(ev):
                    s = seqs[out.KIND] = seqs.get(out.KIND, 0) + 1
                    codec.encode(replace(out, source="gnb-bench", seq=s))
    elif path == "batched":
        seqs = {}
        for lo in range(0, len(items), CHUNK):
            out = []
            for ev, _ in feed_many(intake, items[lo:lo + CHUNK]).events:
                out += core.on_event(ev)
            streams: dict[tuple[str, str], list] = {}
            for ev in out:
                streams.setdefault((ev.mission_id, ev.KIND), []).append(ev)
            for (mission, kind), evs in streams.items():
                columnar.encode(stamp_events(evs, kind=kind, mission_id=mission, source="gnb-bench",
                                             first_seq=seqs.get(kind, 1)))
                seqs[kind] = seqs.get(kind, 1) + len(evs)
    elif path != "none":
        raise SystemExit(f"unknown path {path!r}")
    if path in ("core", "one_by_one", "batched") and core.counts["predicted"] != n:
        raise SystemExit(f"{path}: predicted {core.counts['predicted']} of {n}")  # the count would be a lie


def count(path: str, n: int, rows: int) -> int:
    """Instructions of one child run under cachegrind (the whole process)."""
    cmd = ["valgrind", "--tool=cachegrind", "--cache-sim=no", "--cachegrind-out-file=/dev/null",
           sys.executable, "-m", "imrisk.ops.bench.bench_instructions", "--child", path, str(n), str(rows)]
    r = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, **PINNED})
    if r.returncode != 0:
        raise RuntimeError(f"{path}: valgrind run failed (rc {r.returncode}): {r.stderr[-600:]}")
    return instructions(r.stderr)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench_instructions", description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1000, help="interactions (default 1000)")
    ap.add_argument("--rows", type=int, default=1, help="events a payload, as in bench_predictor (default 1)")
    ap.add_argument("--quick", action="store_true", help="--n 300")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--child", nargs=3, metavar=("PATH", "N", "ROWS"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        _child(args.child[0], int(args.child[1]), int(args.child[2]))
        return 0
    n = 300 if args.quick else args.n
    if n < 1:
        ap.error(f"--n={n}: must be >= 1")
    if args.rows < 1:
        ap.error(f"--rows={args.rows}: must be >= 1")
    if shutil.which("valgrind") is None:
        print("bench_instructions: needs valgrind on PATH (Debian: apt install valgrind); nothing counted",
              file=sys.stderr)
        return 2
    print(f"counting instructions under valgrind: setup, then {', '.join(PATHS)} over {n} interactions "
          f"({args.rows} event(s) a payload), two runs at a time ...", file=sys.stderr, flush=True)
    todo = ("none",) + PATHS
    done: list[str] = []

    def counted(path: str) -> int:
        c = count(path, n, args.rows)
        done.append(path)
        print(f"  [{len(done)}/{len(todo)}] {'setup' if path == 'none' else path}: {c:,} instructions",
              file=sys.stderr, flush=True)
        return c
    with ThreadPoolExecutor(max_workers=2) as pool:  # each run is one process on one core
        counts = dict(zip(todo, pool.map(counted, todo)))
    setup = counts["none"]
    payloads = 2 * -(-n // args.rows)
    per = {p: round((counts[p] - setup) / (payloads if p == "intake" else n)) for p in PATHS}
    res = {"n": n, "rows": args.rows, "setup_instructions": setup, "instructions_per_payload_intake": per["intake"],
           "instructions_per_interaction": {p: per[p] for p in PATHS if p != "intake"},
           "batched_over_one_by_one": round(per["batched"] / per["one_by_one"], 3)}
    if args.json:
        print(json.dumps(res))
        return 0
    print(f"instructions (valgrind), {n} interactions, {args.rows} event(s) a payload; setup {setup:,} subtracted")
    print(f"  intake       {per['intake']:>11,} a payload (feed_many, {CHUNK} at a time)")
    for p in ("core", "one_by_one", "batched"):
        print(f"  {p:<12} {per[p]:>11,} an interaction")
    print(f"  batched / one_by_one: {res['batched_over_one_by_one']:.3f}  "
          f"(the core is {per['core'] / per['batched']:.0%} of batched)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
