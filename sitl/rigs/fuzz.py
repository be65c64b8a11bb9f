"""Mutated MAVLink into the service's ingest path: codec, vehicle state, range picture, planner.

    python -m sitl.rigs.fuzz [--frames 1000000] [--seed 1] [--json out/fuzz.json]

Frames of every kind the service reads are built from a valid base, then mutated: fields set to
hostile values (NaN, infinities, extremes, wrong system or component ids) and re-encoded with a
valid CRC, so they reach the vehicle layer; or the encoded bytes flipped, cut, duplicated or
padded with junk, so the codec must resync. After every chunk the harness takes what the control
loop would take (pose, range snapshot) and runs a planner step on it. It checks:

* nothing raises (the codec, the vehicle layer, the range picture, the planner);
* a pose handed to the planner is finite; a scan's ranges are finite within [0, max], ``inf``
  (nothing within range) or NaN (unknown), its bearings and limits finite;
* the planner's command is finite.

It reports, not checks: how the vehicle layer classified every delivered message (applied,
dropped with a named reason, unused; complete by construction, ``accounted`` confirms the sum),
and the codec's counters for the byte-level defects (bad frames, unknown ids). The signed path
(frame splitter, verification) is fuzzed separately, by hypothesis in tests/test_signing.py.
"""

from __future__ import annotations

import argparse
import json
import math
import random
import sys
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from rover_iba.clock import Clock
from rover_iba.config import RoverConfig
from rover_iba.link.transport import MemoryTransport
from rover_iba.link.vehicle import Vehicle
from rover_iba.mavlink.dialect import mavlink as M
from rover_iba.mavlink.framing import FrameCodec
from rover_iba.planners import make_planner
from rover_iba.types import Observation, PlanStatus, Point2D

HOSTILE = (math.nan, math.inf, -math.inf, 1e38, -1e38, 0.0, -1.0, 65535.0, 1e-45)


def _bases() -> list[Callable[[random.Random], Any]]:
    """Valid messages of every kind the service reads, with some variety."""
    def heartbeat(r: random.Random) -> Any:
        return M.MAVLink_heartbeat_message(10, 3, r.choice((1, 129, 217)), r.choice((0, 4, 15)), 4, 3)

    def local(r: random.Random) -> Any:
        return M.MAVLink_local_position_ned_message(r.randrange(2**31), r.uniform(-50, 50), r.uniform(-50, 50),
                                                    0.0, r.uniform(-1, 1), r.uniform(-1, 1), 0.0)

    def attitude(r: random.Random) -> Any:
        return M.MAVLink_attitude_message(r.randrange(2**31), 0.0, 0.0, r.uniform(-3.2, 3.2), 0.0, 0.0, 0.0)

    def distance(r: random.Random) -> Any:
        return M.MAVLink_distance_sensor_message(r.randrange(2**31), 20, 1200, r.randrange(0, 1300), 0,
                                                 r.choice((10, 11, 12, 0, 1)), r.randrange(0, 8), 255)

    def obstacle(r: random.Random) -> Any:
        d = [r.choice((r.randrange(20, 1200), 65535, 1201, 0)) for _ in range(72)]
        return M.MAVLink_obstacle_distance_message(r.randrange(2**62), 0, d, 5, 20, 1200, 0.0, 0.0, 12)

    def ekf(r: random.Random) -> Any:
        return M.MAVLink_ekf_status_report_message(r.choice((0x33F, 0, 0x400, 0xFFFF)), 0, 0, 0, 0, 0)

    def origin(r: random.Random) -> Any:
        return M.MAVLink_gps_global_origin_message(-353632620, 1491652370, 584000, 0)

    def ack(r: random.Random) -> Any:
        return M.MAVLink_command_ack_message(r.choice((176, 400, 511)), r.randrange(0, 6), 0, 0, 191, 191)

    def text(r: random.Random) -> Any:
        return M.MAVLink_statustext_message(r.randrange(0, 8), bytes(r.randrange(1, 255) for _ in range(50)), 0, 0)

    def mission(r: random.Random) -> Any:
        return M.MAVLink_mission_count_message(255, 191, r.randrange(0, 65536), 0)

    return [heartbeat, local, attitude, distance, obstacle, ekf, origin, ack, text, mission]


def _mutate_fields(msg: Any, r: random.Random) -> None:
    names = [n for n in msg.get_fieldnames() if n not in ("distances",)]
    for name in r.sample(names, k=min(len(names), r.randint(1, 3))):
        value = getattr(msg, name)
        if isinstance(value, float):
            setattr(msg, name, r.choice(HOSTILE))
        elif isinstance(value, int):
            setattr(msg, name, r.choice(_int_extremes(msg, name)))
    if msg.get_type() == "OBSTACLE_DISTANCE" and r.random() < 0.5:
        msg.distances = [r.choice((0, 1, 19, 65535, 65534, r.randrange(65536))) for _ in range(72)]


_INT_BITS = {"int8_t": (True, 8), "uint8_t": (False, 8), "int16_t": (True, 16), "uint16_t": (False, 16),
             "int32_t": (True, 32), "uint32_t": (False, 32), "int64_t": (True, 64), "uint64_t": (False, 64)}


def _int_extremes(msg: Any, name: str) -> tuple[int, ...]:
    """Boundary values that still fit the field's wire type (so the frame can be encoded)."""
    ftype = dict(zip(msg.get_fieldnames(), msg.fieldtypes, strict=False)).get(name, "")
    signed, bits = _INT_BITS.get(ftype, (False, 8))
    lo, hi = (-(2 ** (bits - 1)), 2 ** (bits - 1) - 1) if signed else (0, 2 ** bits - 1)
    return (lo, hi, hi - 1, 0, 1, lo + 1) + ((-1,) if signed else ())


