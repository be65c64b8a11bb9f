"""The service's latency ring (rover_iba.samples): fixed memory, the newest samples kept in order."""

from __future__ import annotations

import numpy as np
import pytest

from rover_iba.samples import SampleRing


def test_the_ring_keeps_the_newest_in_order_and_never_grows() -> None:
    ring = SampleRing(4)
    assert len(ring) == 0 and ring.values().size == 0
    buf = ring._buf
    for v in range(1, 4):
        ring.append(float(v))
    assert ring.values().tolist() == [1.0, 2.0, 3.0]
    for v in range(4, 11):
        ring.append(float(v))
    assert len(ring) == 4 and ring.values().tolist() == [7.0, 8.0, 9.0, 10.0]
    assert ring._buf is buf and buf.nbytes == 4 * 8   # the one array it started with


def test_values_is_a_copy_and_percentiles_read_it() -> None:
    ring = SampleRing(100)
    for v in range(250):
        ring.append(float(v))
    got = ring.values()
    got[:] = -1.0
    assert ring.values()[0] == 150.0 and float(np.percentile(ring.values(), 50)) == pytest.approx(199.5)


def test_a_ring_needs_room_for_one() -> None:
    with pytest.raises(ValueError, match="at least 1"):
        SampleRing(0)
