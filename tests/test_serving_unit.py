"""``--serve`` against the scripted autopilot: goals and commands offered as the MQTT bridge
offers them, and what the rover is told to do. Real time, no processes, no broker."""

from __future__ import annotations

import asyncio
from dataclasses import replace
from typing import Any

import pytest

from rover_iba.mavlink import dialect as d
from rover_iba.orders import Geofence, Goal, Orders
from rover_iba.service import GoalSpec, Outcome
from rover_iba.serving import Serving
from rover_iba.types import Point2D
from tests.test_service_unit import ScriptedAutopilot, _start


def _moving(ap: ScriptedAutopilot, since: float) -> list[float]:
    return [t for t, m in ap.setpoints if t > since and (abs(m.vx) > 1e-6 or abs(m.yaw_rate) > 1e-6)]


async def _until(cond: Any, timeout_s: float = 3.0) -> None:
    deadline = asyncio.get_running_loop().time() + timeout_s
    while not cond():
        assert asyncio.get_running_loop().time() < deadline, "condition not met in time"
        await asyncio.sleep(0.02)


def test_orders_keep_goal_pause_and_version_straight() -> None:
    o = Orders()
    assert o.command("resume") == "no goal to resume"
    assert o.command("stop") is None and not o.paused  # nothing to stop: accepted, nothing changes
    o.set_goal(Goal("a", Point2D(1.0, 2.0)))
    v = o.version
    assert o.command("stop") is None and o.paused and o.version == v  # paused, same goal
    assert o.command("resume") is None and not o.paused
    o.command("stop")
    o.set_goal(Goal("b", Point2D(3.0, 4.0)))
    assert not o.paused and o.version == v + 1  # a new goal means go
    assert o.command("hold") is None and o.goal is None and o.hold_requested and o.version == v + 2
    assert o.command("dance") == "unknown command 'dance'"


def test_geofence_is_centred_where_asked() -> None:
    fence = Geofence(radius_m=10.0, centre_n_m=100.0, centre_e_m=0.0)
    assert fence.refuses(105.0, 0.0) is None
    assert fence.refuses(0.0, 0.0) is not None and "100 m from its centre" in str(fence.refuses(0.0, 0.0))


def test_goals_and_commands_drive_the_scripted_rover() -> None:
    async def go() -> None:
        service, ap, task = await _start()
        events: list[tuple[str, dict[str, Any]]] = []
        service.listeners.append(lambda e, f: events.append((e, f)))
        serving = Serving(service)
        assert serving.offer_goal("early", GoalSpec(north_m=5.0, east_m=0.0)) == \
            "not ready: the vehicle is still starting up"
        run = asyncio.create_task(serving.serve())
        await _until(lambda: serving.ready)
        await asyncio.sleep(0.3)
        assert not _moving(ap, 0.0), "moved without a goal"
        assert serving.offer_command("resume") == "no goal to resume"
        assert "outside the geofence" in str(serving.offer_goal("far", GoalSpec(north_m=600.0, east_m=0.0)))
        assert serving.offer_goal("g1", GoalSpec(north_m=50.0, east_m=0.0)) is None
        await _until(lambda: bool(_moving(ap, 0.0)))
        assert ap.mode == d.RoverMode.GUIDED
        assert serving.offer_goal("g1", GoalSpec(north_m=50.0, east_m=0.0)) is None  # a QoS 1 repeat
        assert [e for e, _ in events].count("goal_accepted") == 1

        assert serving.offer_command("stop") is None
        t_stop = ap.now()
        await asyncio.sleep(0.6)
        late = _moving(ap, t_stop)
        assert not late or max(late) - t_stop <= 0.2, "still moving 0.2 s after stop"
        assert ap.setpoints[-1][0] > t_stop + 0.4  # ... while still holding the rover in GUIDED
        assert serving.snapshot()["paused"] is True and ap.mode == d.RoverMode.GUIDED
        assert serving.offer_command("resume") is None
        t_resume = ap.now()
        await _until(lambda: bool(_moving(ap, t_resume)))

        assert serving.offer_goal("g2", GoalSpec(north_m=0.0, east_m=-30.0)) is None
        await _until(lambda: service.goal_id == "g2")
        state = serving.snapshot()
        assert state["goal"] == {"id": "g2", "x_m": 0.0, "y_m": -30.0} and state["link_ok"] is True

        assert serving.offer_command("hold") is None
        t_hold = ap.now()
        await _until(lambda: ap.mode == d.RoverMode.HOLD)
        await asyncio.sleep(0.3)
        assert not _moving(ap, t_hold + 0.15)
        assert serving.snapshot()["goal"] is None
        n = len(ap.setpoints)
        await asyncio.sleep(0.3)
        assert len(ap.setpoints) == n, "setpoints after HOLD"

        service.stop.set()
        assert await run == Outcome.INTERRUPTED
        assert [e for e, _ in events] [:2] == ["goal_accepted", "goal_accepted"]
        assert {f["goal_id"] for e, f in events if e == "goal_accepted"} == {"g1", "g2"}
        await service.vehicle.close()
        task.cancel()
    asyncio.run(go())


