"""The service against a scripted PX4 over the in-memory transport: recognised from its HEARTBEAT,
its parameters read (integers bytewise), OFFBOARD asked for only after a second of setpoints and
refused without them (as PX4 does), velocity setpoints, AUTO.LOITER at the end, a pilot's
POSCTL ending the run with no setpoint after it. Real time, no processes. The scripted PX4 is a
contract, not a simulator: what it does is what PX4 was measured doing (docs/px4.md)."""

from __future__ import annotations

import asyncio
import itertools
import math
import struct
from typing import Any

from rover_iba.autopilot import px4 as p
from rover_iba.clock import Clock
from rover_iba.config import RoverConfig
from rover_iba.link.transport import MemoryTransport
from rover_iba.link.vehicle import Vehicle
from rover_iba.mavlink.codec import distance_sensor_message, local_position_ned_message
from rover_iba.mavlink.dialect import TYPE_MASK_VELOCITY
from rover_iba.mavlink.dialect import mavlink as M
from rover_iba.mavlink.framing import FrameCodec
from rover_iba.service import GoalSpec, Outcome, Service
from rover_iba.types import Pose2D

SYSID = 3
PARAMS: dict[str, tuple[float, int]] = {
    "COM_OF_LOSS_T": (1.0, M.MAV_PARAM_TYPE_REAL32),
    "COM_OBL_RC_ACT": (struct.unpack("<f", struct.pack("<i", 0))[0], M.MAV_PARAM_TYPE_INT32),
    "RO_YAW_P": (5.0, M.MAV_PARAM_TYPE_REAL32),
}


class ScriptedPx4:
    """HEARTBEAT (autopilot 12, UNINIT first), ESTIMATOR_STATUS (position after 0.5 s), pose at
    20 Hz, a lidar bridge's 8 free beams (component 158); OFFBOARD only while setpoints arrive;
    its failsafe after COM_OF_LOSS_T without one (POSCTL, as measured)."""

    def __init__(self, end: MemoryTransport, refuse_offboard: int = 0) -> None:
        self.end = end
        self.refuse_offboard = refuse_offboard   # OFFBOARD requests to deny even with setpoints (it missed some)
        self.tx, self.lidar, self.rx = FrameCodec(SYSID, 1), FrameCodec(SYSID, 158), FrameCodec(SYSID, 1)
        self.mode, self.armed = p.AUTO_LOITER, False
        self.x_m = 0.0
        self.setpoints: list[tuple[float, Any]] = []
        self.modes_asked: list[tuple[float, tuple[int, int], int]] = []   # (t, (main, sub), result)
        self.params_asked: list[str] = []
        self.heartbeats: list[tuple[float, int]] = []
        self.t0 = asyncio.get_running_loop().time()

    def now(self) -> float:
        return asyncio.get_running_loop().time() - self.t0

    def send(self, msg: Any, codec: FrameCodec | None = None) -> None:
        self.end.send((codec or self.tx).encode(msg))

    def last_setpoint_age(self) -> float:
        return self.now() - self.setpoints[-1][0] if self.setpoints else math.inf

    async def serve(self) -> None:
        reader = asyncio.create_task(self._read())
        try:
            k = 0
            while True:
                t = self.now()
                if self.mode == p.OFFBOARD and self.last_setpoint_age() > 1.0:
                    self.mode = p.POSCTL                     # COM_OF_LOSS_T, COM_OBL_RC_ACT 0
                if k % 10 == 0:
                    self.heartbeat()
                    flags = 1023 if t > 0.5 else 37
                    self.send(M.MAVLink_estimator_status_message(int(t * 1e6), flags, 0, 0, 0, 0, 0, 0, 0, 0))
                    self.send(M.MAVLink_sys_status_message(0, 0, 0x1320C83F, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0))
                moving = self.mode == p.OFFBOARD and self.armed and self.setpoints
                if moving:
                    sp = self.setpoints[-1][1]
                    self.x_m += math.hypot(sp.vx, sp.vy) * 0.05
                ms = int(t * 1000)
                self.send(local_position_ned_message(ms, Pose2D(self.x_m, 0.0, 0.0), 0.0))
                self.send(M.MAVLink_attitude_message(ms, 0, 0, 0.0, 0, 0, 0))
                for s in range(8):
                    self.send(distance_sensor_message(ms, s, s, math.inf, 0.2, 8.0, math.radians(45)), self.lidar)
                k += 1
                await asyncio.sleep(0.05)
        finally:
            reader.cancel()

    def heartbeat(self) -> None:
        status = M.MAV_STATE_UNINIT if self.now() < 0.3 else M.MAV_STATE_ACTIVE if self.armed else M.MAV_STATE_STANDBY
        base = 1 | (128 if self.armed else 0)
        self.send(M.MAVLink_heartbeat_message(M.MAV_TYPE_GROUND_ROVER, M.MAV_AUTOPILOT_PX4, base, self.mode, status, 3))
        self.heartbeats.append((self.now(), self.mode))

    def pilot_takes(self, mode: int) -> None:
        self.mode = mode
        self.heartbeat()

    async def _read(self) -> None:
        while True:
            for m in self.rx.feed(await self.end.recv()):
                kind = m.get_type()
                if kind == "SET_POSITION_TARGET_LOCAL_NED":
                    self.setpoints.append((self.now(), m))
                elif kind == "PARAM_REQUEST_READ":
                    name = str(m.param_id).rstrip("\x00")
                    self.params_asked.append(name)
                    value, kind_ = PARAMS[name]
                    self.send(M.MAVLink_param_value_message(name.encode(), value, kind_, len(PARAMS), 0))
                elif kind == "COMMAND_LONG":
                    self.send(M.MAVLink_command_ack_message(m.command, self._command(m), 0, 0,
                                                            m.get_srcSystem(), m.get_srcComponent()))

    def _command(self, m: Any) -> int:
        if m.command == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            return M.MAV_RESULT_FAILED if int(m.param1) == M.MAVLINK_MSG_ID_HEARTBEAT else M.MAV_RESULT_ACCEPTED
        if m.command == M.MAV_CMD_DO_SET_MODE:
            main, sub = int(m.param2), int(m.param3)
            result = M.MAV_RESULT_ACCEPTED
            if main == p.MainMode.OFFBOARD and (self.last_setpoint_age() > 0.5 or self.refuse_offboard > 0):
                result = M.MAV_RESULT_DENIED                 # "No offboard signal" (or scripted: it missed some)
                self.refuse_offboard = max(0, self.refuse_offboard - 1)
            self.modes_asked.append((self.now(), (main, sub), result))
            if result == M.MAV_RESULT_ACCEPTED:
                self.mode = p.custom_mode(main, sub)
                self.heartbeat()
            return result
        if m.command == M.MAV_CMD_COMPONENT_ARM_DISARM:
            self.armed = bool(m.param1)
            return M.MAV_RESULT_ACCEPTED
        return M.MAV_RESULT_ACCEPTED


