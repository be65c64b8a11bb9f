"""The service against a scripted autopilot over the in-memory transport: start-up, stale data,
the stream-request fallback. Real time, no processes."""

from __future__ import annotations

import asyncio
import math
import time
from typing import Any

import pytest

from rover_iba.clock import Clock
from rover_iba.config import RoverConfig
from rover_iba.link.transport import MemoryTransport
from rover_iba.link.vehicle import Vehicle
from rover_iba.mavlink import dialect as d
from rover_iba.mavlink.codec import distance_sensor_message, local_position_ned_message
from rover_iba.mavlink.dialect import mavlink as M
from rover_iba.mavlink.framing import FrameCodec
from rover_iba.service import GoalSpec, Outcome, Service
from rover_iba.types import Pose2D


class ScriptedAutopilot:
    """Answers commands, streams pose at 20 Hz (moving north at the last setpoint's speed while
    in GUIDED) and 8 proximity sectors while ``ranges_on``."""

    def __init__(self, end: MemoryTransport, accept_intervals: bool = True, ack: bool = True) -> None:
        self.ack = ack
        self.end = end
        self.tx = FrameCodec(1, 1)
        self.lidar_tx = FrameCodec(1, 158)
        self.rx = FrameCodec(1, 1)
        self.accept_intervals = accept_intervals
        self.mode, self.armed = d.RoverMode.HOLD, True
        self.ranges_on = True
        self.lidar = False    # also a lidar bridge's OBSTACLE_DISTANCE (component 158), forwarded
        self.pose_every = 1   # send the pose every Nth 20 Hz cycle (a ground station's stream request)
        self.x_m = 0.0
        self.setpoints: list[tuple[float, Any]] = []
        self.received: list[Any] = []
        self.t0 = asyncio.get_running_loop().time()

    def send(self, msg: Any) -> None:
        self.end.send(self.tx.encode(msg))

    def now(self) -> float:
        return asyncio.get_running_loop().time() - self.t0

    async def serve(self) -> None:
        reader = asyncio.create_task(self._read())
        try:
            k = 0
            while True:
                if k % 20 == 0:
                    base = 1 | (128 if self.armed else 0)
                    self.send(M.MAVLink_heartbeat_message(10, 3, base, int(self.mode), 4, 3))
                    self.send(M.MAVLink_ekf_status_report_message(0x33F, 0, 0, 0, 0, 0))
                if self.setpoints and self.mode == d.RoverMode.GUIDED:  # it drives (north) as told
                    self.x_m += float(self.setpoints[-1][1].vx) * 0.05
                if k % self.pose_every == 0:
                    self.send(local_position_ned_message(k * 50, Pose2D(self.x_m, 0.0, 0.0), 0.0))
                    self.send(M.MAVLink_attitude_message(k * 50, 0, 0, 0.0, 0, 0, 0))
                if self.ranges_on:
                    for s in range(8):
                        self.send(distance_sensor_message(k * 50, 10 + s, s, math.inf, 0.2, 8.0, math.radians(45)))
                    if self.lidar:
                        self.end.send(self.lidar_tx.encode(M.MAVLink_obstacle_distance_message(
                            k * 50_000, 0, [500] * 72, 5, 20, 1200)))
                k += 1
                await asyncio.sleep(0.05)
        finally:
            reader.cancel()

    async def _read(self) -> None:
        while True:
            for m in self.rx.feed(await self.end.recv()):
                self.received.append(m)
                kind = m.get_type()
                if kind == "COMMAND_LONG" and self.ack:
                    result = 0
                    if m.command == M.MAV_CMD_SET_MESSAGE_INTERVAL and not self.accept_intervals:
                        result = M.MAV_RESULT_DENIED
                    if m.command == M.MAV_CMD_DO_SET_MODE:
                        self.mode = d.RoverMode(int(m.param2))
                    self.send(M.MAVLink_command_ack_message(m.command, result, 0, 0, 1, m.get_srcComponent()))
                elif kind == "SET_POSITION_TARGET_LOCAL_NED":
                    self.setpoints.append((self.now(), m))


async def _start(accept_intervals: bool = True, ack: bool = True,
                 component: int = 191) -> tuple[Service, ScriptedAutopilot, asyncio.Task[None]]:
    a, b = MemoryTransport.pair()
    ap = ScriptedAutopilot(b, accept_intervals, ack)
    task = asyncio.create_task(ap.serve())
    vehicle = Vehicle(a, Clock(), component_id=component)
    await vehicle.start()
    return Service(RoverConfig(), vehicle, Clock()), ap, task


