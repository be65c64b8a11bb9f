"""MAVLink 2 signing in the codec: verify first, then timestamps; unsigned dropped but the
allowlist; never an exception on hostile bytes."""

from __future__ import annotations

import hashlib
import os
import time
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rover_iba.errors import ConfigError
from rover_iba.mavlink.dialect import mavlink as M
from rover_iba.mavlink.dialect import mavlink_module
from rover_iba.mavlink.framing import FrameCodec
from rover_iba.mavlink.signing import EPOCH_2015_S, NEW_STREAM_WINDOW, Signing, load_key, signing_timestamp

KEY = hashlib.sha256(b"rover-iba test passphrase").digest()


def heartbeat(mode: int = 4) -> object:
    return M.MAVLink_heartbeat_message(10, 3, 1, mode, 4, 3)


def signed_sender(key: bytes = KEY, link_id: int = 0, timestamp: int | None = None) -> FrameCodec:
    s = Signing(key, link_id)
    if timestamp is not None:   # a sender whose clock reads that time
        s.timestamp = timestamp
        s.wall = lambda: EPOCH_2015_S + timestamp / 100_000
    return FrameCodec(1, 1, s)


def receiver() -> FrameCodec:
    return FrameCodec(255, 191, Signing(KEY))


def test_signed_frames_pass_and_everything_else_is_counted() -> None:
    tx = signed_sender()
    rx = receiver()
    assert len(rx.feed(b"".join(tx.encode(heartbeat()) for _ in range(5)))) == 5
    rx = receiver()
    wrong = signed_sender(hashlib.sha256(b"another key").digest())
    assert rx.feed(wrong.encode(heartbeat()), datagram=True) == [] and rx.counters.bad_signatures == 1
    plain = FrameCodec(1, 1)
    assert rx.feed(plain.encode(heartbeat()), datagram=True) == [] and rx.counters.unsigned == 1
    radio = M.MAVLink_radio_status_message(200, 180, 90, 10, 5, 0, 0)
    got = rx.feed(plain.encode(radio), datagram=True)  # the allowlist: radios inject RADIO_STATUS unsigned
    assert [m.get_type() for m in got] == ["RADIO_STATUS"]
    frame = tx.encode(heartbeat())
    assert len(rx.feed(frame)) == 1 and rx.feed(frame) == [] and rx.counters.replayed == 1


def test_one_injected_byte_costs_no_genuine_frame_on_a_datagram_link() -> None:
    tx, rx = signed_sender(), receiver()
    got = []
    for _ in range(20):
        got += rx.feed(b"\xfd", datagram=True)            # an attacker's datagram: a lone header byte
        got += rx.feed(tx.encode(heartbeat()), datagram=True)
    assert len(got) == 20


def test_a_forged_frame_with_a_huge_timestamp_does_not_block_genuine_ones() -> None:
    """pymavlink 2.4.50 stores the stream's timestamp before it checks the signature: one forged
    frame with timestamp 2^48-1 blocks the stream. rover-iba checks the signature first."""
    tx = signed_sender()
    genuine = [tx.encode(heartbeat()) for _ in range(3)]
    forged = bytearray(genuine[0])
    forged[-12:-6] = (2**48 - 1).to_bytes(6, "little")  # same stream, huge timestamp, signature now wrong
    forged = bytes(forged)

    rx = receiver()
    assert rx.feed(forged, datagram=True) == [] and rx.counters.bad_signatures == 1
    assert len(rx.feed(b"".join(genuine))) == 3, "genuine frames after a forged one were refused"
    # on a byte stream the forged frame's random tail may hold a byte that looks like a header
    # (0xFD or 0xFE, about 1 run in 70): the frames after it wait until that phantom's length has
    # arrived and it fails, then every one comes through, late but never lost
    rx = receiver()
    assert rx.feed(forged) == [] and rx.counters.bad_signatures == 1
    later = [tx.encode(heartbeat()) for _ in range(10)]
    got = rx.feed(b"".join(genuine)) + rx.feed(b"".join(later))
    assert len(got) == 13, "genuine frames after a forged one were refused or lost"

    # the same sequence through pymavlink's own check, for the record: it locks the stream out
    theirs = mavlink_module.MAVLink(None)
    theirs.robust_parsing = True
    theirs.signing.secret_key = KEY
    theirs.signing.timestamp = Signing(KEY).timestamp
    theirs.parse_buffer(forged)
    accepted = [m for m in theirs.parse_buffer(b"".join(genuine)) or () if m.get_type() == "HEARTBEAT"]
    assert accepted == [], "pymavlink now verifies first: the workaround in signing.py may be revisited"


