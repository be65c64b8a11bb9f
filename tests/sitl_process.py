"""Start the bundled SITL as a real process on free loopback ports, and end it by its PID."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pymavlink import mavutil

from sitl.ports import free_udp_port

__all__ = ["Client", "FaultProxyProcess", "ServiceProcess", "SitlProcess", "UdpRelay", "frames_from", "free_udp_port",
           "run_sitl", "start_fault_proxy", "start_service"]

ROOT = Path(__file__).resolve().parent.parent



@dataclass
class SitlProcess:
    proc: subprocess.Popen[str]
    endpoints: dict[str, str] = field(default_factory=dict)
    stderr_path: Path | None = None

    @property
    def tcp(self) -> str:
        return self.endpoints["tcp"]

    @property
    def pty(self) -> str:
        return self.endpoints["pty"]

    def stderr(self) -> str:
        return self.stderr_path.read_text() if self.stderr_path and self.stderr_path.exists() else ""

    def stop(self, sig: int = signal.SIGTERM, timeout_s: float = 10.0) -> int:
        if self.proc.poll() is None:
            os.kill(self.proc.pid, sig)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                os.kill(self.proc.pid, signal.SIGKILL)
                self.proc.wait(5)
        return int(self.proc.returncode)


@contextmanager
def run_sitl(tmp_path: Path, *args: str, world: str = "empty", speedup: float = 10.0,
             pty: bool = False, boot_wait: bool = True) -> Iterator[SitlProcess]:
    """The SITL on a free TCP port (and a pty if asked); yields once its endpoints are printed.
    ``world`` is a bundled world's name or a path to a .toml file."""
    world_file = world if world.endswith(".toml") else str(ROOT / "configs" / "worlds" / f"{world}.toml")
    cmd = [sys.executable, "-m", "sitl.cli", "--world", world_file,
           "--tcp", "0", "--speedup", str(speedup), *args]
    if pty:
        cmd.append("--pty")
    err = tmp_path / f"sitl-{time.monotonic_ns()}.stderr"
    with open(err, "w") as err_file:
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=err_file, text=True)
    sitl = SitlProcess(proc, stderr_path=err)
    try:
        assert proc.stdout is not None
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            line = proc.stdout.readline()
            if not line:
                raise RuntimeError(f"SITL exited early: {sitl.stderr()}")
            if line.startswith("rover-iba-sitl: world"):
                break
            kind, _, where = line.removeprefix("rover-iba-sitl: ").strip().partition(":")
            sitl.endpoints[kind] = where
        yield sitl
    finally:
        sitl.stop()
        if proc.stdout is not None:
            proc.stdout.close()


def frames_from(tlog: Path, component: int) -> list[Any]:
    """Every frame a given component sent, from a SITL tlog (it logs what clients send)."""
    log: Any = mavutil.mavlink_connection(str(tlog))
    out = []
    while (m := log.recv_msg()) is not None:
        if m.get_type() != "BAD_DATA" and m.get_srcComponent() == component:
            out.append(m)
    log.close()
    return out


def sim_stamped(tlog: Path, component: int, kind: str) -> list[tuple[float, Any]]:
    """(simulated seconds, frame) of every ``kind`` a component sent, by the tlog's stamps: the
    SITL stamps its tlog in simulated time (Unix time at t = 0 plus t), anchored here on its
    SYSTEM_TIME."""
    clock = next(m for m in frames_from(tlog, 1) if m.get_type() == "SYSTEM_TIME")
    t0 = clock._timestamp - clock.time_boot_ms / 1000.0
    return [(m._timestamp - t0, m) for m in frames_from(tlog, component) if m.get_type() == kind]


class Client:
    """A pymavlink client that keeps the latest message of every type it sees."""

    def __init__(self, address: str, source_system: int = 255, source_component: int = 190) -> None:
        self.conn: Any = mavutil.mavlink_connection(address, source_system=source_system,
                                                    source_component=source_component, autoreconnect=False)
        self.latest: dict[str, Any] = {}
        self.texts: list[str] = []
        self.seen: list[Any] = []

    def until(self, deadline: float) -> Iterator[Any]:
        """Every message received before the deadline (kept in ``latest`` as it passes)."""
        while time.monotonic() < deadline:
            msg = self.conn.recv_msg()
            if msg is None:
                time.sleep(0.002)
                continue
            self._keep(msg)
            yield msg

    def pump(self, duration_s: float) -> None:
        for _ in self.until(time.monotonic() + duration_s):
            pass

    def _keep(self, msg: Any) -> None:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            return
        self.latest[kind] = msg
        self.seen.append(msg)
        if kind == "STATUSTEXT":
            self.texts.append(msg.text)

    def drain(self, max_msgs: int = 100_000) -> None:
        """Take in what has already arrived (a reader that fell behind catches up): ``latest``
        then holds the newest of each type."""
        for _ in range(max_msgs):
            msg = self.conn.recv_msg()
            if msg is None:
                return
            self._keep(msg)

    def wait_for(self, kind: str, timeout_s: float = 10.0, cond: Any = None) -> Any:
        for msg in self.until(time.monotonic() + timeout_s):
            if msg.get_type() == kind and (cond is None or cond(msg)):
                return msg
        raise TimeoutError(f"no {kind} within {timeout_s} s")

    def command(self, command: int, *params: float, timeout_s: float = 5.0) -> int:
        p = list(params) + [0.0] * (7 - len(params))
        self.conn.mav.command_long_send(1, 1, command, 0, *p)
        ack = self.wait_for("COMMAND_ACK", timeout_s, lambda m: m.command == command)
        return int(ack.result)

    def heartbeat(self) -> None:
        self.conn.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def close(self) -> None:
        self.conn.close()


