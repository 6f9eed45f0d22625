"""What the README and ops/README say about the CLI's options, checked on the parser itself."""

from __future__ import annotations

import pytest

from imrisk.ops.cli import _COMMANDS, build_parser

BUS_COMMANDS = ("router", "mission", "sim-worker", "predictor", "recorder", "replay", "ingest", "ros-bridge", "status")


def _print_help(*argv: str) -> None:
    with pytest.raises(SystemExit):
        build_parser().parse_args([*argv, "--help"])


@pytest.mark.parametrize("command", BUS_COMMANDS)
def test_every_bus_command_takes_zenoh_config(command, capsys):
    _print_help(*(["mission", "run"] if command == "mission" else [command]))
    assert "--zenoh-config" in capsys.readouterr().out


def test_the_bus_command_list_names_real_commands():
    assert set(BUS_COMMANDS) <= set(_COMMANDS)
