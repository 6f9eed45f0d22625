"""Turn the CLI's bus options into a BusConfig (one place for every command)."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from imrisk.schemas.transport.bus import BusConfig

__all__ = ["UP_COMPONENTS", "add_bus_args", "bus_config"]

# Commands that `imrisk up` starts: each also runs alone from the same up config file.
UP_COMPONENTS = ("router", "recorder", "predictor", "sim-worker", "status")


def add_bus_args(p: argparse.ArgumentParser, listen_default: str | None = None) -> None:
    """The bus options every bus command takes (and --config for the `imrisk up` components)."""
    g = p.add_argument_group("bus (zenoh)")
    if p.prog.split()[-1] in UP_COMPONENTS:
        g.add_argument("--config", dest="up_config", default=None, metavar="FILE",
                       help="the `imrisk up` config (ops/configs/up.json): endpoint, zenoh config and, where they "
                            "apply, store, mission and protocol come from it; flags given here override it")
    g.add_argument("--mode", choices=["peer", "client", "router"], default=None, help="zenoh session mode (default peer)")
    g.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                   help=f"endpoint to listen on, e.g. tcp/127.0.0.1:7447 (repeatable){' (default ' + listen_default + ')' if listen_default else ''}")
    g.add_argument("--connect", action="append", default=None, metavar="ENDPOINT", help="endpoint to connect to (repeatable)")
    g.add_argument("--zenoh-config", default=None, metavar="FILE", help="a zenoh json5 config file (loaded first)")


def bus_config(args: argparse.Namespace, *, mode: str | None = None, listen: tuple[str, ...] = (),
               connect: tuple[str, ...] = ()) -> "BusConfig":
    """Flags win over the command's defaults. A component that only connects (no
    listen endpoint) is a *client* of the router it connects to unless --mode says
    otherwise: two peers behind one router with no listen endpoints of their own do
    not see each other's publications (measured), clients always do."""
    from imrisk.schemas.transport.bus import BusConfig  # zenoh loads only for commands that use the bus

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
