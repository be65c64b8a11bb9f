"""The SITL as a real process over loopback: pymavlink GUIDED driving, several clients, UDP,
the serial pty, the tlog and trajectory files, restarts and hostile bytes."""

from __future__ import annotations

import contextlib
import csv
import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavutil

from tests.sitl_process import Client, free_udp_port, run_sitl, sim_stamped

M = mavutil.mavlink
pytestmark = pytest.mark.slow


def wait_ready(c: Client) -> None:
    c.wait_for("HEARTBEAT", 10)
    c.wait_for("EKF_STATUS_REPORT", 30, lambda m: m.flags & 16)


GUIDED_TIMEOUT_S = 3.0   # Rover/mode_guided.cpp: a fixed 3 s, no parameter


def test_pymavlink_guided_drive_and_the_fixed_3_s_stop(tmp_path: Path) -> None:
    """Every bound on the SITL's own clock (its LOCAL_POSITION_NED stamps, its tlog), so a
    loaded machine that runs it below x10, or holds this reader up, moves none of them."""
    tlog = tmp_path / "run.tlog"
    with run_sitl(tmp_path, "--tlog", str(tlog), speedup=10) as sitl:
        c = Client("tcp:" + sitl.tcp)
        wait_ready(c)
        beat = c.latest["HEARTBEAT"]
        assert (beat.type, beat.autopilot) == (M.MAV_TYPE_GROUND_ROVER, M.MAV_AUTOPILOT_ARDUPILOTMEGA)
        assert c.command(M.MAV_CMD_DO_SET_MODE, 1, 15) == M.MAV_RESULT_ACCEPTED
        assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        assert c.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 32, 50_000) == M.MAV_RESULT_ACCEPTED
        c.wait_for("HEARTBEAT", 5, lambda m: m.custom_mode == 15 and m.base_mode & 128)
        p0 = c.wait_for("LOCAL_POSITION_NED")
        deadline = time.monotonic() + 60.0
        while c.latest["LOCAL_POSITION_NED"].time_boot_ms - p0.time_boot_ms < 10_000:   # 10 simulated s east
            assert time.monotonic() < deadline, "the SITL's clock did not run 10 s in 60 s of wall time"
            c.conn.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0x0DC7,
                                                          0, 0, 0, 0.0, 0.4, 0, 0, 0, 0, 0, 0)
            c.pump(0.02)
        last = c.latest["LOCAL_POSITION_NED"]
        assert last.y - p0.y > 2.5 and abs(last.x - p0.x) < 0.6  # east, as commanded
        assert last.vy == pytest.approx(0.4, abs=0.05)
        text = c.wait_for("STATUSTEXT", 10, lambda m: "target not received" in m.text)
        assert text.text == "target not received last 3secs, stopping"
        at_rest = c.wait_for("LOCAL_POSITION_NED", 10, lambda m: abs(m.vy) < 0.01)
        c.close()
    last_setpoint_s = sim_stamped(tlog, 190, "SET_POSITION_TARGET_LOCAL_NED")[-1][0]
    stop_text_s = next(t for t, m in sim_stamped(tlog, 1, "STATUSTEXT") if "target not received" in m.text)
    assert GUIDED_TIMEOUT_S < stop_text_s - last_setpoint_s <= GUIDED_TIMEOUT_S + 0.1
    # braking from 0.4 m/s at the vehicle's 1 m/s^2, seen at the 20 Hz asked (the tlog's stream is 1 Hz)
    assert 0.0 <= at_rest.time_boot_ms / 1000.0 - stop_text_s <= 0.4 / 1.0 + 0.1