def test_a_pilot_taking_over_ends_the_goal_but_not_the_service() -> None:
    async def go() -> None:
        service, ap, task = await _start()
        events: list[tuple[str, dict[str, Any]]] = []
        service.listeners.append(lambda e, f: events.append((e, f)))
        serving = Serving(service)
        run = asyncio.create_task(serving.serve())
        await _until(lambda: serving.ready)
        serving.offer_goal("g1", GoalSpec(north_m=50.0, east_m=0.0))
        await _until(lambda: bool(_moving(ap, 0.0)))
        ap.mode = d.RoverMode.MANUAL  # seen at the scripted autopilot's next HEARTBEAT (1 Hz)
        await _until(lambda: any(e == "pilot_override" for e, _ in events))
        t_seen = ap.now()
        override = next(f for e, f in events if e == "pilot_override")
        assert override["goal_id"] == "g1" and override["mode"] == "MANUAL"
        await asyncio.sleep(0.5)
        assert not [t for t, _ in ap.setpoints if t > t_seen + 0.05], "commanded after the pilot took over"
        assert ap.mode == d.RoverMode.MANUAL  # never switched back
        assert not run.done() and serving.snapshot()["goal"] is None
        # while the pilot has it, MQTT can neither send it somewhere nor switch it to HOLD
        assert str(serving.offer_goal("g2", GoalSpec(north_m=10.0, east_m=0.0))).startswith(
            "mode MANUAL: a pilot has the rover")
        assert str(serving.offer_command("hold")).startswith("mode MANUAL: a pilot has the rover")
        # once the pilot parks it in HOLD, the next goal engages again
        ap.mode = d.RoverMode.HOLD
        await _until(lambda: service.vehicle.mode == d.RoverMode.HOLD)
        assert serving.offer_goal("g2", GoalSpec(north_m=10.0, east_m=0.0)) is None
        await _until(lambda: service.goal_id == "g2" and service.vehicle.mode == d.RoverMode.GUIDED)
        service.stop.set()
        assert await run == Outcome.INTERRUPTED
        assert ap.mode == d.RoverMode.HOLD  # interrupted while driving: zero and HOLD
        await service.vehicle.close()
        task.cancel()
    asyncio.run(go())


@pytest.mark.parametrize("polygon", [((-5.0, -5.0), (5.0, -5.0), (5.0, 5.0), (-5.0, 5.0))])
def test_a_polygon_geofence_refuses_goals_outside_it(polygon: tuple[tuple[float, float], ...]) -> None:
    async def go() -> None:
        service, _ap, task = await _start()
        serving = Serving(service)
        serving.geofence = replace(serving.geofence, polygon=polygon)
        run = asyncio.create_task(serving.serve())
        await _until(lambda: serving.ready)
        assert serving.offer_goal("out", GoalSpec(north_m=8.0, east_m=0.0)) == "outside the geofence polygon"
        assert serving.offer_goal("in", GoalSpec(north_m=4.0, east_m=0.0)) is None
        assert service.stats.goals_refused == 1 and service.stats.goals_accepted == 1
        service.stop.set()
        await run
        await service.vehicle.close()
        task.cancel()
    asyncio.run(go())


