"""Loopback ports for the processes a rig or a test starts.

A port found by binding port 0 comes from the kernel's ephemeral range, the range it also takes
the source port of every unbound client socket from. Between the probe closing it and the
process that is meant to listen on it binding it, another process's client socket (ArduPilot's
``udpclient`` serial ports, say) can take it. Two probes in a row can even return the same port:
CI saw ArduPilot's RC input bound to the port its SERIAL1 sent to (``Malformed SITL RC input``)
and the service's bind refused. So ports here come from below the ephemeral range, are checked
free (on every local address), and are never handed out twice by one process; under
pytest-xdist each worker draws from its own residue class of port numbers, so two workers never
pick the same port either.
"""

from __future__ import annotations

import os
import random
import socket
import threading
from collections.abc import Mapping
from pathlib import Path

EPHEMERAL_RANGE = Path("/proc/sys/net/ipv4/ip_local_port_range")
LOWEST = 20000         # above the fixed ports of ArduPilot (5760.., 9002..) and PX4 (14540.., 18570..)
DEFAULT_EPHEMERAL = (32768, 60999)   # Linux's default ip_local_port_range

_given: set[int] = set()
_lock = threading.Lock()
_rng = random.SystemRandom()


def ephemeral_range(path: Path = EPHEMERAL_RANGE) -> tuple[int, int]:
    """The kernel's ephemeral port range (Linux's default where it cannot be read)."""
    try:
        low, high = (int(v) for v in path.read_text(encoding="ascii").split())
    except (OSError, ValueError):
        return DEFAULT_EPHEMERAL
    return low, high


def candidate_ports(ephemeral: tuple[int, int]) -> range:
    """Where free ports are looked for: below the ephemeral range from LOWEST, else above it,
    else below it from 1024 (a range that starts low and ends at 65535)."""
    low, high = ephemeral
    for span in (range(LOWEST, low), range(high + 1, 65536), range(1024, low)):
        if len(span) >= 2000:
            return span
    raise RuntimeError(f"the ephemeral port range {low}-{high} leaves no room for listening ports")


def worker_share(ports: range, env: Mapping[str, str] = os.environ) -> range:
    """This pytest-xdist worker's share of ``ports`` (every n-th port for n workers), all of them
    outside xdist."""
    worker, count = env.get("PYTEST_XDIST_WORKER", ""), env.get("PYTEST_XDIST_WORKER_COUNT", "")
    if not (worker.startswith("gw") and worker[2:].isdigit() and count.isdigit() and int(count) > 1):
        return ports
    n, k = int(count), int(worker[2:]) % int(count)
    first = ports.start + (k - ports.start) % n
    return range(first, ports.stop, n)


def bindable(port: int, kind: int, host: str = "0.0.0.0") -> bool:
    """Whether ``port`` can be bound now (``kind`` SOCK_DGRAM or SOCK_STREAM); on 0.0.0.0 by
    default, which fails if any local address holds it (ArduPilot and PX4 bind INADDR_ANY)."""
    with socket.socket(socket.AF_INET, kind) as s:
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


def free_port(kind: int = socket.SOCK_DGRAM, host: str = "0.0.0.0") -> int:
    """A port nobody is bound to now, outside the ephemeral range, not given before by this
    process. ``kind`` is ``socket.SOCK_DGRAM`` (UDP) or ``socket.SOCK_STREAM`` (TCP)."""
    ports = worker_share(candidate_ports(ephemeral_range()))
    with _lock:
        for _ in range(200):
            port = _rng.choice(ports)
            if port not in _given and bindable(port, kind, host):
                _given.add(port)
                return port
    raise RuntimeError(f"no free port found in {ports.start}..{ports.stop - 1} after 200 tries")


def free_udp_port(host: str = "0.0.0.0") -> int:
    """A UDP port for a process to listen on (see :func:`free_port`)."""
    return free_port(socket.SOCK_DGRAM, host)


def free_tcp_port(host: str = "0.0.0.0") -> int:
    """A TCP port for a process to listen on (see :func:`free_port`)."""
    return free_port(socket.SOCK_STREAM, host)


__all__ = ["bindable", "candidate_ports", "ephemeral_range", "free_port", "free_tcp_port", "free_udp_port",
           "worker_share"]
