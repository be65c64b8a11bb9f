"""A real MQTT broker on a free loopback port, for ``make fleet-demo`` and the tests.

mosquitto when it is installed (``.ci/run`` installs it), started with the shipped
``configs/mosquitto`` files: a password file is generated for the given users and the listener
moves to the free port. Otherwise amqtt in-process (a thread with its own event loop),
anonymous and without ACLs, so the bridge still runs for real on a machine without mosquitto.
``ROVER_IBA_TEST_BROKER=amqtt`` picks the fallback even where mosquitto is installed.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import shutil
import signal
import socket
import subprocess
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rover_iba.mqtt.connection import BrokerAddress, BrokerLogin
from sitl.ports import free_tcp_port

ROOT = Path(__file__).resolve().parents[2]
MOSQUITTO = shutil.which("mosquitto") or (Path("/usr/sbin/mosquitto") if Path("/usr/sbin/mosquitto").exists() else None)
if os.environ.get("ROVER_IBA_TEST_BROKER") == "amqtt":  # to run the fallback where mosquitto is installed
    MOSQUITTO = None
USERS = ("operator", "rover1", "rover2", "rover3")


@dataclass
class Broker:
    workdir: Path
    port: int = field(default_factory=free_tcp_port)
    users: tuple[str, ...] = USERS
    passwords: dict[str, str] = field(default_factory=dict)
    kind: str = "mosquitto" if MOSQUITTO else "amqtt"
    tls: tuple[Path, Path, Path] | None = None   # (CA, certificate, key): adds a TLS listener (mosquitto)
    tls_port: int = field(default_factory=free_tcp_port)
    acl_extra: str = ""   # lines added to the shipped ACL (a test's hostile publisher, say)
    _proc: subprocess.Popen[bytes] | None = None
    _thread: threading.Thread | None = None
    _loop: asyncio.AbstractEventLoop | None = None
    _amqtt: Any = None

    @property
    def url(self) -> str:
        return f"mqtt://127.0.0.1:{self.port}"

    def login(self, user: str | None = "operator", password: str | None = None) -> BrokerLogin:
        """How ``user`` logs in (amqtt lets anyone in, so its passwords are never checked)."""
        pw = password if password is not None else self.passwords.get(user or "")
        return BrokerLogin(BrokerAddress(False, "127.0.0.1", self.port), user, pw)

    def env(self, user: str) -> dict[str, str]:
        """The environment a rover-iba process logs in with (never its command line)."""
        return {"ROVER_IBA_MQTT_USERNAME": user, "ROVER_IBA_MQTT_PASSWORD": self.passwords.get(user, "")}

    def start(self) -> None:
        if self.kind == "mosquitto":
            self._start_mosquitto()
        else:
            self._start_amqtt()
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            with contextlib.suppress(OSError), socket.create_connection(("127.0.0.1", self.port), 0.2):
                return
            time.sleep(0.05)
        raise RuntimeError(f"{self.kind} did not listen on {self.port}: {self.log()}")

    def _start_mosquitto(self) -> None:
        if not self.passwords:
            self.passwords = {u: f"pw-{u}-{os.urandom(6).hex()}" for u in self.users}
            passwd = self.workdir / "rover-iba.passwd"   # plain, then hashed in place: never on argv
            passwd.write_text("".join(f"{user}:{pw}\n" for user, pw in self.passwords.items()))
            subprocess.run(["mosquitto_passwd", "-U", str(passwd)], check=True, capture_output=True)
        conf = (ROOT / "configs/mosquitto/mosquitto.conf").read_text()
        conf = conf.replace("/etc/mosquitto/conf.d/rover-iba.passwd", str(self.workdir / "rover-iba.passwd"))
        acl = ROOT / "configs/mosquitto/rover-iba.acl"
        if self.acl_extra:
            acl = self.workdir / "rover-iba.acl"
            acl.write_text((ROOT / "configs/mosquitto/rover-iba.acl").read_text() + "\n" + self.acl_extra + "\n")
        conf = conf.replace("/etc/mosquitto/conf.d/rover-iba.acl", str(acl))
        assert "listener 1883 127.0.0.1" in conf
        conf = conf.replace("listener 1883 127.0.0.1", f"listener {self.port} 127.0.0.1")
        if self.tls is not None:  # the shipped config's commented TLS listener, on a free port
            ca, cert, key = self.tls
            conf += f"\nlistener {self.tls_port} 127.0.0.1\ncafile {ca}\ncertfile {cert}\nkeyfile {key}\n"
        if os.geteuid() == 0:
            conf += "\nuser root\n"  # else mosquitto drops to its own user, who cannot read a test's files
        path = self.workdir / "mosquitto.conf"
        path.write_text(conf)
        with open(self.workdir / "mosquitto.log", "ab") as log:
            self._proc = subprocess.Popen([str(MOSQUITTO), "-c", str(path), "-v"], stdout=log, stderr=log)

    def _start_amqtt(self) -> None:
        from amqtt.broker import Broker as AmqttBroker  # type: ignore[import-untyped]
        ready = threading.Event()

        def serve() -> None:
            loop = asyncio.new_event_loop()
            asyncio.set_event_loop(loop)  # amqtt's constructor asks for the thread's loop
            self._loop = loop
            cfg = {"listeners": {"default": {"type": "tcp", "bind": f"127.0.0.1:{self.port}"}},
                   "plugins": {"amqtt.plugins.authentication.AnonymousAuthPlugin": {"allow_anonymous": True}}}
            self._amqtt = AmqttBroker(cfg, loop=loop)
            loop.run_until_complete(self._amqtt.start())
            ready.set()
            loop.run_forever()
            loop.run_until_complete(self._amqtt.shutdown())
            loop.close()

        self._thread = threading.Thread(target=serve, name="amqtt", daemon=True)
        self._thread.start()
        if not ready.wait(10):
            raise RuntimeError("amqtt did not start")

    def stop(self, hard: bool = False) -> None:
        """End the broker (SIGKILL when ``hard``: no clean goodbye to anyone)."""
        if self._proc is not None:
            if self._proc.poll() is None:
                os.kill(self._proc.pid, signal.SIGKILL if hard else signal.SIGTERM)
                self._proc.wait(10)
            self._proc = None
        if self._thread is not None and self._loop is not None:
            self._loop.call_soon_threadsafe(self._loop.stop)
            self._thread.join(10)
            self._thread = None

    def log(self) -> str:
        p = self.workdir / "mosquitto.log"
        return p.read_text(errors="replace") if p.exists() else ""


@contextlib.contextmanager
def run_broker(workdir: Path, users: tuple[str, ...] = USERS, acl_extra: str = "") -> Iterator[Broker]:
    broker = Broker(workdir, users=users, acl_extra=acl_extra)
    broker.start()
    try:
        yield broker
    finally:
        broker.stop()