async def _start(named: str = "auto", config: RoverConfig | None = None, refuse_offboard: int = 0
                 ) -> tuple[Service, ScriptedPx4, asyncio.Task[None]]:
    a, b = MemoryTransport.pair()
    px4 = ScriptedPx4(b, refuse_offboard)
    task = asyncio.create_task(px4.serve())
    vehicle = Vehicle(a, Clock(), autopilot_system=SYSID, autopilot=named)
    await vehicle.start()
    return Service(config or RoverConfig(), vehicle, Clock(), arm=True), px4, task


def test_an_offboard_refusal_is_asked_again_while_the_stops_stream_and_a_third_ends_the_run() -> None:
    async def go(refusals: int) -> tuple[Outcome, Service, ScriptedPx4]:
        service, px4, task = await _start(refuse_offboard=refusals)
        outcome = await asyncio.wait_for(service.run(GoalSpec(north_m=1.0, east_m=0.0)), 60)
        await service.vehicle.close()
        task.cancel()
        return outcome, service, px4

    outcome, service, px4 = asyncio.run(go(1))
    assert outcome == Outcome.REACHED, service.stats.message
    offboard = [(t, r) for t, (main, _), r in px4.modes_asked if main == p.MainMode.OFFBOARD]
    # the scripted refusal, and one more only if this machine stalled the stream past 0.5 s
    denied = len(offboard) - 1
    assert 1 <= denied <= 2 and [r for _, r in offboard] == [M.MAV_RESULT_DENIED] * denied + [M.MAV_RESULT_ACCEPTED]
    assert service.stats.mode_retries == denied
    assert all(b[0] - a[0] >= 0.9 for a, b in itertools.pairwise(offboard))   # each after another prestream
    between = [m for t, m in px4.setpoints if offboard[0][0] <= t <= offboard[-1][0]]
    assert len(between) >= 5 and all(m.vx == 0.0 and m.vy == 0.0 for m in between)

    outcome, service, px4 = asyncio.run(go(3))
    assert outcome == Outcome.NOT_READY and "OFFBOARD refused" in service.stats.message
    assert [r for _, (main, _), r in px4.modes_asked if main == p.MainMode.OFFBOARD] == [M.MAV_RESULT_DENIED] * 3
    assert service.stats.mode_retries == 2
    assert all(m.vx == 0.0 and m.vy == 0.0 for _, m in px4.setpoints)   # never a moving rover
    assert px4.x_m == 0.0


