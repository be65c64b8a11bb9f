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


def test_a_signal_while_a_host_name_resolves_ends_the_run_at_once(tmp_path: object) -> None:
    """A resolver that never answers (a Pi at boot) must not make the service deaf to SIGTERM:
    it exits 130 (interrupted) at once, not after the lookup's whole bound, and its exit is
    not held by the lookup's thread."""
    import signal
    import subprocess
    import sys
    import time

    from tests.conftest import ROOT
    script = ("import socket, time, sys\n"
              "socket.getaddrinfo = lambda *a, **k: time.sleep(600)\n"   # a resolver that never answers
              "from rover_iba.cli import main\n"
              "sys.exit(main(['--connect', 'udpout:rover.local:14550', '--goal', '1,1']))\n")
    proc = subprocess.Popen([sys.executable, "-c", script], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    try:
        # the service says it is still waiting for the lookup (after RESOLVE_TRY_S): its signal
        # handlers are in place by then, however slowly this machine started it
        import select
        assert proc.stdout is not None
        seen, deadline = "", time.monotonic() + 40
        while "cannot resolve rover.local yet" not in seen and time.monotonic() < deadline:
            if select.select([proc.stdout], [], [], 0.5)[0]:
                line = proc.stdout.readline()
                if not line:
                    break
                seen += line
        assert "cannot resolve rover.local yet" in seen, seen
        sent = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        code = proc.wait(20)
        took = time.monotonic() - sent
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
    assert code == 130 and took < 15.0, (code, took)   # RESOLVE_WAIT_S is 30 s
