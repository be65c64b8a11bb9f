"""The command lines: goals south or west of the origin (a leading minus) parse as values."""

from __future__ import annotations

import argparse

import pytest

from rover_iba.cli import build_parser
from rover_iba.cli_args import pair
from rover_iba.fleet import build_parser as fleet_parser

CONNECT = ["--connect", "udp:127.0.0.1:1"]


@pytest.mark.parametrize(("argv", "dest", "expected"), [
    (["--goal-latlon", "-35.36279,149.16523"], "goal_latlon", (-35.36279, 149.16523)),
    (["--goal-latlon", "-35.3,-149.1"], "goal_latlon", (-35.3, -149.1)),
    (["--goal", "-6.5,3"], "goal", (-6.5, 3.0)),
    (["--goal", "-.5,-2"], "goal", (-0.5, -2.0)),
    (["--goal", "4,-2"], "goal", (4.0, -2.0)),
    (["--goal=-1,1"], "goal", (-1.0, 1.0)),
])
def test_a_goal_with_a_leading_minus_is_a_value_not_an_option(argv: list[str], dest: str,
                                                              expected: tuple[float, float]) -> None:
    assert getattr(build_parser().parse_args([*CONNECT, *argv]), dest) == pytest.approx(expected)


def test_the_fleet_goal_takes_a_southern_latitude() -> None:
    args = fleet_parser().parse_args(["goal", "rover1", "-35.3,149.1", "--latlon"])
    assert args.target == pytest.approx((-35.3, 149.1)) and args.latlon


def test_a_missing_goal_value_is_still_an_error_and_options_stay_options() -> None:
    with pytest.raises(SystemExit):
        build_parser().parse_args([*CONNECT, "--goal", "--arm"])
    args = build_parser().parse_args([*CONNECT, "--goal", "-1,2", "--arm"])
    assert args.arm and args.goal == pytest.approx((-1.0, 2.0))


@pytest.mark.parametrize("text", ["1", "a,b", "nan,1", "1,inf", "1e9,0", "1,2,3"])
def test_a_pair_that_is_not_two_finite_numbers_is_refused(text: str) -> None:
    with pytest.raises(argparse.ArgumentTypeError):
        pair(text)