@dataclass
class ServiceProcess:
    proc: subprocess.Popen[str]
    log_path: Path

    def log(self) -> str:
        return self.log_path.read_text() if self.log_path.exists() else ""

    def wait(self, timeout_s: float) -> int:
        return int(self.proc.wait(timeout_s))

    def wait_log(self, text: str, timeout_s: float) -> bool:
        """Poll the log until ``text`` appears (True) or ``timeout_s`` passes (False)."""
        deadline = time.monotonic() + timeout_s
        while text not in self.log():
            if time.monotonic() > deadline:
                return False
            time.sleep(0.05)
        return True

    def stop(self) -> None:
        if self.proc.poll() is None:
            os.kill(self.proc.pid, signal.SIGKILL)
            self.proc.wait(5)


def start_service(tmp_path: Path, connect: str, *args: str, speedup: float = 10.0,
                  env: dict[str, str] | None = None) -> ServiceProcess:
    """``rover-iba`` as a process (python -m rover_iba.cli), its log in a file; ``env`` is added
    to the environment (the MQTT credentials travel this way, never on the command line)."""
    log = tmp_path / f"service-{time.monotonic_ns()}.log"
    cmd = [sys.executable, "-m", "rover_iba.cli", "--connect", connect, "--speedup", str(speedup), *args]
    with open(log, "w") as out:
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=out, stderr=subprocess.STDOUT, text=True,
                                env={**os.environ, **(env or {})})
    return ServiceProcess(proc, log)


@dataclass
class FaultProxyProcess:
    proc: subprocess.Popen[str]
    listen_port: int
    stats_path: Path

    def stop(self) -> dict[str, dict[str, int]]:
        """End it (SIGTERM: it writes its counts) and return them."""
        import json
        if self.proc.poll() is None:
            os.kill(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                os.kill(self.proc.pid, signal.SIGKILL)
                self.proc.wait(5)
        if self.proc.stdout is not None:
            self.proc.stdout.close()
        return json.loads(self.stats_path.read_text()) if self.stats_path.exists() else {}


def start_fault_proxy(tmp_path: Path, service_port: int, *args: str, speedup: float = 10.0) -> FaultProxyProcess:
    """``rover-iba-faults`` between a SITL (send it to ``.listen_port``) and a service on ``service_port``."""
    stats = tmp_path / f"faults-{time.monotonic_ns()}.json"
    proc = subprocess.Popen([sys.executable, "-m", "sitl.rigs.faultproxy", "--service", str(service_port), "--speedup",
                             str(speedup), "--stats", str(stats), *args], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL, text=True)
    assert proc.stdout is not None
    line = proc.stdout.readline()
    if not line.startswith("rover-iba-faults: udp:127.0.0.1:"):
        proc.kill()
        raise RuntimeError(f"fault proxy did not start: {line!r}")
    port = int(line.split("udp:127.0.0.1:")[1].split()[0])
    return FaultProxyProcess(proc, port, stats)


class UdpRelay:
    """A loopback UDP relay between the SITL (which sends to ``sitl_side``) and a service
    listening on ``service_port``; ``cut()`` drops everything both ways, as a broken radio would."""

    def __init__(self, service_port: int) -> None:
        import select
        import threading
        self._select = select.select
        self.a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)   # the SITL sends here
        self.a.bind(("127.0.0.1", 0))
        self.b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)   # we send to the service from here
        self.b.bind(("127.0.0.1", 0))
        self.sitl_side = int(self.a.getsockname()[1])
        self.service = ("127.0.0.1", service_port)
        self.sitl_peer: tuple[str, int] | None = None
        self.open = True
        self._run = True
        self._thread = threading.Thread(target=self._pump, name="udp-relay", daemon=True)
        self._thread.start()

    def _pump(self) -> None:
        while self._run:
            ready, _, _ = self._select([self.a, self.b], [], [], 0.05)
            for s in ready:
                data, addr = s.recvfrom(65536)
                if s is self.a:
                    self.sitl_peer = addr
                    if self.open:
                        self.b.sendto(data, self.service)
                elif self.open and self.sitl_peer is not None:
                    self.a.sendto(data, self.sitl_peer)

    def cut(self) -> None:
        self.open = False

    def close(self) -> None:
        self._run = False
        self._thread.join(2)
        self.a.close()
        self.b.close()
