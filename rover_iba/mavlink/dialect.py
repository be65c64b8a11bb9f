"""The MAVLink dialect rover-iba speaks, and the ArduPilot Rover numbers it relies on.

ArduPilot uses the ``ardupilotmega`` dialect (a superset of ``common``) over MAVLink 2. Mode
numbers are Rover's ``custom_mode`` values (``Rover/mode.h``); type masks are what
``GCS_MAVLINK_Rover::handle_set_position_target_local_ned`` distinguishes.
"""

from __future__ import annotations

import enum
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as _ardupilotmega

MAVMessage = Any  # pymavlink's generated message classes carry no usable static types
mavlink: Any = _ardupilotmega  # constants and message classes: mavlink.MAV_..., mavlink.MAVLink_..._message
mavlink_module: Any = _ardupilotmega

UINT16_MAX = 65535
FORCE_ARM_MAGIC = 21196  # COMPONENT_ARM_DISARM param2: skip the arming checks


class RoverMode(enum.IntEnum):
    MANUAL = 0
    ACRO = 1
    STEERING = 3
    HOLD = 4
    LOITER = 5
    FOLLOW = 6
    SIMPLE = 7
    DOCK = 8
    CIRCLE = 9
    AUTO = 10
    RTL = 11
    SMART_RTL = 12
    GUIDED = 15
    INITIALISING = 16


# SET_POSITION_TARGET_* type_mask groups as ArduPilot tests them (GCS_MAVLink.h): only the
# horizontal bits count, and any set bit in a group means the whole group is ignored.
POS_IGNORE = 0b0000_0000_0011
VEL_IGNORE = 0b0000_0001_1000
ACC_IGNORE = 0b0000_1100_0000
FORCE_SET = 0b0010_0000_0000
YAW_IGNORE = 0b0100_0000_0000
YAW_RATE_IGNORE = 0b1000_0000_0000

TYPE_MASK_VELOCITY = 0x0DC7          # 3527: speed and course from (vx, vy)
TYPE_MASK_VELOCITY_ALT = 0x0DE7      # 3559: the same with vz also marked ignored (bit 5), as some GCSs send
TYPE_MASK_VELOCITY_YAW_RATE = 0x05C7  # 1479: speed (sign of vx) and turn rate
TYPE_MASK_VELOCITY_YAW = 0x09C7      # 2503: speed and heading
TYPE_MASK_POSITION = 0x0DFC          # 3580: drive to (x, y)

LOCAL_FRAMES = (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_OFFSET_NED,
                mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED)
BODY_FRAMES = (mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED)
GLOBAL_FRAMES = (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT,
                 mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                 mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT, mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT)

# EKF_STATUS_REPORT flags
EKF_ATTITUDE = 1
EKF_VELOCITY_HORIZ = 2
EKF_VELOCITY_VERT = 4
EKF_POS_HORIZ_REL = 8
EKF_POS_HORIZ_ABS = 16
EKF_POS_VERT_ABS = 32
EKF_CONST_POS_MODE = 128
EKF_PRED_POS_HORIZ_REL = 256
EKF_PRED_POS_HORIZ_ABS = 512
EKF_UNINITIALIZED = 1024

# DISTANCE_SENSOR ids ArduPilot uses for a 360-degree proximity sensor (AP_Proximity)
PROXIMITY_ID_FIRST = 10
PROXIMITY_SECTORS = 8
PROXIMITY_ID_UP = 19
ORIENTATION_UP = 24
ORIENTATION_DOWN = 25