def test_hold_while_the_goal_is_still_engaging_ends_in_hold() -> None:
    """hold arrives before the HEARTBEAT shows the GUIDED the goal asked for: HOLD must still be
    sent (the last HEARTBEAT's HOLD is stale by then)."""
    async def go() -> None:
        service, ap, task = await _start()
        serving = Serving(service)
        run = asyncio.create_task(serving.serve())
        await _until(lambda: serving.ready)
        assert ap.mode == d.RoverMode.HOLD
        assert serving.offer_goal("g", GoalSpec(north_m=20.0, east_m=0.0)) is None
        await _until(lambda: ap.mode == d.RoverMode.GUIDED)   # the request is through ...
        assert serving.offer_command("hold") is None           # ... the HEARTBEAT not yet
        await asyncio.sleep(1.5)
        assert ap.mode == d.RoverMode.HOLD and serving.snapshot()["goal"] is None
        assert not _moving(ap, 0.0)
        service.stop.set()
        await run
        await service.vehicle.close()
        task.cancel()
    asyncio.run(go())


def test_orders_that_change_before_the_first_tick_are_obeyed_before_any_setpoint() -> None:
    """A hold (or a new goal) taken in the last moment of engaging: drive_to is handed the goal's
    own version and acts on the change at its first tick."""
    async def go() -> None:
        service, ap, task = await _start()
        await service.prepare()
        orders = service.orders
        orders.set_goal(Goal("g1", Point2D(30.0, 0.0)))
        v1 = orders.version
        orders.command("hold")
        ap.mode = d.RoverMode.GUIDED
        await _until(lambda: service.vehicle.mode == d.RoverMode.GUIDED)
        assert await service.drive_to(Point2D(30.0, 0.0), "g1", v1) is None
        assert not _moving(ap, 0.0)
        orders.set_goal(Goal("g1", Point2D(30.0, 0.0)))
        v2 = orders.version
        orders.set_goal(Goal("g2", Point2D(0.0, -30.0)))
        drive = asyncio.create_task(service.drive_to(Point2D(30.0, 0.0), "g1", v2))
        await _until(lambda: bool(_moving(ap, 0.0)))
        assert service.goal_id == "g2" and service.goal_point == Point2D(0.0, -30.0)
        first = next(m for t, m in ap.setpoints if abs(m.vx) > 1e-6 or abs(m.yaw_rate) > 1e-6)
        assert first.yaw_rate < 0  # turning west, to g2 (not straight on to g1, north)
        service.stop.set()
        await drive
        await service.vehicle.close()
        task.cancel()
    asyncio.run(go())


def test_hold_is_obeyed_while_the_data_is_stale() -> None:
    async def go() -> None:
        service, ap, task = await _start()
        serving = Serving(service)
        run = asyncio.create_task(serving.serve())
        await _until(lambda: serving.ready)
        serving.offer_goal("g", GoalSpec(north_m=50.0, east_m=0.0))
        await _until(lambda: bool(_moving(ap, 0.0)))
        ap.ranges_on = False
        await asyncio.sleep(0.8)                 # stale: zero velocity, still GUIDED
        assert ap.mode == d.RoverMode.GUIDED
        assert serving.offer_command("hold") is None
        await _until(lambda: ap.mode == d.RoverMode.HOLD, 2.0)
        assert serving.snapshot()["goal"] is None and serving.snapshot()["planner_mode"] == "idle"
        ap.ranges_on = True                      # fresh data again: nothing drives on by itself
        t = ap.now()
        await asyncio.sleep(0.8)
        assert not _moving(ap, t) and ap.mode == d.RoverMode.HOLD
        service.stop.set()
        await run
        await service.vehicle.close()
        task.cancel()
    asyncio.run(go())
