"""Per-link message rates: ArduPilot's default streams, SET_MESSAGE_INTERVAL and REQUEST_DATA_STREAM.

ArduPilot keeps rates per channel, so a ground station at 1 Hz and a companion at 20 Hz on
another link do not disturb each other. Defaults are the ~1 Hz measured on a genuine ArduRover
SITL (tests/fixtures/ardupilot-rover-4.7.json): every stream at 1 Hz, TIMESYNC every 10 s; the
stream groups are those of ``libraries/GCS_MAVLink/GCS_MAVLink_Parameters.cpp``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from rover_iba.mavlink.dialect import mavlink

M = mavlink
HEARTBEAT = M.MAVLINK_MSG_ID_HEARTBEAT
# the groups of libraries/GCS_MAVLink/GCS_MAVLink_Parameters.cpp, with the messages this SITL has
STREAM_GROUPS: dict[int, tuple[int, ...]] = {
    M.MAV_DATA_STREAM_RAW_SENSORS: (M.MAVLINK_MSG_ID_RAW_IMU, M.MAVLINK_MSG_ID_SCALED_IMU2,
                                    M.MAVLINK_MSG_ID_SCALED_IMU3, M.MAVLINK_MSG_ID_SCALED_PRESSURE,
                                    M.MAVLINK_MSG_ID_SCALED_PRESSURE2),
    M.MAV_DATA_STREAM_EXTENDED_STATUS: (M.MAVLINK_MSG_ID_SYS_STATUS, M.MAVLINK_MSG_ID_POWER_STATUS,
                                        M.MAVLINK_MSG_ID_MEMINFO, M.MAVLINK_MSG_ID_MISSION_CURRENT,
                                        M.MAVLINK_MSG_ID_GPS_RAW_INT, M.MAVLINK_MSG_ID_NAV_CONTROLLER_OUTPUT),
    M.MAV_DATA_STREAM_POSITION: (M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED),
    M.MAV_DATA_STREAM_RAW_CONTROLLER: (M.MAVLINK_MSG_ID_RC_CHANNELS_SCALED,),
    M.MAV_DATA_STREAM_RC_CHANNELS: (M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW, M.MAVLINK_MSG_ID_RC_CHANNELS),
    M.MAV_DATA_STREAM_EXTRA1: (M.MAVLINK_MSG_ID_ATTITUDE, M.MAVLINK_MSG_ID_SIMSTATE, M.MAVLINK_MSG_ID_AHRS2),
    M.MAV_DATA_STREAM_EXTRA2: (M.MAVLINK_MSG_ID_VFR_HUD,),
    M.MAV_DATA_STREAM_EXTRA3: (M.MAVLINK_MSG_ID_AHRS, M.MAVLINK_MSG_ID_SYSTEM_TIME, M.MAVLINK_MSG_ID_DISTANCE_SENSOR,
                               M.MAVLINK_MSG_ID_BATTERY_STATUS, M.MAVLINK_MSG_ID_EKF_STATUS_REPORT,
                               M.MAVLINK_MSG_ID_VIBRATION),
}
DEFAULT_INTERVAL_S: dict[int, float] = {HEARTBEAT: 1.0, M.MAVLINK_MSG_ID_TIMESYNC: 10.0}
for _ids in STREAM_GROUPS.values():
    for _id in _ids:
        DEFAULT_INTERVAL_S[_id] = 1.0
# Sent only on request or when they change (REQUEST_MESSAGE / SET_MESSAGE_INTERVAL).
ON_REQUEST = (M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, M.MAVLINK_MSG_ID_HOME_POSITION, M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
              M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED)
STREAMABLE = frozenset(DEFAULT_INTERVAL_S) | frozenset(ON_REQUEST)
MIN_INTERVAL_S = 0.002  # ArduPilot cannot stream faster than its loop; 500 Hz is a generous cap


@dataclass
class StreamSchedule:
    """Intervals and next due times of one link."""

    interval_s: dict[int, float] = field(default_factory=lambda: dict(DEFAULT_INTERVAL_S))
    next_t: dict[int, float] = field(default_factory=dict)

    def set_interval(self, msg_id: int, interval_us: float) -> bool:
        """SET_MESSAGE_INTERVAL semantics: -1 off, 0 default, >0 microseconds."""
        if msg_id not in STREAMABLE:
            return False
        if interval_us < 0:
            self.interval_s[msg_id] = 0.0
        elif interval_us == 0:
            self.interval_s[msg_id] = DEFAULT_INTERVAL_S.get(msg_id, 0.0)
        else:
            self.interval_s[msg_id] = max(interval_us * 1e-6, MIN_INTERVAL_S)
        self.next_t.pop(msg_id, None)
        return True

    def interval_us(self, msg_id: int) -> int:
        """GET_MESSAGE_INTERVAL: -1 when off."""
        s = self.interval_s.get(msg_id, 0.0)
        return round(s * 1e6) if s > 0 else -1

    def request_data_stream(self, stream_id: int, rate_hz: int, start: bool) -> None:
        groups = list(STREAM_GROUPS) if stream_id == M.MAV_DATA_STREAM_ALL else [stream_id]
        for g in groups:
            for msg_id in STREAM_GROUPS.get(g, ()):
                self.interval_s[msg_id] = 1.0 / rate_hz if start and rate_hz > 0 else 0.0
                self.next_t.pop(msg_id, None)

    def due(self, now_s: float) -> list[int]:
        out = []
        for msg_id, interval in self.interval_s.items():
            if interval <= 0:
                continue
            t = self.next_t.get(msg_id)
            if t is None or now_s + 1e-9 >= t:
                out.append(msg_id)
                # keep the phase; skip missed slots rather than bursting to catch up
                nxt = (t if t is not None else now_s) + interval
                self.next_t[msg_id] = nxt if nxt > now_s else now_s + interval
        return out
