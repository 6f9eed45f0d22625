"""`imrisk outcome`: report what happened in one interaction, from an operator or a vessel system.

    imrisk outcome --mission m-dive-7 --interaction 12 --failure --mode dropped --note "slipped at lift" \
        --connect tcp/127.0.0.1:7447

Publishes one real-operation `Outcome` (schema v2: no f_a distance, no poses, no physics
steps) on ``imrisk/<mission>/outcome/<source>``, RELIABLE with congestion control BLOCK,
after waiting up to ``--wait-s`` for a subscriber (the predictor or the recorder).

Identity: by default every run publishes as a new source ``<reported-by>-<6 hex>`` with
seq 1, so runs never collide (the incarnation convention of schemas/README.md). With
``--source`` the stream is yours: give ``--seq``, or the next seq is taken from the
recorder's history of that source (1 + the last stored; a history that does not end —
refused, no recorder — is an error, exit 2, never taken as "nothing stored").

Exit codes: 0 published (and, with ``--confirm``, seen stored by a recorder), 1 nobody
subscribed or the recorder did not confirm in time, 2 bad arguments (typed error naming
the flag).
"""

from __future__ import annotations

import argparse
import sys
import time


def add_arguments(p: argparse.ArgumentParser) -> None:
    from imrisk.schemas.vocabulary import FAILURE_MODES

    p.add_argument("--mission", required=True, metavar="ID", help="mission id")
    p.add_argument("--interaction", required=True, type=int, metavar="I", help="interaction id (1, 2, ... in mission order)")
    ok = p.add_mutually_exclusive_group(required=True)
    ok.add_argument("--success", dest="success", action="store_true", help="the task succeeded")
    ok.add_argument("--failure", dest="success", action="store_false", help="the task failed")
    p.add_argument("--mode", default=None, choices=FAILURE_MODES,
                   help="failure mode (default: none on --success, unknown on --failure; 'aborted' = not executed, "
                        "never learned)")
    p.add_argument("--note", default=None, help="free text kept with the outcome")
    p.add_argument("--reported-by", default="operator", help="who reports it (default operator)")
    p.add_argument("--worker", default="", help="who executed the task (e.g. the arm's id)")
    p.add_argument("--source", default=None, help="source id (default <reported-by>-<6 hex>, a new stream per run)")
    p.add_argument("--seq", type=int, default=None, help="seq with --source (default: 1 + the last stored)")
    p.add_argument("--wait-s", type=float, default=5.0, help="seconds to wait for a subscriber (default 5)")
    p.add_argument("--confirm", action="store_true", help="wait until a recorder's history holds it (exit 1 if none does within --wait-s)")
    g = p.add_argument_group("bus (zenoh; the session is a client of --connect, default tcp/127.0.0.1:7447)")
    g.add_argument("--connect", action="append", default=None, metavar="ENDPOINT", help="endpoint to connect to")
    g.add_argument("--listen", action="append", default=None, metavar="ENDPOINT", help="endpoint to listen on")
    g.add_argument("--zenoh-config", default=None, metavar="FILE", help="a zenoh json5 config file (loaded first)")


def build_outcome(args: argparse.Namespace):
    """The Outcome the arguments describe (typed errors name the flag)."""
    from imrisk.schemas import Outcome
    from imrisk.schemas.errors import ConfigError
    from imrisk.schemas.keys import check_id

    check_id("--mission", args.mission)
    if args.interaction < 1:
        raise ConfigError("must be >= 1", field="--interaction", value=args.interaction)
    mode = args.mode or ("none" if args.success else "unknown")
    if args.success != (mode == "none"):
        raise ConfigError("'none' goes with --success, any other mode with --failure", field="--mode", value=mode)
    if args.wait_s < 0:
        raise ConfigError("must be >= 0", field="--wait-s", value=args.wait_s)
    if args.seq is not None and (args.source is None or args.seq < 1):
        raise ConfigError("a seq >= 1, and only with --source", field="--seq", value=args.seq)
    return Outcome(mission_id=args.mission, interaction_id=args.interaction, success=bool(args.success),
                   failure_mode=mode, worker=args.worker, reported_by=args.reported_by, note=args.note)


def run(args: argparse.Namespace) -> int:
    from imrisk.schemas import encode
    from imrisk.schemas.keys import check_id
    from imrisk.schemas.transport.bus import LOOPBACK, Bus, incarnation_id
    from imrisk.schemas.errors import StoreError
    from imrisk.schemas.transport.history import fetch_history

    from .busargs import bus_config

    oc = build_outcome(args)
    source = check_id("--source", args.source) if args.source else incarnation_id(check_id("--reported-by", args.reported_by))
    encode(_stamped(oc, source, 1))  # the contract's checks before any network
    # --mode is the failure mode here, not zenoh's session mode
    bus_args = argparse.Namespace(listen=args.listen, connect=args.connect, zenoh_config=args.zenoh_config, mode=None)
    with Bus.open(bus_config(bus_args, connect=() if args.listen else (LOOPBACK,)), component="outcome") as bus:
        seq = args.seq
        if seq is None:
            seq = 1
            if args.source:
                stored = fetch_history(bus, args.mission, "outcome", source=source, timeout_s=args.wait_s)
                seq = 1 + max((e.seq for e in stored), default=0)
        pub = bus.publisher(args.mission, "outcome", source, first_seq=seq)
        end = time.monotonic() + args.wait_s
        while time.monotonic() < end and not pub._pub.matching_status.matching:
            time.sleep(0.02)
        if not pub._pub.matching_status.matching:
            print(f"imrisk outcome: no subscriber for {pub.key} within {args.wait_s:g}s; nothing published",
                  file=sys.stderr)
            return 1
        (sent,) = pub.put(oc)
        print(f"outcome {sent.mission_id}/{sent.interaction_id}: success={sent.success} mode={sent.failure_mode} "
              f"on {pub.key} seq {sent.seq}")
        if args.confirm:
            end = time.monotonic() + max(args.wait_s, 1.0)
            why = ""
            while time.monotonic() < end:
                try:
                    stored = fetch_history(bus, args.mission, "outcome", since=sent.seq - 1, source=source, timeout_s=2)
                except StoreError as err:  # no end of history: refused, no recorder, too slow (never "not stored")
                    if err.reason != "history_unanswered":
                        raise
                    why, stored = f" ({err})", []
                if any(e.seq == sent.seq for e in stored):
                    print("stored by the recorder")
                    return 0
                time.sleep(0.2)
            print(f"imrisk outcome: no recorder confirmed it in time{why}", file=sys.stderr)
            return 1
        time.sleep(0.2)  # let it leave before the session closes
    return 0


def _stamped(oc, source: str, seq: int):
    from dataclasses import replace
    return replace(oc, source=source, seq=seq)