def test_stale_ranges_give_zero_velocity_within_one_tick() -> None:
    async def go() -> None:
        service, ap, task = await _start()
        run = asyncio.create_task(service.run(GoalSpec(north_m=50.0, east_m=0.0)))
        while not [s for s in ap.setpoints if s[1].vx > 0.05]:
            await asyncio.sleep(0.05)
        assert ap.mode == d.RoverMode.GUIDED
        ap.ranges_on = False
        cut = ap.now()
        await asyncio.sleep(1.2)
        after = [(t - cut, m) for t, m in ap.setpoints if t > cut]
        moving = [t for t, m in after if abs(m.vx) > 1e-6 or abs(m.yaw_rate) > 1e-6]
        assert moving and max(moving) <= 0.5 + 0.125 + 0.05  # stale limit + at most one tick (+ slack)
        assert all(abs(m.vx) < 1e-6 for t, m in after if t > 0.7)
        ap.ranges_on = True  # fresh data again: it drives on
        await asyncio.sleep(0.5)
        assert ap.setpoints[-1][1].vx > 0.05
        service.stop.set()
        assert await run == Outcome.INTERRUPTED
        assert service.stats.stale_ticks >= 2
        assert ap.mode == d.RoverMode.HOLD and abs(ap.setpoints[-1][1].vx) < 1e-6
        await service.vehicle.close()
        task.cancel()
    asyncio.run(go())


def test_refused_intervals_fall_back_to_request_data_stream() -> None:
    async def go() -> None:
        service, ap, task = await _start(accept_intervals=False)
        await service.prepare()
        await asyncio.sleep(0.05)  # let the scripted autopilot read what was sent
        kinds = [m.get_type() for m in ap.received]
        assert "REQUEST_DATA_STREAM" in kinds
        streams = {m.req_stream_id for m in ap.received if m.get_type() == "REQUEST_DATA_STREAM"}
        assert {M.MAV_DATA_STREAM_POSITION, M.MAV_DATA_STREAM_EXTRA1, M.MAV_DATA_STREAM_EXTRA3} <= streams
        await service.vehicle.close()
        task.cancel()
    asyncio.run(go())


def test_a_disarmed_rover_is_not_armed_without_permission() -> None:
    async def go() -> None:
        service, ap, task = await _start()
        ap.armed = False
        cfg = service.config
        from dataclasses import replace
        service.config = replace(cfg, service=replace(cfg.service, ready_timeout_s=1.0))
        outcome = await service.run(GoalSpec(north_m=5.0, east_m=0.0))
        assert outcome == Outcome.NOT_READY and "armed" in service.stats.message
        assert not [m for m in ap.received if m.get_type() == "COMMAND_LONG"
                    and m.command == M.MAV_CMD_COMPONENT_ARM_DISARM]
        assert not [s for s in ap.setpoints if abs(s[1].vx) > 1e-6]
        await service.vehicle.close()
        task.cancel()
    asyncio.run(go())


@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_non_finite_pose_never_reaches_the_planner(bad: float) -> None:
    async def go() -> None:
        a, b = MemoryTransport.pair()
        v = Vehicle(a, Clock())
        await v.start()
        tx = FrameCodec(1, 1)
        b.send(tx.encode(M.MAVLink_heartbeat_message(10, 3, 1, 15, 4, 3)))
        b.send(tx.encode(M.MAVLink_local_position_ned_message(0, bad, 0, 0, 0, 0, 0)))
        b.send(tx.encode(M.MAVLink_attitude_message(0, 0, 0, bad, 0, 0, 0)))
        await asyncio.sleep(0.02)
        assert v.pose(v.clock.now())[0] is None and sum(v.dropped.values()) == 2
        await v.close()
    asyncio.run(go())


def test_a_signal_during_start_up_is_honoured_at_once() -> None:
    async def go() -> None:
        service, _ap, task = await _start(ack=False)  # an autopilot that never answers commands
        run = asyncio.create_task(service.run(GoalSpec(north_m=5.0, east_m=0.0)))
        await asyncio.sleep(0.3)
        t0 = asyncio.get_running_loop().time()
        service.stop.set()
        assert await run == Outcome.INTERRUPTED
        assert asyncio.get_running_loop().time() - t0 < 0.2
        await service.vehicle.close()
        task.cancel()
    asyncio.run(go())


def test_another_component_id_gets_its_acks() -> None:
    async def go() -> None:
        service, ap, task = await _start(component=196)
        await service.vehicle.wait_autopilot(1.0)
        await service.vehicle.set_mode(d.RoverMode.GUIDED)  # raises if the ACK were not recognised
        assert ap.mode == d.RoverMode.GUIDED
        assert {m.get_srcComponent() for m in ap.received} == {196}
        await service.vehicle.close()
        task.cancel()
    asyncio.run(go())


