"""MAVProxy, the ground station ArduPilot developers use, drives the bundled SITL over loopback TCP.

One scripted session (commands written to MAVProxy's stdin, each after the previous one's answer):
``mode GUIDED``, ``arm throttle``, ``wp list``, ``disarm``. The vehicle's own HEARTBEAT confirms
GUIDED and armed, and the mission MAVProxy saves holds ArduPilot's item 0, the home position.
MAVProxy runs in its own session with cwd and state directory in tmp_path, and is ended by its
PID (its process group) so nothing it started outlives the test.
"""

from __future__ import annotations

import contextlib
import os
import queue
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from pymavlink import mavutil

from tests.sitl_process import Client, SitlProcess, run_sitl

M = mavutil.mavlink
GUIDED = 15
EKF_POS_HORIZ_ABS = 16
EKF_UNINITIALIZED = 1024


def find_mavproxy() -> str | None:
    beside = Path(sys.executable).parent / "mavproxy.py"
    return str(beside) if beside.exists() else shutil.which("mavproxy.py")


class MavProxy:
    """A MAVProxy process whose stdout is read line by line on a thread."""

    def __init__(self, exe: str, master: str, workdir: Path) -> None:
        cmd = [exe, "--master", master, "--state-basedir", str(workdir)]
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen(cmd, cwd=workdir, env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True, errors="replace", start_new_session=True)
        self.lines: list[str] = []
        self._new: queue.Queue[str | None] = queue.Queue()
        self._reader = threading.Thread(target=self._read, name="mavproxy-stdout", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self._new.put(line.rstrip("\n"))
        self._new.put(None)

    def send(self, command: str) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()

    def expect(self, *patterns: str, timeout_s: float = 10.0) -> list[re.Match[str]]:
        """For each pattern, the first line from now on that matches it (re.search), in any order."""
        wanted = [re.compile(p) for p in patterns]
        found: list[re.Match[str] | None] = [None] * len(wanted)
        end = time.monotonic() + timeout_s
        while (left := end - time.monotonic()) > 0:
            try:
                line = self._new.get(timeout=left)
            except queue.Empty:
                break
            if line is None:
                raise AssertionError(f"MAVProxy exited before {patterns!r}:\n" + "\n".join(self.lines))
            self.lines.append(line)
            for i, rx in enumerate(wanted):
                if found[i] is None:
                    found[i] = rx.search(line)
            if all(m is not None for m in found):
                return [m for m in found if m is not None]
        missing = [p for p, m in zip(patterns, found, strict=True) if m is None]
        raise AssertionError(f"no {missing!r} from MAVProxy within {timeout_s} s:\n" + "\n".join(self.lines))

    def stop(self) -> int:
        """EOF on stdin ends MAVProxy; failing that, its process group gets SIGTERM, then SIGKILL."""
        if self.proc.stdin is not None and not self.proc.stdin.closed:
            with contextlib.suppress(BrokenPipeError):
                self.proc.stdin.close()
        for sig in (None, signal.SIGTERM, signal.SIGKILL):
            if sig is not None:
                self._signal_group(sig)
            try:
                self.proc.wait(5.0)
                break
            except subprocess.TimeoutExpired:
                continue
        self._signal_group(signal.SIGKILL)  # anything MAVProxy started in its session
        self._reader.join(5.0)
        while (line := self._drain()) is not None:
            self.lines.append(line)
        return int(self.proc.returncode)

    def _drain(self) -> str | None:
        try:
            return self._new.get_nowait()
        except queue.Empty:
            return None

    def _signal_group(self, sig: int) -> None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(self.proc.pid, sig)  # the group MAVProxy leads: start_new_session=True

    def group_alive(self, grace_s: float = 2.0) -> bool:
        """Whether any process of MAVProxy's group still exists after grace_s."""
        end = time.monotonic() + grace_s
        while True:
            try:
                os.killpg(self.proc.pid, 0)
            except ProcessLookupError:
                return False
            if time.monotonic() > end:
                return True
            time.sleep(0.05)


@dataclass
class Session:
    workdir: Path
    transcript: list[str] = field(default_factory=list)
    home_latlon: tuple[float, float] = (0.0, 0.0)
    guided_armed_heartbeat: bool = False
    requested: int = -1
    saved: int = -1
    waypoint_file: Path | None = None
    returncode: int | None = None
    group_left_running: bool = True


def wait_for_boot(sitl: SitlProcess) -> tuple[float, float]:
    """Block until the EKF uses GPS (arming needs it); the home position then."""
    client = Client(f"tcp:{sitl.tcp}")
    try:
        client.wait_for("EKF_STATUS_REPORT", 20.0,
                        lambda m: m.flags & EKF_POS_HORIZ_ABS and not m.flags & EKF_UNINITIALIZED)
        client.conn.mav.command_long_send(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, M.MAVLINK_MSG_ID_HOME_POSITION,
                                          0, 0, 0, 0, 0, 0)
        home = client.wait_for("HOME_POSITION", 5.0)
        return home.latitude * 1e-7, home.longitude * 1e-7
    finally:
        client.close()


def vehicle_guided_and_armed(sitl: SitlProcess) -> bool:
    client = Client(f"tcp:{sitl.tcp}")
    try:
        client.wait_for("HEARTBEAT", 5.0, lambda m: m.get_srcSystem() == 1 and m.get_srcComponent() == 1
                        and m.custom_mode == GUIDED and m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
        return True
    except TimeoutError:
        return False
    finally:
        client.close()


@pytest.fixture(scope="module")
def session(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Session]:
    exe = find_mavproxy()
    if exe is None:
        pytest.skip("mavproxy.py is not installed (next to the interpreter or on PATH)")
    workdir = tmp_path_factory.mktemp("mavproxy")
    out = Session(workdir)
    with run_sitl(workdir, speedup=10.0) as sitl:
        out.home_latlon = wait_for_boot(sitl)
        mavproxy = MavProxy(exe, f"tcp:{sitl.tcp}", workdir)
        try:
            mavproxy.expect(r"Detected vehicle 1:1 on link 0", timeout_s=20.0)
            mavproxy.expect(r"Mode MANUAL")  # the SITL is up and MAVProxy decodes Rover's modes

            # the ACK and the next HEARTBEAT may come in either order
            mavproxy.send("mode GUIDED")
            mavproxy.expect(r"Got COMMAND_ACK: DO_SET_MODE: ACCEPTED", r"Mode GUIDED")

            mavproxy.send("arm throttle")
            mavproxy.expect(r"Got COMMAND_ACK: COMPONENT_ARM_DISARM: ACCEPTED", r"(?<!DIS)ARMED$")
            out.guided_armed_heartbeat = vehicle_guided_and_armed(sitl)

            mavproxy.send("wp list")
            requested, saved = mavproxy.expect(r"Requesting (\d+) waypoints", r"Saved (\d+) waypoints to (\S+)")
            out.requested = int(requested.group(1))
            out.saved, out.waypoint_file = int(saved.group(1)), Path(saved.group(2))

            mavproxy.send("disarm")
            mavproxy.expect(r"Got COMMAND_ACK: COMPONENT_ARM_DISARM: ACCEPTED", r"DISARMED$")
        finally:
            out.returncode = mavproxy.stop()
            out.group_left_running = mavproxy.group_alive()
            out.transcript = mavproxy.lines
    yield out


def test_mavproxy_mode_arm_and_wp_list(session: Session) -> None:
    assert session.guided_armed_heartbeat, "the vehicle's HEARTBEAT never showed GUIDED and armed"
    # an empty mission: ArduPilot still reports item 0, the home position
    assert session.requested == session.saved == 1
    assert session.waypoint_file is not None and session.waypoint_file.exists()
    rows = session.waypoint_file.read_text().splitlines()
    assert rows[0].startswith("QGC WPL 110")
    item = rows[1].split("\t")
    assert int(item[3]) == M.MAV_CMD_NAV_WAYPOINT
    assert float(item[8]) == pytest.approx(session.home_latlon[0], abs=1e-6)
    assert float(item[9]) == pytest.approx(session.home_latlon[1], abs=1e-6)
    # MAVProxy kept its files in tmp_path, and nothing it started is still running
    assert session.waypoint_file.parent == session.workdir
    assert (session.workdir / "mav.tlog").exists()
    assert not session.group_left_running



def test_mavproxy_sees_no_fence_breach_and_gets_parameters(session: Session) -> None:
    # SYS_STATUS marks the geofence healthy, as ArduPilot does while no fence is breached
    assert not [line for line in session.transcript if "fence breach" in line]
    # MAVFTP is refused with a NAK, so MAVProxy falls back to PARAM_REQUEST_LIST at once
    params = (session.workdir / "mav.parm").read_text().split()
    assert "MAV_SYSID" in params and "WP_SPEED" in params   # ArduPilot 4.7's names
    assert "GUID_TIMEOUT" not in params and "SYSID_THISMAV" not in params   # not Rover's / renamed in 4.7
