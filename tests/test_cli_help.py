"""What the README and ops/README say about the CLI's options, checked on the parser itself;
and what --help says (issue #13's small things)."""

from __future__ import annotations

import pytest

from imrisk.ops.cli import _COMMANDS, build_parser
from imrisk.ops.cli import main as cli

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


def _help(capsys, *argv) -> str:
    with pytest.raises(SystemExit) as e:
        cli([*argv, "--help"])
    assert e.value.code == 0
    return " ".join(capsys.readouterr().out.split())


def test_mission_and_mission_run_help_differ(capsys):
    top, run = _help(capsys, "mission"), _help(capsys, "mission", "run")
    assert top != run
    assert "run" in top and "--seed" not in top
    assert "--seed" in run and "--interactions" in run


def test_the_default_seed_is_shown_with_what_identical_missions_do(capsys):
    run = _help(capsys, "mission", "run")
    assert "(default 0)" in run and "counts it twice" in run


def test_predictor_protocol_and_replay_speed_are_explained(capsys):
    assert "prequential (default, the paper's)" in _help(capsys, "predictor")
    assert "(default 1 = as recorded)" in _help(capsys, "replay")


def test_check_and_status_once_help(capsys):
    assert "--quarantine" in _help(capsys, "check")
    assert "'healthy'" in _help(capsys, "status")


@pytest.mark.parametrize("command", ["recorder", "predictor"])
def test_require_plan_is_offered_and_says_whose_plan_counts(command, capsys):
    text = _help(capsys, command)
    assert "--require-plan" in text and "until its Plan comes from the mission driver (source mission[-*])" in text


def test_mission_run_explains_the_ack_deadline(capsys):
    text = _help(capsys, "mission", "run")
    assert "--ack-deadline" in text and "unacknowledged" in text and "(default 30; 0: off)" in text