def test_mission_uploaded_by_one_client_is_read_back_by_another(tmp_path: Path) -> None:
    with run_sitl(tmp_path, speedup=10) as sitl:
        gcs = Client("tcp:" + sitl.tcp, 255, 190)
        companion = Client("tcp:" + sitl.tcp, 1, 191)
        wait_ready(gcs)
        items = [(i, -353632610 + 200 * i, 1491652300 + 150 * i, float(i)) for i in range(6)]
        gcs.conn.mav.mission_count_send(1, 1, len(items), 0)
        while True:
            req = gcs.wait_for("MISSION_REQUEST_INT", 5) if "MISSION_ACK" not in gcs.latest else None
            if req is None:
                break
            seq, lat, lon, alt = items[req.seq]
            gcs.conn.mav.mission_item_int_send(1, 1, seq, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                               M.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0, lat, lon, alt, 0)
            if req.seq == len(items) - 1:
                break
        assert gcs.wait_for("MISSION_ACK", 5).type == M.MAV_MISSION_ACCEPTED
        companion.conn.mav.mission_request_list_send(1, 1, 0)
        count = companion.wait_for("MISSION_COUNT", 5)
        assert count.count == len(items)
        back = []
        for i in range(count.count):
            companion.conn.mav.mission_request_int_send(1, 1, i, 0)
            back.append(companion.wait_for("MISSION_ITEM_INT", 5, lambda m, i=i: m.seq == i))
        companion.conn.mav.mission_ack_send(1, 1, M.MAV_MISSION_ACCEPTED, 0)
        assert [(m.seq, m.x, m.y, m.z, m.command, m.frame) for m in back] == \
            [(s, lat, lon, alt, M.MAV_CMD_NAV_WAYPOINT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
             for s, lat, lon, alt in items]
        mc = gcs.wait_for("MISSION_CURRENT", 5)
        assert mc.total == len(items)
        gcs.close()
        companion.close()


def test_udp_out_and_replies_to_whoever_talks_back(tmp_path: Path) -> None:
    port = free_udp_port()
    with run_sitl(tmp_path, "--out", f"udp:127.0.0.1:{port}", speedup=5) as sitl:
        assert sitl.endpoints["udp"] == f"127.0.0.1:{port}"
        c = Client(f"udpin:127.0.0.1:{port}")
        c.wait_for("HEARTBEAT", 10)
        assert c.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == M.MAV_RESULT_ACCEPTED
        version = c.latest.get("AUTOPILOT_VERSION") or c.wait_for("AUTOPILOT_VERSION", 5)  # may precede the ACK
        assert version.flight_sw_version >> 24 == 4
        c.close()


def _count_together(clients: list[Client], seconds: float) -> list[dict[str, int]]:
    """Message counts per type, read from all clients over the same wall-clock window."""
    counts: list[dict[str, int]] = [{} for _ in clients]
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        idle = True
        for c, n in zip(clients, counts, strict=True):
            m = c.conn.recv_msg()
            if m is not None and m.get_type() != "BAD_DATA":
                idle = False
                n[m.get_type()] = n.get(m.get_type(), 0) + 1
        if idle:
            time.sleep(0.001)
    return counts


def test_serial_pty_carries_the_same_traffic_as_tcp(tmp_path: Path) -> None:
    with run_sitl(tmp_path, pty=True, speedup=5) as sitl:
        tcp = Client("tcp:" + sitl.tcp)
        serial = Client(f"{sitl.pty},921600")  # pymavlink's DEVICE,BAUD form: pyserial underneath
        wait_ready(tcp)
        serial.wait_for("HEARTBEAT", 10)
        _count_together([tcp, serial], 0.5)  # drop what the terminal buffered before we opened it
        a, b = _count_together([tcp, serial], 2.0)
        # 1 Hz of simulated time: 10 in the 2 s at x5, fewer if the machine holds the SITL back
        assert set(a) == set(b) and a["HEARTBEAT"] >= 2
        for kind in a:
            assert abs(a[kind] - b[kind]) <= max(2, 0.1 * a[kind]), kind
        assert serial.command(M.MAV_CMD_DO_SET_MODE, 1, 4) == M.MAV_RESULT_ACCEPTED
        tcp.wait_for("HEARTBEAT", 5, lambda m: m.custom_mode == 4)  # seen by the other client too
        tcp.close()
        serial.close()


def test_sigterm_leaves_complete_tlog_and_trajectory(tmp_path: Path) -> None:
    traj, tlog, stats = tmp_path / "run.csv", tmp_path / "run.tlog", tmp_path / "stats.json"
    with run_sitl(tmp_path, "--trajectory", str(traj), "--tlog", str(tlog), "--stats", str(stats),
                  speedup=10) as sitl:
        c = Client("tcp:" + sitl.tcp)
        wait_ready(c)
        c.command(M.MAV_CMD_DO_SET_MODE, 1, 15)
        c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        p0 = c.wait_for("LOCAL_POSITION_NED")
        deadline = time.monotonic() + 60.0
        while c.latest["LOCAL_POSITION_NED"].time_boot_ms - p0.time_boot_ms < 3_000:   # 3 simulated s driven
            assert time.monotonic() < deadline, "the SITL's clock did not run 3 s in 60 s of wall time"
            c.conn.mav.set_position_target_local_ned_send(0, 1, 1, 8, 1479, 0, 0, 0, 0.4, 0, 0, 0, 0, 0, 0, 0.1)
            c.pump(0.02)
        driven_to_s = c.latest["LOCAL_POSITION_NED"].time_boot_ms / 1000.0
        c.close()
        assert sitl.stop(signal.SIGTERM) == 0
    rows = list(csv.DictReader(traj.open()))
    assert list(rows[0]) == ["t_s", "x_m", "y_m", "yaw_rad", "speed_mps", "collided"]
    assert float(rows[-1]["t_s"]) >= driven_to_s - 1.0 and max(float(r["speed_mps"]) for r in rows) > 0.3
    assert all(r["collided"] == "0" for r in rows)
    st = json.loads(stats.read_text())
    assert st["sim_s"] == pytest.approx(float(rows[-1]["t_s"]), abs=0.05)
    dump = subprocess.run([sys.executable, str(Path(sys.executable).parent / "mavlogdump.py"), "--types",
                           "HEARTBEAT,SET_POSITION_TARGET_LOCAL_NED,STATUSTEXT", str(tlog)],
                          capture_output=True, text=True, timeout=60)
    assert dump.returncode == 0, dump.stderr
    assert dump.stdout.count("HEARTBEAT") >= 6
    assert "SET_POSITION_TARGET_LOCAL_NED" in dump.stdout  # what clients sent is logged too
    assert "EKF3 IMU0 is using GPS" in dump.stdout
    log: Any = mavutil.mavlink_connection(str(tlog))
    stamps = []
    while (m := log.recv_match(type="SYSTEM_TIME")) is not None:
        stamps.append((m._timestamp, m.time_boot_ms))
    # tlog stamps follow simulated time (10x faster than the wall clock)
    (t0, b0), (t1, b1) = stamps[0], stamps[-1]
    assert (t1 - t0) == pytest.approx((b1 - b0) / 1000.0, abs=0.05)


def test_params_persist_across_a_restart(tmp_path: Path) -> None:
    eeprom = tmp_path / "eeprom.json"
    with run_sitl(tmp_path, "--eeprom", str(eeprom)) as sitl:
        c = Client("tcp:" + sitl.tcp)
        c.wait_for("HEARTBEAT")
        c.conn.mav.param_set_send(1, 1, b"WP_RADIUS", 150.0, M.MAV_PARAM_TYPE_REAL32)   # out of range: kept
        assert c.wait_for("PARAM_VALUE", 5, lambda m: m.param_id == "WP_RADIUS").param_value == 150.0
        c.close()
    with run_sitl(tmp_path, "--eeprom", str(eeprom)) as sitl:
        c = Client("tcp:" + sitl.tcp)
        c.wait_for("HEARTBEAT")
        c.conn.mav.param_request_read_send(1, 1, b"WP_RADIUS", -1)
        assert c.wait_for("PARAM_VALUE", 5).param_value == 150.0
        c.close()


def test_hostile_bytes_do_not_crash_or_move_it(tmp_path: Path) -> None:
    stats = tmp_path / "stats.json"
    with run_sitl(tmp_path, "--stats", str(stats), speedup=5) as sitl:
        c = Client("tcp:" + sitl.tcp)
        wait_ready(c)  # ready to arm: an intact force-arm now would arm it
        assert c.command(M.MAV_CMD_DO_SET_MODE, 1, 15) == M.MAV_RESULT_ACCEPTED
        host, port = sitl.tcp.split(":")
        with socket.create_connection((host, int(port))) as raw:
            mav = M.MAVLink(None, 255, 190)
            arm = M.MAVLink_command_long_message(1, 1, 400, 0, 1, 21196, 0, 0, 0, 0, 0).pack(mav)
            for i in range(400):
                raw.sendall(os.urandom(64))
                bad = bytearray(arm)
                bad[12 + i % 20] ^= 0xFF  # payload changed, CRC now wrong: must be dropped
                raw.sendall(bytes(bad))
            for v in (math.nan, math.inf, 1e30):  # valid frames, hostile values: ignored or capped
                raw.sendall(M.MAVLink_set_position_target_local_ned_message(
                    0, 1, 1, 1, 0x0DC7, 0, 0, 0, v, v, 0, 0, 0, 0, 0, 0).pack(mav))
            raw.sendall(b"\xfd\xff" + os.urandom(300))  # a frame claiming 255 bytes, truncated
            # then wait until the SITL has read all of it (TCP keeps order): zeros end any frame a
            # random 0xFD began, and an intact request after them must be answered on this link.
            # Without this a loaded machine could stop the SITL before it had read the bytes.
            raw.sendall(bytes(300))
            raw.settimeout(0.5)
            answers = M.MAVLink(None, 255, 190)
            answers.robust_parsing = True
            answered, deadline = False, time.monotonic() + 30
            while not answered and time.monotonic() < deadline:
                raw.sendall(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0,
                                                           M.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                                                           0, 0, 0, 0, 0, 0).pack(mav))
                with contextlib.suppress(TimeoutError):
                    for m in answers.parse_buffer(raw.recv(65536)) or []:
                        answered |= m.get_type() == "COMMAND_ACK" and m.command == M.MAV_CMD_REQUEST_MESSAGE
            assert answered, "the SITL never answered on the hostile link"
        c.pump(1.0)
        beat = c.wait_for("HEARTBEAT", 5)
        assert not beat.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED  # no corrupted force-arm got through
        pos = c.wait_for("LOCAL_POSITION_NED")
        assert math.hypot(pos.x, pos.y) < 1e-3
        c.close()
        assert sitl.stop() == 0
    st = json.loads(stats.read_text())
    assert st["bad_frames"] >= 300 and st["collisions"] == 0 and st["setpoints_accepted"] <= 1


def test_param_on_the_command_line_sets_the_boot_mode_and_bad_ones_are_refused(tmp_path: Path) -> None:
    with run_sitl(tmp_path, "--param", "INITIAL_MODE=4", speedup=10.0) as sitl:
        gcs = Client("tcp:" + sitl.tcp)
        try:
            hb = gcs.wait_for("HEARTBEAT", 10, lambda m: m.get_srcComponent() == 1 and m.system_status != 0
                              and m.custom_mode in (0, 4) and gcs.texts.count("ArduPilot Ready"))
            assert hb.custom_mode == 4  # HOLD, not MANUAL
        finally:
            gcs.close()
    for bad in ("NO_SUCH=1", "INITIAL_MODE=99", "INITIAL_MODE"):
        r = subprocess.run([sys.executable, "-m", "sitl.cli", "--world", "configs/worlds/empty.toml", "--no-tcp",
                            "--param", bad], cwd=Path(__file__).resolve().parent.parent, capture_output=True,
                           text=True, timeout=30)
        assert r.returncode == 2 and "param" in r.stderr, (bad, r.stderr)
