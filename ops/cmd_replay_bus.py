"""`imrisk replay --store DIR --mission ID --to-bus [--speed X] [--kinds K,...]` + bus flags.

Re-publishes a recorded mission from its MCAP recording(s) — the raw payloads, bytes
as received, on their original key expressions — keeping the original timing: the gap
between two messages' log times is slept scaled by 1/X (``--speed 0``: as fast as
possible). Publishes RELIABLE with congestion control BLOCK. A part cut short by a crash
is replayed up to its last complete chunk (a warning names it).

What a consumer sees is what the recording holds, unchanged: every event keeps its
original ``source`` and ``seq`` (so consumers deduplicate re-deliveries in the recording
by (stream, seq), and a recorder whose store already holds the mission drops all of it)
and its original ``t_ns``. By default every recorded kind is replayed — the old
predictor's Predictions, Metrics and Alerts too, under the old predictor's source.
``--kinds detection,outcome`` replays only the inputs, to re-run a (fresh or changed)
predictor on a real mission without the old predictions on the bus beside the new
ones; messages whose key names no kind (dead-lettered payloads) are then skipped too.

Bad store, mission or kind → a typed error, exit 2.
"""

from __future__ import annotations

import argparse
import logging
import time
from pathlib import Path
from typing import Callable, Collection

log = logging.getLogger("imrisk.replay")


def parse_kinds(text: str | None) -> tuple[str, ...] | None:
    """``"detection,outcome"`` → ("detection", "outcome"); None/"" → None (every kind).
    An unknown kind is a ConfigError naming it."""
    from imrisk.schemas.errors import ConfigError
    from imrisk.schemas.keys import EVENT_KINDS

    if not text:
        return None
    kinds = tuple(dict.fromkeys(k.strip() for k in text.split(",") if k.strip()))
    bad = [k for k in kinds if k not in EVENT_KINDS]
    if bad or not kinds:
        raise ConfigError(f"must be a comma-separated list of {', '.join(EVENT_KINDS)}", reason="bad_option",
                          field="--kinds", value=text)
    return kinds


def replay_to_bus(bus, store: str | Path, mission_id: str, *, speed: float = 1.0,
                  kinds: Collection[str] | None = None,
                  sleep: Callable[[float], None] = time.sleep, clock: Callable[[], float] = time.monotonic,
                  on_damage: Callable[[Exception], None] | None = None) -> int:
    """Publish the recorded messages of a mission in recorded order (all, or only those
    whose key names one of `kinds`); returns the count published. Timing is kept between
    the messages published (skipped ones do not add waits of their own)."""
    import zenoh

    from imrisk.schemas.codec import MEDIA_TYPE
    from imrisk.schemas.errors import StoreError
    from imrisk.schemas.keys import check_id
    from imrisk.schemas.keys import kind_of_key
    from imrisk.storage.mcap_log import read_mission

    check_id("mission_id", mission_id)
    if speed < 0:
        raise StoreError("must be >= 0", reason="bad_option", field="speed", value=speed)
    if not Path(store).is_dir():
        raise StoreError("no such store directory", reason="no_store", field="store", value=str(store))
    damage = on_damage or (lambda err: log.warning("recording damaged, replayed up to the cut: %s", err))
    messages = read_mission(store, mission_id, on_damage=damage)
    wanted = None if kinds is None else frozenset(kinds)
    pubs: dict[str, object] = {}
    n = 0
    t0_log = t0_wall = None
    for m in messages:
        if wanted is not None and kind_of_key(m.key_expr) not in wanted:
            continue
        if speed > 0:
            if t0_log is None:
                t0_log, t0_wall = m.log_time_ns, clock()
            due = t0_wall + (m.log_time_ns - t0_log) / 1e9 / speed
            delay = due - clock()
            if delay > 0:
                sleep(delay)
        pub = pubs.get(m.key_expr)
        if pub is None:
            pub = pubs[m.key_expr] = bus.declare(bus.session.declare_publisher(
                m.key_expr, encoding=zenoh.Encoding(MEDIA_TYPE), congestion_control=zenoh.CongestionControl.BLOCK,
                reliability=zenoh.Reliability.RELIABLE))
        pub.put(m.payload)
        n += 1
    for p in pubs.values():
        try:
            p.undeclare()
        except Exception:
            pass
    return n


def run(args: argparse.Namespace) -> int:
    import sys

    from imrisk.ops.busargs import bus_config
    from imrisk.schemas.transport.bus import Bus
    from imrisk.schemas.errors import ConfigError, StoreError
    from imrisk.schemas.keys import check_id
    from imrisk.storage.layout import recording_paths

    if not args.to_bus:
        raise ConfigError("this command replays to the bus: pass --to-bus", reason="bad_option", field="--to-bus", value=False)
    if args.speed < 0:
        raise ConfigError("must be >= 0", reason="bad_option", field="--speed", value=args.speed)
    check_id("--mission", args.mission)
    kinds = parse_kinds(args.kinds)
    from imrisk.storage.layout import store_dir
    store_dir(args.store)
    if not recording_paths(args.store, args.mission):
        raise StoreError("no recording for this mission", reason="no_recording", field="--mission", value=args.mission)
    with Bus.open(bus_config(args), component="replay") as bus:
        time.sleep(max(0.0, args.wait_s))
        n = replay_to_bus(bus, args.store, args.mission, speed=args.speed, kinds=kinds)
        time.sleep(0.2)  # let the last messages leave before the session closes
    print(f"replayed {n} messages of {args.mission}" + (f" ({', '.join(kinds)})" if kinds else ""), file=sys.stderr)
    return 0