def _encode(codec: FrameCodec, msg: Any) -> bytes | None:
    try:
        return codec.encode(msg)
    except Exception:  # a hostile value pymavlink cannot pack (e.g. an int out of its field's range)
        return None


def _corrupt(data: bytes, r: random.Random) -> bytes:
    b = bytearray(data)
    choice = r.randrange(5)
    if choice == 0:
        for _ in range(r.randint(1, 4)):
            b[r.randrange(len(b))] = r.randrange(256)
    elif choice == 1:
        b = b[:r.randrange(1, len(b))]
    elif choice == 2:
        b = b + b
    elif choice == 3:
        b = bytearray(r.randbytes(r.randint(1, 40))) + b
    else:
        b = bytearray(r.randbytes(r.randint(1, 300)))
    return bytes(b)


def _scan_ok(scan: Any) -> bool:
    """Ranges finite within [0, max] (0 is OBSTACLE_DISTANCE's "touching", kept: it is the
    cautious reading), +inf or NaN; bearings and limits finite."""
    r, hi = np.asarray(scan.range_m), np.asarray(scan.max_range_m)
    finite = np.isfinite(r)
    return bool(np.all(np.isfinite(scan.bearing_rad)) and not np.any(np.isneginf(r))
                and np.all(r[finite] >= 0.0) and np.all(r[finite] <= hi[finite])
                and np.all(np.isfinite(scan.min_range_m)) and np.all(np.isfinite(hi)))


def run(frames: int, seed: int = 1, check_every: int = 20) -> dict[str, Any]:
    r = random.Random(seed)
    a, _b = MemoryTransport.pair()
    vehicle = Vehicle(a, Clock())
    codec_ap = FrameCodec(1, 1)            # the autopilot's frames
    codec_other = FrameCodec(2, 1)         # another system
    codec_comp = FrameCodec(1, 158)        # another component of the vehicle (a lidar bridge)
    planner = make_planner("iba", RoverConfig().vehicle, RoverConfig().planner)
    bases = _bases()
    failures: Counter[str] = Counter()
    delivered = 0
    planner_steps = 0
    started = time.perf_counter()
    now = 0.0
    for m in vehicle.codec.feed(codec_ap.encode(M.MAVLink_heartbeat_message(10, 3, 129, 15, 4, 3))):
        vehicle._dispatch(m, now)
    for i in range(frames):
        now += 0.001
        msg = r.choice(bases)(r)
        kind = r.random()
        if kind < 0.45:
            _mutate_fields(msg, r)
        codec = codec_ap if r.random() < 0.9 else r.choice((codec_other, codec_comp))
        data = _encode(codec, msg)
        if data is None:
            failures["not encodable (skipped)"] += 1
            continue
        if kind >= 0.7:
            data = _corrupt(data, r)
        try:
            before = vehicle.codec.counters.received
            for m in vehicle.codec.feed(data):
                vehicle._dispatch(m, now)
            delivered += vehicle.codec.counters.received - before
        except Exception as exc:  # the finding we are looking for
            failures[f"raised {type(exc).__name__}"] += 1
            continue
        if i % check_every:
            continue
        pose, _ = vehicle.pose(now)
        snap = vehicle.range_snapshot(now)
        if pose is not None and not all(math.isfinite(v) for v in (pose.x_m, pose.y_m, pose.yaw_rad)):
            failures["non-finite pose"] += 1
        if snap is not None and not _scan_ok(snap.scan):
            failures["bad scan"] += 1
        if pose is not None and snap is not None:
            if planner_steps == 0 or r.random() < 0.01:
                planner.reset(pose, Point2D(pose.x_m + 20.0, pose.y_m))
            try:
                cmd = planner.step(Observation(now, pose, snap.scan))
                planner_steps += 1
                if not (math.isfinite(cmd.speed_mps) and math.isfinite(cmd.yaw_rate_radps)):
                    failures["non-finite command"] += 1
                if cmd.status is not PlanStatus.RUNNING:
                    planner.reset(pose, Point2D(pose.x_m + 20.0, pose.y_m))
            except Exception as exc:
                failures[f"planner raised {type(exc).__name__}"] += 1
    elapsed = time.perf_counter() - started
    c = vehicle.codec.counters
    outcomes = dict(vehicle.outcomes)
    return {
        "frames": frames, "seed": seed, "seconds": round(elapsed, 1),
        "delivered": delivered + 1, "outcomes": outcomes, "codec": c.__dict__,
        "vehicle_drops": dict(vehicle.dropped), "range_drops": dict(vehicle.ranges.dropped),
        "planner_steps": planner_steps, "failures": dict(failures),
        "accounted": sum(outcomes.values()) == delivered + 1,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sitl.rigs.fuzz", description=__doc__.split("\n\n")[0])
    p.add_argument("--frames", type=int, default=1_000_000)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--json", type=Path)
    args = p.parse_args(argv)
    result = run(args.frames, args.seed)
    text = json.dumps(result, indent=1, sort_keys=True)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(text + "\n")
    print(text)
    bad = {k: v for k, v in result["failures"].items() if not k.startswith("not encodable")}
    return 0 if not bad and result["accounted"] else 1


if __name__ == "__main__":
    sys.exit(main())