def test_a_new_stream_more_than_a_minute_behind_is_refused() -> None:
    rx = receiver()
    old = signed_sender(timestamp=rx.signing.timestamp - NEW_STREAM_WINDOW - 100_000)  # type: ignore[union-attr]
    assert rx.feed(old.encode(heartbeat()), datagram=True) == [] and rx.counters.stale_streams == 1
    fresh = signed_sender(link_id=3)
    assert len(rx.feed(fresh.encode(heartbeat()), datagram=True)) == 1


def test_frames_split_anywhere_and_junk_between_them() -> None:
    tx, rx = signed_sender(), receiver()
    stream = b"\x00junk\xfd\x01" + tx.encode(heartbeat()) + b"\xfe\x02zz" + tx.encode(heartbeat())
    got = []
    for i in range(0, len(stream), 3):
        got += rx.feed(stream[i:i + 3])
    assert len(got) == 2 and rx.counters.junk_bytes > 0


@settings(max_examples=300, deadline=None)
@given(st.lists(st.binary(min_size=0, max_size=300), max_size=20))
def test_hostile_bytes_never_raise_and_never_pass_unsigned(chunks: list[bytes]) -> None:
    rx = receiver()
    for chunk in chunks:
        for m in rx.feed(chunk):
            assert m.get_type() == "RADIO_STATUS"  # nothing else can pass without the key


def test_key_files(tmp_path: Path) -> None:
    good = tmp_path / "key"
    good.write_text(KEY.hex() + "\n")
    os.chmod(good, 0o600)
    assert load_key(good) == KEY
    os.chmod(good, 0o644)
    with pytest.raises(ConfigError, match="readable by others"):
        load_key(good)
    short = tmp_path / "short"
    short.write_text("abcd")
    os.chmod(short, 0o600)
    with pytest.raises(ConfigError, match="64 hexadecimal"):
        load_key(short)
    with pytest.raises(ConfigError, match="cannot read"):
        load_key(tmp_path / "missing")
    s = Signing(KEY)
    assert KEY.hex() not in repr(s) and str(KEY) not in repr(s)


def test_signing_timestamps_follow_the_wall_clock() -> None:
    """A receiver started later than a minute after the sender still takes its frames."""
    clock = [1_800_000_000.0]
    tx = FrameCodec(1, 1, Signing(KEY, wall=lambda: clock[0]))
    tx.signing.timestamp = signing_timestamp(clock[0])  # type: ignore[union-attr]
    tx.encode(heartbeat())
    clock[0] += 3600.0                                   # an hour on
    rx = FrameCodec(255, 191, Signing(KEY, wall=lambda: clock[0]))
    rx.signing.timestamp = signing_timestamp(clock[0])  # type: ignore[union-attr]
    assert len(rx.feed(tx.encode(heartbeat()))) == 1


def test_a_datagram_of_junk_headers_costs_a_bounded_number_of_hashes() -> None:
    rx = receiver()
    calls = 0
    real = rx.signing.signature  # type: ignore[union-attr]

    def counting(part: bytes) -> bytes:
        nonlocal calls
        calls += 1
        return real(part)
    rx.signing.signature = counting  # type: ignore[union-attr,method-assign]
    assert rx.feed(b"\xfd" * 65_000, datagram=True) == []
    assert calls <= 32


def test_a_companion_whose_clock_is_behind_signs_at_the_autopilots_time_once_it_has_heard_it() -> None:
    """A Pi without a real-time clock (or a SITL at a speed-up) is more than a minute behind the
    GPS-timed autopilot: its new stream would be refused until it takes the newest genuine
    timestamp it heard as its own."""
    now = time.time()

    def companion(component: int) -> FrameCodec:
        c = FrameCodec(255, component, Signing(KEY, wall=lambda: now))
        c.signing.timestamp = signing_timestamp(now)  # type: ignore[union-attr]
        return c
    autopilot = signed_sender(timestamp=signing_timestamp(now) + 10 * NEW_STREAM_WINDOW)   # ten minutes ahead
    heard = companion(191)
    assert len(heard.feed(autopilot.encode(heartbeat()), datagram=True)) == 1   # ahead: accepted
    assert len(autopilot.feed(heard.encode(heartbeat()), datagram=True)) == 1   # and it is heard back
    deaf = companion(190)                                                       # never heard the autopilot
    assert autopilot.feed(deaf.encode(heartbeat()), datagram=True) == []
    assert autopilot.counters.stale_streams == 1
