"""The ``mimic`` commands' shared arguments (issue #26): ``--course FILE`` is handed on by its absolute path, and
``--training`` is checked against the trainer's request schema before anything starts."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from services import cli

WEST = Path(__file__).resolve().parents[1] / "data" / "courses" / "west.toml"
COURSE_COMMANDS = [["record"], ["experiment"], ["evaluate", "--model", "hm-1"], ["stress"], ["improve"], ["sim"],
                   ["up"], ["view"], ["fleet"]]


def parse(argv: list[str]):
    return cli.build_parser(argv).parse_args(argv)


@pytest.mark.parametrize("command", COURSE_COMMANDS, ids=lambda c: c[0])
def test_a_course_file_is_named_by_its_absolute_path_whatever_the_directory(command, monkeypatch):
    monkeypatch.chdir(WEST.parent.parent)
    assert parse([*command, "--course", "courses/west.toml"]).course == str(WEST)
    assert parse([*command, "--course", "mirrored"]).course == "mirrored"  # a shipped course by its name


@pytest.mark.parametrize("command", COURSE_COMMANDS, ids=lambda c: c[0])
def test_a_course_that_is_neither_is_refused_before_anything_starts(command, capsys):
    with pytest.raises(SystemExit) as refused:
        parse([*command, "--course", "nowhere.toml"])
    assert refused.value.code == 2 and "course file 'nowhere.toml' does not exist" in capsys.readouterr().err


@pytest.mark.parametrize("training, named", [
    ('{"nuu": 1}', "nuu: Extra inputs are not permitted"),
    ('{"nu": 5}', "nu: Input should be less than or equal to 1"),
    ('{"preset": "fast"}', "preset: Input should be 'hexapod' or 'paper'"),
    ('{"demos": ["a"]}', "leave \"demos\" out"),
    ('{"course": "mirrored"}', "leave \"course\" out"),
])
def test_a_bad_training_field_is_refused_at_once(training, named, capsys):
    clock = time.monotonic()
    with pytest.raises(SystemExit) as refused:
        parse(["experiment", "--training", training])
    assert refused.value.code == 2 and time.monotonic() - clock < 10
    assert named in capsys.readouterr().err


def test_good_training_fields_pass():
    assert parse(["experiment", "--training", '{"preset": "paper", "nu": 0.5}']).training == {"preset": "paper",
                                                                                            "nu": 0.5}


def test_the_view_draws_the_course_file_it_was_given_and_opens_no_path_from_the_bus():
    from services.view.service import course_named

    west = str(WEST)
    assert course_named(west, west) is not None  # its own --course, a file
    assert course_named(west, "mirrored") is not None  # a shipped course named by a reset
    assert course_named("default", west) is None  # a file named by a reset, not its own setting


@pytest.mark.parametrize("command", [["experiment"], ["stress"], ["improve"]], ids=lambda c: c[0])
def test_the_robot_is_a_shipped_one_or_a_gymnasium_env(command, capsys):
    assert parse([*command, "--robot", "gym:CartPole-v1", "--expert", "my.py:f"]).robot == "gym:CartPole-v1"
    assert parse([*command]).robot == "hexapod"
    with pytest.raises(SystemExit) as refused:
        parse([*command, "--robot", "gym:"])
    assert refused.value.code == 2 and "or gym:<env id>, got 'gym:'" in capsys.readouterr().err


@pytest.mark.parametrize("command", [["experiment"], ["stress"], ["improve"]], ids=lambda c: c[0])
def test_a_gymnasium_robots_options_are_refused_for_another_robot(command, capsys):
    args = parse([*command, "--expert", "my.py:f", "--success-return", "10"])
    assert args._run(args) == 2
    assert "--expert and --success-return are for a gym:<env id> robot, not hexapod" in capsys.readouterr().err
