"""`imrisk bench [--quick] [--json] [NAME ...]`: every benchmark, each figure beside its
baseline measured in the same run (ratios, not wall-clock claims).

Benchmarks are the modules `imrisk.ops.bench.bench_<name>`; each runs in its own
process (so one's imports and threads don't disturb another's timings) with
``--quick`` passed through when asked, and ``--args "..."`` (the flags of the one
benchmark named, e.g. ``imrisk bench farm --args "--rows 15"``).
"""

from __future__ import annotations

import argparse
import json
import pkgutil
import shlex
import subprocess
import sys
import time


def _names() -> list[str]:
    import imrisk.ops.bench as pkg
    return sorted(m.name[len("bench_"):] for m in pkgutil.iter_modules(pkg.__path__) if m.name.startswith("bench_"))


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("names", nargs="*", metavar="NAME", help="benchmarks to run (default: all; see --list)")
    p.add_argument("--quick", action="store_true", help="smaller sizes (a few minutes in all)")
    p.add_argument("--json", action="store_true", help="one JSON object: name → {rc, seconds, output}")
    p.add_argument("--list", action="store_true", help="list the benchmarks and exit")
    p.add_argument("--args", default=None, metavar="FLAGS",
                   help='flags for the one benchmark named, e.g. farm --args "--rows 15 --workers 50,100" '
                        "(its own --help lists them)")


def run(args: argparse.Namespace) -> int:
    from imrisk.schemas.errors import ConfigError
    names = _names()
    if args.list:
        print("\n".join(names))
        return 0
    chosen = args.names or names
    for n in chosen:
        if n not in names:
            raise ConfigError(f"known: {', '.join(names)}", reason="bad_option", field="NAME", value=n)
    extra: list[str] = []
    if args.args is not None:
        if len(chosen) != 1:
            raise ConfigError("goes with exactly one NAME", reason="bad_option", field="--args", value=args.args)
        try:
            extra = shlex.split(args.args)
        except ValueError as exc:
            raise ConfigError(f"cannot be split into flags ({exc})", reason="bad_option", field="--args",
                              value=args.args) from None
    results = {}
    worst = 0
    for n in chosen:
        cmd = [sys.executable, "-m", f"imrisk.ops.bench.bench_{n}"] + (["--quick"] if args.quick else []) + extra
        if not args.json:
            print(f"== {n}: {' '.join(cmd[1:])}", flush=True)
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=args.json, text=True)
        results[n] = {"rc": proc.returncode, "seconds": round(time.perf_counter() - t0, 1)}
        if args.json:
            results[n]["output"] = proc.stdout
        worst = max(worst, proc.returncode)
    if args.json:
        print(json.dumps(results))
    return 1 if worst else 0
