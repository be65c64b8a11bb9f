"""MAVSDK 4.x (``mavsdk.asyncio``, backed by libcmavsdk) drives the bundled SITL over loopback TCP.

As against a genuine ArduRover SITL (shared/reference/ardupilot-rover-mavlink.md, "Measured"):
discovered as ARDUPILOT / ROVER, health all OK once the EKF uses GPS, arm, offboard velocity
control started, kept active for 5 s of wall-clock time (MAVSDK streams its setpoints at 20 Hz
by the wall clock; at speedup 5 that is 25 simulated seconds) while the rover drives north,
then stopped (MAVSDK switches to HOLD). No MAVSDK thread may outlive the test.
"""

from __future__ import annotations

import asyncio
import math
import os
import time
from contextlib import aclosing
from dataclasses import dataclass, field
from pathlib import Path

import pytest

pytest.importorskip("mavsdk")

from mavsdk.asyncio import Autopilot, ComponentType, Configuration, Mavsdk, System, Vehicle
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityNedYaw
from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync

from tests.sitl_process import run_sitl
from tests.timing import measured_once

NOMINAL = 5.0   # x5.0 on an idle machine, for 1 rover(s) at once (tests/timing.py)


speedup = measured_once(NOMINAL, runs=1)
ACTIVE_WALL_S = 5.0  # how long offboard stays active, by the wall clock
NORTH_MPS = 0.4  # below the rover's 0.44 m/s top speed
EARTH_RADIUS_M = 6_378_137.0
TASKS = "/proc/self/task"


@dataclass
class Flight:
    """What the MAVSDK session saw, checked after MAVSDK is gone."""

    autopilot: Autopilot | None = None
    vehicle: Vehicle | None = None
    system_id: int = 0
    component_ids: list[int] = field(default_factory=list)
    home_offset_m: float = math.nan  # start position from the home position
    start_latlon: tuple[float, float] = (math.nan, math.nan)
    end_latlon: tuple[float, float] = (math.nan, math.nan)
    modes_while_active: set[FlightMode] = field(default_factory=set)
    active_checks: list[bool] = field(default_factory=list)
    north_speeds_mps: list[float] = field(default_factory=list)
    active_after_stop: bool = True
    mode_after_stop: FlightMode | None = None
    speed_after_stop_mps: float = math.nan


def ned_offset_m(a: tuple[float, float], b: tuple[float, float]) -> tuple[float, float]:
    """North and east metres from a to b (lat/lon degrees), flat-earth: fine over tens of metres."""
    north = math.radians(b[0] - a[0]) * EARTH_RADIUS_M
    east = math.radians(b[1] - a[1]) * EARTH_RADIUS_M * math.cos(math.radians(a[0]))
    return north, east


def os_thread_count() -> int:
    """Threads of this process, native ones included (libcmavsdk's are invisible to threading); 0 without /proc."""
    return len(os.listdir(TASKS)) if os.path.isdir(TASKS) else 0


async def wait_until_healthy(telemetry: TelemetryAsync, timeout_s: float) -> None:
    async def healthy() -> None:
        async with aclosing(telemetry.subscribe_health()) as healths:
            async for health in healths:
                if health.is_global_position_ok and health.is_home_position_ok and health.is_armable:
                    return

    await asyncio.wait_for(healthy(), timeout_s)


async def fly(port: int) -> Flight:
    seen = Flight()
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as mavsdk:
        await mavsdk.add_any_connection(f"tcpout://127.0.0.1:{port}")
        system: System | None = await mavsdk.first_autopilot(timeout_s=10.0)
        assert system is not None, "MAVSDK discovered no autopilot"
        seen.autopilot = await system.autopilot_type()
        seen.vehicle = await system.vehicle_type()
        seen.system_id = await system.get_system_id()
        seen.component_ids = await system.component_ids()

        telemetry, action, offboard = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
        await wait_until_healthy(telemetry, timeout_s=15.0)
        home = await telemetry.home()
        start = await telemetry.position()
        seen.start_latlon = (start.latitude_deg, start.longitude_deg)
        seen.home_offset_m = math.hypot(*ned_offset_m((home.latitude_deg, home.longitude_deg), seen.start_latlon))

        await action.arm()
        # MAVSDK refuses to start offboard without a setpoint; yaw 0 = north, along the velocity
        await offboard.set_velocity_ned(VelocityNedYaw(NORTH_MPS, 0.0, 0.0, 0.0))
        await offboard.start()
        end_t = time.monotonic() + ACTIVE_WALL_S
        while time.monotonic() < end_t:
            await asyncio.sleep(0.5)
            seen.active_checks.append(await offboard.is_active())
            seen.modes_while_active.add(await telemetry.flight_mode())
            seen.north_speeds_mps.append((await telemetry.velocity_ned()).north_m_s)
        end = await telemetry.position()
        seen.end_latlon = (end.latitude_deg, end.longitude_deg)

        await offboard.stop()
        seen.active_after_stop = await offboard.is_active()
        # HOLD brings the rover to rest (0.3 s of braking at 1 m/s^2): read until it is, up to 10 s of
        # wall time, however slowly a loaded machine runs the SITL
        rest_by = time.monotonic() + 10.0
        while True:
            await asyncio.sleep(0.2)
            v = await telemetry.velocity_ned()
            seen.speed_after_stop_mps = math.hypot(v.north_m_s, v.east_m_s)
            if seen.speed_after_stop_mps < 0.05 or time.monotonic() > rest_by:
                break
        seen.mode_after_stop = await telemetry.flight_mode()
        await action.disarm()
    return seen


def test_mavsdk_discovers_arms_and_drives_offboard(tmp_path: Path) -> None:
    threads_before = os_thread_count()
    wall0 = time.monotonic()
    with run_sitl(tmp_path, speedup=speedup()) as sitl:
        port = int(sitl.tcp.rsplit(":", 1)[1])
        seen = asyncio.run(asyncio.wait_for(fly(port), 45.0))
        assert sitl.proc.poll() is None, sitl.stderr()
    assert time.monotonic() - wall0 < 45.0

    assert seen.autopilot is Autopilot.ARDUPILOT
    assert seen.vehicle is Vehicle.ROVER
    assert seen.system_id == 1
    assert 1 in seen.component_ids
    assert seen.home_offset_m < 1.0  # the rover starts at home

    # offboard stayed active and in control for the whole 5 s
    assert seen.active_checks and all(seen.active_checks)
    assert seen.modes_while_active == {FlightMode.OFFBOARD}  # MAVSDK's name for Rover's GUIDED
    assert 0.2 < max(seen.north_speeds_mps) < 0.5

    north, east = ned_offset_m(seen.start_latlon, seen.end_latlon)
    assert north > 0.5, f"the rover moved only {north:.2f} m north"
    # no faster than commanded (the SITL can fall behind its speedup, never run ahead of it)
    assert north < NORTH_MPS * speedup() * (ACTIVE_WALL_S + 1.0)
    assert abs(east) < 0.2 * north, f"expected a northbound track, got N {north:.2f} E {east:.2f}"

    assert seen.active_after_stop is False
    assert seen.mode_after_stop is FlightMode.HOLD
    assert seen.speed_after_stop_mps < 0.05

    # MAVSDK's io and callback threads (native, from libcmavsdk) and the executor's are all gone
    deadline = time.monotonic() + 2.0
    while os_thread_count() > threads_before and time.monotonic() < deadline:
        time.sleep(0.05)
    assert os_thread_count() <= threads_before
