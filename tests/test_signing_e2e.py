"""MAVLink 2 signing end to end: the SITL and the service sign and verify; an attacker on the
service's UDP port cannot stop or steer the rover. Without signing, the same attack works."""

from __future__ import annotations

import hashlib
import json
import os
import socket
import threading
import time
from pathlib import Path

import pytest

from rover_iba.mavlink.dialect import mavlink as M
from rover_iba.mavlink.framing import FrameCodec
from rover_iba.mavlink.signing import Signing
from tests.sitl_process import free_udp_port, run_sitl, start_service
from tests.timing import measured_once, wall_limit_s

pytestmark = pytest.mark.slow
NOMINAL = 10.0   # x10.0 on an idle machine, for 1 rover(s) at once (tests/timing.py)
DRIVE_SIM_S = 150.0   # sim-s the drive may take (single-block offline: 28.4 m, 65 s at 0.44 m/s)


speedup = measured_once(NOMINAL, runs=1)


class Attacker:
    """Sends forged autopilot frames (system 1, component 1) to the service's UDP port: a
    HEARTBEAT saying MANUAL (a 'pilot override') and a pose 40 m away."""

    def __init__(self, port: int, key: bytes | None = None) -> None:
        self.port = port
        self.codec = FrameCodec(1, 1, Signing(key) if key else None)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.running = True
        self.sent = 0
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while self.running:
            for msg in (M.MAVLink_heartbeat_message(10, 3, 1 | 128, 0, 4, 3),  # armed, MANUAL
                        M.MAVLink_local_position_ned_message(0, 40.0, 40.0, 0, 0, 0, 0)):
                self.sock.sendto(self.codec.encode(msg), ("127.0.0.1", self.port))
                self.sent += 1
            forged = bytearray(self.codec.encode(M.MAVLink_heartbeat_message(10, 3, 129, 0, 4, 3)))
            if len(forged) > 20 and forged[2] & 1:   # signed: push the timestamp to the end of time
                forged[-12:-6] = (2**48 - 1).to_bytes(6, "little")
                self.sock.sendto(bytes(forged), ("127.0.0.1", self.port))
            time.sleep(0.02)

    def __enter__(self) -> Attacker:
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.running = False
        self.thread.join(2)
        self.sock.close()


def _key_file(tmp_path: Path, name: str, passphrase: bytes) -> Path:
    path = tmp_path / name
    path.write_text(hashlib.sha256(passphrase).hexdigest() + "\n")
    os.chmod(path, 0o600)
    return path


def test_without_signing_a_forged_heartbeat_takes_the_rover_away(tmp_path: Path) -> None:
    """The attack is real: with an unsigned link the service believes the forged MANUAL."""
    port = free_udp_port()
    with run_sitl(tmp_path, "--out", f"udp:127.0.0.1:{port}", "--no-tcp", world="empty", speedup=speedup()):
        svc = start_service(tmp_path, f"udp:127.0.0.1:{port}", "--goal", "25,0", "--arm", speedup=speedup())
        try:
            deadline = time.monotonic() + 30
            while "driving to" not in svc.log() and time.monotonic() < deadline:
                time.sleep(0.05)
            with Attacker(port):
                assert svc.wait(20) == 5, svc.log()[-2000:]   # "pilot took control"
        finally:
            svc.stop()


def test_with_signing_the_attacker_is_ignored_and_the_goal_reached(tmp_path: Path) -> None:
    key = _key_file(tmp_path, "fleet.key", b"correct horse battery staple")
    stats = tmp_path / "stats.json"
    port = free_udp_port()
    with run_sitl(tmp_path, "--out", f"udp:127.0.0.1:{port}", "--no-tcp", "--signing-key", str(key),
                  world="single-block", speedup=speedup()):
        svc = start_service(tmp_path, f"udp:127.0.0.1:{port}", "--goal", "25,0", "--arm", "--signing-key", str(key),
                            "--stats", str(stats), speedup=speedup())
        try:
            deadline = time.monotonic() + 30
            while "driving to" not in svc.log() and time.monotonic() < deadline:
                time.sleep(0.05)
            assert "driving to" in svc.log(), svc.log()[-2000:]
            with Attacker(port) as plain, Attacker(port, hashlib.sha256(b"a guessed key").digest()) as wrong:
                assert svc.wait(wall_limit_s(DRIVE_SIM_S, speedup())) == 0, svc.log()[-2000:]
                assert plain.sent > 50 and wrong.sent > 50
        finally:
            svc.stop()
    frames = json.loads(stats.read_text())["frames"]
    assert frames["unsigned"] >= 50 and frames["bad_signatures"] >= 50, frames
    assert frames["received"] > 500
    log = svc.log()
    assert hashlib.sha256(b"correct horse battery staple").hexdigest() not in log


def test_a_wrong_key_never_finds_the_autopilot(tmp_path: Path) -> None:
    sitl_key = _key_file(tmp_path, "sitl.key", b"one key")
    our_key = _key_file(tmp_path, "ours.key", b"another key")
    config = tmp_path / "rover.toml"
    root = Path(__file__).resolve().parent.parent
    config.write_text(f'[sensors]\nlayout = "{root}/configs/sensors/lidar72.toml"\n[link]\nautopilot_timeout_s = 2.0\n'
                      f'signing_key_file = "{our_key.name}"\n')
    stats = tmp_path / "stats.json"
    port = free_udp_port()
    with run_sitl(tmp_path, "--out", f"udp:127.0.0.1:{port}", "--no-tcp", "--signing-key", str(sitl_key),
                  world="empty", speedup=speedup()):
        svc = start_service(tmp_path, f"udp:127.0.0.1:{port}", "--goal", "5,0", "--config", str(config),
                            "--stats", str(stats), speedup=speedup())
        try:
            assert svc.wait(30) == 4, svc.log()[-2000:]
        finally:
            svc.stop()
    frames = json.loads(stats.read_text())["frames"]
    assert frames["received"] == 0 and frames["bad_signatures"] > 10, frames
