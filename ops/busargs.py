"""Turn the CLI's bus options into a BusConfig (one place for every command)."""

from __future__ import annotations

import argparse

from imrisk.schemas.transport.bus import BusConfig


def bus_config(args: argparse.Namespace, *, mode: str | None = None, listen: tuple[str, ...] = (),
               connect: tuple[str, ...] = ()) -> BusConfig:
    """Flags win over the command's defaults. A component that only connects (no
    listen endpoint) is a *client* of the router it connects to unless --mode says
    otherwise: two peers behind one router with no listen endpoints of their own do
    not see each other's publications (measured), clients always do."""
    config_file = getattr(args, "zenoh_config", None)
    if config_file:  # the file decides; only flags given explicitly override it
        listen, connect, mode = (), (), None
    listen = tuple(getattr(args, "listen", None) or listen)
    connect = tuple(getattr(args, "connect", None) or connect)
    default = mode if config_file else (mode or ("client" if connect and not listen else "peer"))
    return BusConfig(
        mode=getattr(args, "mode", None) or default,
        listen=listen,
        connect=connect,
        config_file=config_file,
    )
