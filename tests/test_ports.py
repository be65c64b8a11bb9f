"""sitl/ports.py: ports for test and rig processes, outside the kernel's ephemeral range."""

from __future__ import annotations

import socket
from pathlib import Path

import pytest

from sitl.ports import bindable, candidate_ports, ephemeral_range, free_tcp_port, free_udp_port, worker_share


def test_ports_come_from_below_the_ephemeral_range_and_are_never_given_twice() -> None:
    low, high = ephemeral_range()
    ports = [free_udp_port() for _ in range(300)] + [free_tcp_port() for _ in range(50)]
    assert len(set(ports)) == len(ports)
    assert all(not low <= p <= high for p in ports)
    assert all(p >= 1024 for p in ports)


def test_a_port_given_can_be_bound_by_its_kind() -> None:
    udp, tcp = free_udp_port(), free_tcp_port()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", udp))
        assert not bindable(udp, socket.SOCK_DGRAM)   # now taken
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", tcp))
        assert not bindable(tcp, socket.SOCK_STREAM)


def test_the_range_read_from_the_kernel_file_and_its_fallbacks(tmp_path: Path) -> None:
    f = tmp_path / "range"
    f.write_text("40000\t50000\n")
    assert ephemeral_range(f) == (40000, 50000)
    f.write_text("garbage")
    assert ephemeral_range(f) == (32768, 60999)
    assert ephemeral_range(tmp_path / "missing") == (32768, 60999)
    assert candidate_ports((32768, 60999)) == range(20000, 32768)
    low_start = candidate_ports((1024, 30000))     # no room below: above it instead
    assert low_start.start == 30001 and low_start.stop == 65536
    assert candidate_ports((10000, 65535)) == range(1024, 10000)   # ends at the top: below it from 1024
    with pytest.raises(RuntimeError, match="no room"):
        candidate_ports((1024, 65535))


def test_each_xdist_worker_draws_from_its_own_share() -> None:
    ports = range(20000, 32768)
    shares = [set(worker_share(ports, {"PYTEST_XDIST_WORKER": f"gw{k}", "PYTEST_XDIST_WORKER_COUNT": "3"}))
              for k in range(3)]
    assert not (shares[0] & shares[1]) and not (shares[1] & shares[2]) and not (shares[0] & shares[2])
    assert set().union(*shares) == set(ports)
    assert worker_share(ports, {}) == ports
    assert worker_share(ports, {"PYTEST_XDIST_WORKER": "gw0", "PYTEST_XDIST_WORKER_COUNT": "1"}) == ports