def test_auto_discovery_refuses_to_guess_between_two_autopilots() -> None:
    async def go() -> None:
        a, b = MemoryTransport.pair()
        ap = ScriptedAutopilot(b)
        task = asyncio.create_task(ap.serve())
        impostor = FrameCodec(77, 1)

        async def pretend() -> None:
            while True:
                b.send(impostor.encode(M.MAVLink_heartbeat_message(10, 3, 1, 4, 4, 3)))
                await asyncio.sleep(0.2)

        fake = asyncio.create_task(pretend())
        vehicle = Vehicle(a, Clock(), autopilot_system=None)
        await vehicle.start()
        service = Service(RoverConfig(), vehicle, Clock())
        assert await service.run(GoalSpec(north_m=5.0, east_m=0.0)) == Outcome.NOT_READY
        assert "more than one autopilot heard" in service.stats.message
        assert "system 1 " in service.stats.message and "system 77 " in service.stats.message
        assert not ap.setpoints and ap.mode == d.RoverMode.HOLD     # nothing was commanded
        await vehicle.close()
        fake.cancel()
        task.cancel()
    asyncio.run(go())


def test_beside_a_lidar_the_proximity_sectors_are_asked_for_slowly() -> None:
    def distance_sensor_intervals(ap: ScriptedAutopilot) -> list[float]:
        return [m.param2 for m in ap.received if m.get_type() == "COMMAND_LONG"
                and m.command == M.MAV_CMD_SET_MESSAGE_INTERVAL and int(m.param1) == M.MAVLINK_MSG_ID_DISTANCE_SENSOR]

    async def go(lidar: bool) -> list[float]:
        service, ap, task = await _start()
        ap.lidar = lidar
        await service.prepare()
        await asyncio.sleep(0.05)
        await service.vehicle.close()
        task.cancel()
        return distance_sensor_intervals(ap)

    assert asyncio.run(go(False)) == [50_000]               # sectors alone: 20 Hz, as the pose
    assert asyncio.run(go(True)) == [50_000, 1_000_000]     # beside a lidar, unused: 1 Hz


def test_a_stream_rate_reset_by_a_ground_station_is_asked_for_again() -> None:
    async def go() -> None:
        service, ap, task = await _start()
        run = asyncio.create_task(service.run(GoalSpec(north_m=50.0, east_m=0.0)))
        while not [s for s in ap.setpoints if s[1].vx > 0.05]:
            await asyncio.sleep(0.05)
        asked = sum(1 for m in ap.received if m.get_type() == "COMMAND_LONG"
                    and m.command == M.MAV_CMD_SET_MESSAGE_INTERVAL and int(m.param1) == 32)
        ap.pose_every = 10          # 2 Hz instead of 20: what REQUEST_DATA_STREAM(POSITION, 2) did
        await asyncio.sleep(5.0)
        again = sum(1 for m in ap.received if m.get_type() == "COMMAND_LONG"
                    and m.command == M.MAV_CMD_SET_MESSAGE_INTERVAL and int(m.param1) == 32)
        service.stop.set()
        await run
        assert asked >= 1 and again > asked
        await service.vehicle.close()
        task.cancel()
    asyncio.run(go())


def test_a_pilots_mode_is_acted_on_at_the_next_tick_even_when_every_tick_runs_late(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """A planner step longer than 1.25 control periods (a loaded companion) releases every tick
    at once, ahead of the loop's reader at each turn. The tick must still judge every frame the
    link holds: before Vehicle.drain it acted on frames two turns old, and on ArduPilot's SITL at
    x10 sent three setpoints after the pilot's MANUAL had reached it (a fresh-clone CI run)."""
    import rover_iba.service as service_module

    real = service_module.make_planner

    def slow_planner(*args: Any, **kwargs: Any) -> Any:
        planner = real(*args, **kwargs)
        step = planner.step

        def late_step(obs: Any) -> Any:
            time.sleep(0.15)    # the loop blocked: 1.5 periods at 10 Hz
            return step(obs)
        planner.step = late_step
        return planner

    monkeypatch.setattr(service_module, "make_planner", slow_planner)

    async def go() -> None:
        service, ap, task = await _start()
        sent: list[bytes] = []
        wire = service.vehicle.transport
        send = wire.send

        def recorded(data: bytes) -> None:
            sent.append(data)
            send(data)
        monkeypatch.setattr(wire, "send", recorded)
        run = asyncio.create_task(service.run(GoalSpec(north_m=50.0, east_m=0.0)))
        while not [s for s in ap.setpoints if s[1].vx > 0.05]:
            await asyncio.sleep(0.05)
        ap.mode = d.RoverMode.MANUAL
        ap.send(M.MAVLink_heartbeat_message(10, 3, 1 | 128, int(ap.mode), 4, 3))   # in the service's link now
        handed = len(sent)
        assert await asyncio.wait_for(run, 10.0) == Outcome.PILOT_OVERRIDE
        codec = FrameCodec(1, 1)
        late = [m for data in sent[handed:] for m in codec.feed(data)
                if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
        assert not late, f"{len(late)} setpoints after the MANUAL heartbeat was in the service's link"
        await service.vehicle.close()
        task.cancel()
    asyncio.run(go())
