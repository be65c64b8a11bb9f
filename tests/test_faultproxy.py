"""The fault proxy's model (sitl/rigs/faultproxy.py), without sockets."""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as M

from sitl.rigs.faultproxy import FaultModel, LinkFaults


def _frame(msg: M.MAVLink_message, system: int, component: int) -> bytes:
    return bytes(msg.pack(M.MAVLink(None, srcSystem=system, srcComponent=component)))


def test_a_blackout_is_stamped_on_the_autopilot_s_clock_only() -> None:
    model = FaultModel(LinkFaults.parse("blackout=10-20"))
    autopilot = [_frame(M.MAVLink_local_position_ned_message(ms, 0, 0, 0, 0, 0, 0), 1, 1) for ms in (5200, 8100)]
    ground_station = _frame(M.MAVLink_system_time_message(0, 99_000), 1, 190)   # forwarded by the autopilot
    service = _frame(M.MAVLink_set_position_target_local_ned_message(1, 1, 1, 1, 0xDC7, 0, 0, 0, 0.4, 0, 0, 0,
                                                                     0, 0, 0, 0), 255, 191)
    assert model.decide(autopilot[0], 5.0) != []          # before the window: delivered, not stamped
    assert "blackout_first_ms" not in model.counts
    for data in (autopilot[1], ground_station, service, b"\xfd\x09garbage", autopilot[0]):
        assert model.decide(data, 12.0) == []
    assert model.counts["blackout"] == 5
    assert (model.counts["blackout_first_ms"], model.counts["blackout_last_ms"]) == (5200, 8100)