def test_a_car_config_that_can_reverse_is_driven_on_px4_without_reversing(caplog: Any, monkeypatch: Any) -> None:
    import rover_iba.service
    from rover_iba.config import load_rover_config
    from tests.conftest import CAR_TOML, LIDAR72
    car = load_rover_config(CAR_TOML, LIDAR72)
    assert car.vehicle.can_reverse
    made_for: list[Any] = []     # the vehicle each planner the service made was made for
    real_make = rover_iba.service.make_planner

    def recording_make(name: str, vehicle: Any, *args: Any, **kwargs: Any) -> Any:
        made_for.append(vehicle)
        return real_make(name, vehicle, *args, **kwargs)
    monkeypatch.setattr(rover_iba.service, "make_planner", recording_make)

    async def go() -> None:
        service, px4, task = await _start(config=car)
        with caplog.at_level("WARNING", logger="rover_iba"):
            outcome = await asyncio.wait_for(service.run(GoalSpec(north_m=1.5, east_m=0.0)), 60)
        assert outcome == Outcome.REACHED, service.stats.message
        assert not service.drive_vehicle.can_reverse and service.drive_vehicle.max_reverse_speed_mps == 0.0
        assert service.drive_vehicle.min_turn_radius_m == car.vehicle.min_turn_radius_m
        assert service.stats.unrunnable == 0
        assert max(math.hypot(m.vx, m.vy) for _, m in px4.setpoints) > 0.3
        assert len(made_for) == 2                # run's early check of the name, then drive_to's
        driven = made_for[-1]
        assert not driven.can_reverse and driven.max_reverse_speed_mps == 0.0 and driven.is_car
        await service.vehicle.close()
        task.cancel()
    asyncio.run(go())
    assert any("planning without reversing" in r.getMessage() for r in caplog.records)


def test_a_px4_rover_is_driven_in_offboard_with_velocity_setpoints_and_left_in_loiter() -> None:
    async def go() -> None:
        service, px4, task = await _start()
        outcome = await asyncio.wait_for(service.run(GoalSpec(north_m=1.5, east_m=0.0)), 60)
        assert outcome == Outcome.REACHED, service.stats.message
        assert px4.params_asked == ["COM_OF_LOSS_T", "COM_OBL_RC_ACT", "RO_YAW_P"]
        assert service.setpoint_lifetime_s == 1.0 + p.FAILSAFE_REACTION_S
        offboard = [(t, r) for t, mode, r in px4.modes_asked if mode == (6, 0)]
        assert offboard == [(offboard[0][0], M.MAV_RESULT_ACCEPTED)]
        first_sp = px4.setpoints[0][0]
        assert offboard[0][0] - first_sp >= p.PRESTREAM_S - 0.05   # a second of setpoints first
        before = [t for t, _ in px4.setpoints if t <= offboard[0][0]]
        assert max(b - a for a, b in itertools.pairwise(before)) < 0.5   # above 2 Hz
        times = [t for t, _ in px4.setpoints]
        assert max(b - a for a, b in itertools.pairwise(times)) < 0.5   # no gap PX4's failsafe sees
        assert all(m.type_mask == TYPE_MASK_VELOCITY for _, m in px4.setpoints)
        assert max(math.hypot(m.vx, m.vy) for _, m in px4.setpoints) > 0.3
        assert px4.modes_asked[-1][1] == (4, 3)                  # AUTO.LOITER at the end
        assert px4.mode == p.AUTO_LOITER
        await service.vehicle.close()
        task.cancel()
    asyncio.run(go())


def test_px4s_posctl_ends_the_run_and_no_setpoint_follows() -> None:
    async def go() -> None:
        service, px4, task = await _start()
        run = asyncio.create_task(service.run(GoalSpec(north_m=40.0, east_m=0.0)))
        while px4.x_m < 0.3:
            await asyncio.sleep(0.05)
        px4.pilot_takes(p.POSCTL)
        taken = px4.now()
        assert await asyncio.wait_for(run, 10) == Outcome.PILOT_OVERRIDE
        assert "mode POSCTL" in service.stats.message
        late = [t for t, _ in px4.setpoints if t > taken + 0.15]   # one tick in flight at most
        assert not late
        assert [m for t, m, _ in px4.modes_asked if t > taken] == []   # never switched back
        await service.vehicle.close()
        task.cancel()
    asyncio.run(go())


def test_naming_the_wrong_autopilot_is_refused_before_anything_is_asked() -> None:
    async def go() -> None:
        service, px4, task = await _start(named="ardupilot")
        outcome = await asyncio.wait_for(service.run(GoalSpec(north_m=1.0, east_m=0.0)), 20)
        assert outcome == Outcome.NOT_READY
        assert "--autopilot ardupilot" in service.stats.message
        assert px4.modes_asked == [] and px4.setpoints == []
        await service.vehicle.close()
        task.cancel()
    asyncio.run(go())
