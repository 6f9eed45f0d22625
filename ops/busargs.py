"""Turn the CLI's bus options into a BusConfig (one place for every command)."""

from __future__ import annotations

import argparse

from imrisk.schemas.bus import BusConfig


def bus_config(args: argparse.Namespace, *, mode: str = "peer", listen: tuple[str, ...] = (),
               connect: tuple[str, ...] = ()) -> BusConfig:
    return BusConfig(
        mode=getattr(args, "mode", None) or mode,
        listen=tuple(getattr(args, "listen", None) or listen),
        connect=tuple(getattr(args, "connect", None) or connect),
        config_file=getattr(args, "zenoh_config", None),
    )
