"""The message schema between the SITL processes: versioned, binary, fixed layout.

Every message is a 24-byte header followed by a fixed payload (numpy structured dtypes, little
endian). The header carries the simulated time in integer nanoseconds and a sequence number, so
every frame is stamped. :func:`decode` refuses a message of the wrong magic, version, kind or
size, or with a non-finite float where one is required, by raising :class:`MessageError`; the
receiving process counts and logs it (:class:`DropCounter`) and keeps running.

This module is the one definition of the wire format: processes never pack bytes themselves.
"""

from __future__ import annotations

import enum
import logging
import struct
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, cast

import numpy as np

from tricopter_common.layout import N_READING, N_STATE, REF_SIZE

MAGIC = 0x5443  # "TC"
VERSION = 13  # 2: mission fields in STATUS, MISSION_ITEM; 3: kernel loading in STATUS and PLANT_STATUS, LINK_STATUS;
# 4: the fleet exchange (STATES, ACTUATORS: one message per period for a fleet of vehicles);
# 5: ACTUATOR u about each VA's gimbal frame axes, not its spinning frame (docs/model.md 2.8);
# 6: READING, READINGS (flying on sensors); 7: GNSS, barometer, magnetometer in READING (outdoor);
# 8: the feasibility margin and the largest accelerations in STATUS; a body force in SETPOINT;
# 9: FAULT (failure injection), the detected actuator faults in STATUS;
# 10: every setpoint type in SETPOINT (per-axis masks, yaw, yaw rate, body rates, thrust), MANUAL (sticks),
#     TARGET (follow-me), the orbit and the sticks in STATUS;
# 11: the reference's velocity and angular velocity in STATUS;
# 12: BATTERY (the plant's battery reading), the battery in STATUS;
# 13: geofence items in MISSION_ITEM (FENCE_SET lists), the geofence's state in STATUS; REPLY and STATUS
#     texts of up to TEXT_MAX characters; the raw items and the list in MISSION_ITEM, the list ids in STATUS;
#     VIEW (the autopilot's reference and VA references for the view and its recordings)


VIEW_AUX_SIZE = 23  # autopilot/controller.py AUX_SIZE (which asserts it)
TEXT_MAX = 127  # the longest REPLY or STATUS text (PX4's mavlink_log; STATUSTEXT carries it in chunks)


class ParamType(enum.IntEnum):
    REAL = 0
    INTEGER = 1  # MAVLink INT32, sent byte-wise in the float field


class Kind(enum.IntEnum):
    STATE = 1
    ACTUATOR = 2
    SETPOINT = 3
    COMMAND = 4
    REPLY = 5
    STATUS = 6
    PLANT_STATUS = 7
    PARAM = 8
    MISSION_ITEM = 9
    LINK_STATUS = 10
    STATES = 11  # a fleet's states of one period: ``count`` STATE records, vehicles ``vehicle`` ...
    ACTUATORS = 12  # the answer: ``count`` ACTUATOR records, in the same order
    READING = 13  # one vehicle's sensor readings of one period (layout READING)
    READINGS = 14  # a fleet's readings of one period (instead of STATES when flying on sensors)
    EST_STATUS = 15  # the estimator's IMU sample, uncertainty, counters and health (with each estimate)
    EXT_VISION = 16  # an external pose (MAVLink VISION_POSITION_ESTIMATE / ODOMETRY) for the estimator
    FAULT = 17  # a fault for the plant to apply (plant/faults.py), at the header's t_ns (0: at once)
    MANUAL = 18  # the sticks (MAVLink MANUAL_CONTROL), PX4's normalisation
    TARGET = 19  # a target to follow (MAVLink FOLLOW_TARGET), world ENU
    BATTERY = 20  # the plant's battery reading (plant/battery.py): power module and fuel gauge
    VIEW = 21  # what the view shows that no other topic carries: the reference, the VA references, the thrusts


# A batch kind's payload is ``count`` records of its record kind (the header's ``count``; 1 for the
# others): the plant and the autopilot of a fleet exchange one message per period, whatever N.
BATCH_OF = {Kind.STATES: Kind.STATE, Kind.ACTUATORS: Kind.ACTUATOR, Kind.READINGS: Kind.READING}
MAX_BATCH = 1024
NO_COMMAND = 0xFFFFFFFF  # an ACTUATORS record's state_seq when the autopilot has no command for that vehicle


HEADER = np.dtype([("magic", "<u2"), ("version", "u1"), ("kind", "u1"), ("vehicle", "<u2"),
                   ("flags", "<u2"), ("seq", "<u4"), ("count", "<u4"), ("t_ns", "<i8")])
assert HEADER.itemsize == 24


class PlantMode(enum.IntEnum):
    LOCKSTEP = 0
    FREE_RUN = 1  # lockstep lost: time runs on, rotors stopped
    PACED = 2
    ACTUATOR_TIMEOUT = 3  # paced and no command within the timeout: rotors stopped
    BOOTING = 4  # loading (or compiling) its kernels; time has not started


class Kernels(enum.IntFlag):
    """Which of the autopilot's JIT kernel sets are loaded (STATUS ``kernels``)."""

    HOLD = 1  # what answers states on the ground: the vehicle can arm
    FLIGHT = 2  # pose control and the reference planner: the vehicle can take off
    COMPILING = 4  # some are being compiled (a first start), not just loaded from the JIT cache


class EstFlags(enum.IntFlag):
    """EST_STATUS ``flags``: the estimator's health."""

    INITIALISED = 1  # the filter runs (from the first aiding sample; there is no estimate before)
    AIDED = 2  # an aiding sample was fused within COM_EKF_TO (simulated time): position and velocity hold
    REJECTING = 4  # the last aiding sample was rejected by the gate (EST_STATUS ``in_a_row`` of them)
    SIM_VISION = 8  # the plant's simulated vision reaches the estimator (EKF_EV_SRC 0 or 2)
    MAVLINK_VISION = 16  # external vision from MAVLink reaches the estimator (EKF_EV_SRC 1 or 2)
    GNSS = 32  # a GNSS fix has come (outdoor): ``gnss_*`` hold the last one
    RTK = 64  # the receiver is an RTK one (GPS_RAW_INT's fix type)
    MAG = 128  # a magnetometer sample has come: ``mag_b_gauss``
    BARO = 256  # a barometer sample has come: ``baro_h_m``


class EvSource(enum.IntEnum):
    """EXT_VISION ``source``: the MAVLink message it came from."""

    VISION_POSITION_ESTIMATE = 1
    ODOMETRY = 2


class SetpointMask(enum.IntFlag):
    """What a SETPOINT sets (docs/mavlink.md "Offboard"). The translation part, from
    SET_POSITION_TARGET_*: per group of axes (x and y together, as PX4 asks; z apart), a position
    ``x_w``, a velocity ``v_w``, an acceleration ``a_w`` (with a position: feed-forward; a velocity
    with an acceleration: feed-forward), a heading ``yaw_rad`` or a yaw rate ``yaw_rate_rad_s``
    (about world up). The attitude part, from SET_ATTITUDE_TARGET: an attitude ``q_wb`` or body
    rates ``w_b``, with a body force ``f_b`` (FORCE: the thrust_body extension) or a collective
    thrust ``f_b[2]`` (THRUST: along body up). Forces are fractions of the rotors' largest total
    force, 3 b_F MOT_W_MAX^2."""

    POS_XY = 1
    POS_Z = 2
    VEL_XY = 4
    VEL_Z = 8
    ACC_XY = 16
    ACC_Z = 32
    YAW = 64
    YAW_RATE = 128
    ATTITUDE = 256
    BODY_RATES = 512
    FORCE = 1024  # f_b, body FLU: the position loop off (docs/mavlink.md "Force + attitude")
    THRUST = 2048  # f_b[2]: collective thrust along body up, flown when no translation is fresh
    POSITION = POS_XY | POS_Z
    VELOCITY = VEL_XY | VEL_Z
    ACCELERATION = ACC_XY | ACC_Z
    TRANSLATION = POSITION | VELOCITY | ACCELERATION | YAW | YAW_RATE
    ROTATION = ATTITUDE | BODY_RATES | FORCE | THRUST


class Command(enum.IntEnum):
    """Commands on the command topic; params p[0..6] as noted."""

    ARM = 1  # p0: 1 force (skip the pre-arm checks)
    DISARM = 2  # p0: 1 force (also in the air)
    TAKEOFF = 3  # p0: height above home [m] (<= 0: the TKO_HEIGHT parameter)
    LAND = 4
    SET_MODE = 5  # p0: FlightMode
    PARAM_SET = 6  # name, p0: value
    PARAM_GET = 7  # name
    PARAM_LIST = 8
    RETURN = 9  # return to home, then land
    REPOSITION = 10  # p0..p2: position x, y, z (world, NaN: keep), p3: yaw about E3 (NaN: keep)
    MISSION_SET = 11  # p0: mission id, p1: item count: replace the mission by the staged items (0: clear)
    MISSION_CURRENT = 12  # p0: the item to fly next
    MISSION_START = 13  # p0: first item (NaN: the current one), p1: last item (NaN: all); MISSION mode
    # p0: plant.faults.FaultKind (-1: a failure the bridge cannot map, refused), p1: instance, p2:
    # value, p3: how many consecutive instances (1 if NaN); gated by SYS_FAILURE_EN
    INJECT_FAILURE = 14
    # p0: radius [m] (> 0 clockwise seen from above, < 0 counter-clockwise; NaN: keep), p1: speed [m/s]
    # (NaN: keep), p2: OrbitYaw (NaN: keep), p4..p6: centre x, y, z (world; NaN: keep / here); ORBIT mode
    ORBIT = 15
    # p0: speed type (MAVLink SPEED_TYPE), p1: speed [m/s] (<= 0: the default): the cruise speed of the auto modes
    CHANGE_SPEED = 16
    CALIBRATE = 17  # p0: CalKind (0: cancel the one running)
    RALLY_SET = 18  # p0: list id, p1: count: replace the rally points by the staged RALLY items (0: clear)
    FENCE_SET = 19  # p0: list id, p1: count: replace the geofence's areas by the staged FENCE_* items (0: clear)
    LIST_GET = 20  # p0: ListKind (NaN: every list): the autopilot publishes the list's items on topics.LISTS


class ListKind(enum.IntEnum):
    """The lists the autopilot keeps (MISSION_ITEM ``list_kind``; MAVLink's MAV_MISSION_TYPE values)."""

    MISSION = 0
    FENCE = 1
    RALLY = 2


class CalKind(enum.IntEnum):
    """What a CALIBRATE command asks (the bridge maps MAV_CMD_PREFLIGHT_CALIBRATION onto these)."""

    CANCEL = 0  # every parameter 0: end the one running
    GYRO = 1  # param1 = 1
    LEVEL = 2  # param5 = 2: the level horizon (SENS_BOARD_X_OFF, SENS_BOARD_Y_OFF)


class MissionAction(enum.IntEnum):
    """What a mission item does (the bridge maps MAVLink's MAV_CMD_NAV_* / DO_* onto these)."""

    WAYPOINT = 1  # fly to x_w (NaN components: keep), heading yaw (NaN: keep), hold hold_s
    TAKEOFF = 2  # climb to x_w[2] (from the ground: take off) at the current x, y
    LAND = 3  # fly to x_w[0:2] (NaN: here), then land and disarm
    RETURN = 4  # return home and land (ends the mission)
    SPEED = 5  # speed_m_s for the items after this one (NaN: no change; <= 0: the default REF_V_MAX)
    RALLY = 6  # a rally point at x_w (a RALLY_SET list, not a mission's item): where RETURN may go
    # a FENCE_SET list's items (autopilot/geofence.py): a polygon is ``vertices`` consecutive vertex items
    # (x_w[0:2] each), a circle one item (centre x_w[0:2], radius_m); ``group``: the inclusion group
    FENCE_POLYGON_INCLUSION = 7
    FENCE_POLYGON_EXCLUSION = 8
    FENCE_CIRCLE_INCLUSION = 9
    FENCE_CIRCLE_EXCLUSION = 10
    FENCE_RETURN = 11  # a breach's return point (stored; this vehicle's breach actions do not use it)


class MissionState(enum.IntEnum):
    """Same values as MAVLink's MISSION_STATE."""

    UNKNOWN = 0
    NO_MISSION = 1
    NOT_STARTED = 2
    ACTIVE = 3
    PAUSED = 4
    COMPLETE = 5


class Severity(enum.IntEnum):
    """How much a status text matters; same values as MAVLink's MAV_SEVERITY."""

    EMERGENCY = 0
    ALERT = 1
    CRITICAL = 2
    ERROR = 3
    WARNING = 4
    NOTICE = 5
    INFO = 6
    DEBUG = 7


class Result(enum.IntEnum):
    """Same values as MAVLink's MAV_RESULT."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4
    IN_PROGRESS = 5


class FlightMode(enum.IntEnum):
    IDLE = 0  # on the ground: disarmed or armed idle
    TAKEOFF = 1
    HOLD = 2
    OFFBOARD = 3
    LAND = 4
    RETURN = 5
    MISSION = 6
    TRAJECTORY = 7  # a scripted reference (the paper scenario)
    POSCTL = 8  # the sticks: velocity in the heading frame, climb rate, yaw rate; holds when centred
    ALTCTL = 9  # the sticks: horizontal acceleration (a tilt's), climb rate, yaw rate; holds the height
    ORBIT = 10  # circle a centre (MAV_CMD_DO_ORBIT)
    FOLLOW = 11  # follow a target (FOLLOW_TARGET), PX4's follow-target


class OrbitYaw(enum.IntEnum):
    """Same values as MAVLink's ORBIT_YAW_BEHAVIOUR (MAV_CMD_DO_ORBIT param3)."""

    HOLD_FRONT_TO_CIRCLE_CENTER = 0
    HOLD_INITIAL_HEADING = 1
    UNCONTROLLED = 2
    HOLD_FRONT_TANGENT_TO_CIRCLE = 3
    RC_CONTROLLED = 4
    UNCHANGED = 5  # MC_ORBIT_YAW_MOD's when not orbiting, else the current one


class SticksState(enum.IntEnum):
    """STATUS ``sticks``: the manual control input."""

    NONE = 0  # never heard (or COM_RC_IN_MODE 4: disabled)
    PRESENT = 1  # fresh (within COM_RC_LOSS_T)
    LOST = 2  # heard, then quiet for COM_RC_LOSS_T


class BatteryWarning(enum.IntEnum):
    """PX4's battery_status warning (BAT_LOW_THR, BAT_CRIT_THR, BAT_EMERGEN_THR); only rises in flight."""

    NONE = 0
    LOW = 1
    CRITICAL = 2
    EMERGENCY = 3


class LandedState(enum.IntEnum):
    """Same values as MAVLink's MAV_LANDED_STATE."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


# STATUS ``failsafe``'s bit of the actuator failsafe (autopilot/failsafe.py Failsafe.ACTUATOR):
# the bridge tells it from the others, as only the motor outputs are unhealthy then
ACTUATOR_FAILSAFE = 16
BATTERY_FAILSAFE = 64  # STATUS failsafe bit: the battery critical or emergency (autopilot/failsafe.py)
GEOFENCE_FAILSAFE = 128  # STATUS failsafe bit: the geofence breached in flight (autopilot/failsafe.py)

PAYLOADS: dict[Kind, np.dtype] = {
    Kind.STATE: np.dtype([("y", "<f8", (N_STATE,)), ("u_applied", "<f8", (9,)), ("wind_w", "<f8", (3,)),
                          ("plant_mode", "u1"), ("pad", "u1", (7,))]),
    # u: per VA, the torques about its gimbal frame's axes (docs/model.md 2.8); u_applied alike
    Kind.ACTUATOR: np.dtype([("u", "<f8", (9,)), ("state_seq", "<u4"), ("armed", "u1"), ("pad", "u1", (3,))]),
    Kind.READING: np.dtype([("r", "<f8", (N_READING,)), ("plant_mode", "u1"), ("pad", "u1", (7,))]),
    # f_b: body FLU, a fraction of the rotors' largest total force 3 b_F MOT_W_MAX^2 (each in [-1, 1])
    # SetpointMask says which fields are set (the others are 0): world ENU, body FLU, yaw about E3
    Kind.SETPOINT: np.dtype([("x_w", "<f8", (3,)), ("q_wb", "<f8", (4,)), ("v_w", "<f8", (3,)),
                             ("a_w", "<f8", (3,)), ("f_b", "<f8", (3,)), ("w_b", "<f8", (3,)), ("yaw_rad", "<f8"),
                             ("yaw_rate_rad_s", "<f8"), ("mask", "<u4"), ("source", "u1"), ("pad", "u1", (3,))]),
    # the sticks, normalised as PX4's manual_control_setpoint: pitch (x, forward +), roll (y, right +),
    # yaw (r, right +) in [-1, 1], throttle in [-1, 1] (MANUAL_CONTROL z 0..1000, 500 centred); aux1..6 in
    # [-1, 1] where ``extensions`` (MANUAL_CONTROL enabled_extensions >> 2) has their bit; link: the
    # bridge link it came on (0 GCS, 1 API), sender: its MAVLink system id
    Kind.MANUAL: np.dtype([("pitch", "<f8"), ("roll", "<f8"), ("throttle", "<f8"), ("yaw", "<f8"),
                           ("aux", "<f8", (6,)), ("buttons", "<u4"), ("extensions", "u1"), ("link", "u1"),
                           ("sender", "u1"), ("pad", "u1")]),
    # a target to follow (FOLLOW_TARGET): its position (world ENU) and velocity (NaN-free; vel_valid 0 if
    # the sender gave none)
    Kind.TARGET: np.dtype([("pos_w", "<f8", (3,)), ("vel_w", "<f8", (3,)), ("vel_valid", "u1"), ("pad", "u1", (7,))]),
    # the battery's reading: voltage [V] and current [A] (with the ADC's noise), the charge consumed
    # [mAh] and the remaining fraction [0, 1] (the gauge's coulomb count), the pack's cells in series
    # and capacity [mAh]
    # the autopilot at one state's simulated time (the header's t_ns), 50 Hz: the reference sample r
    # (REF layout, NaN without one), the controller's aux (autopilot/controller.py AUX_*: each VA's desired
    # force f_i,d and axis q_i,d in I_b, its rotor speed reference, Psi, |e_x|; zeros when it held on the
    # ground), the torques commanded u (9), flew: 1 if the controller flew this period
    Kind.VIEW: np.dtype([("r", "<f8", (REF_SIZE,)), ("aux", "<f8", (VIEW_AUX_SIZE,)), ("u", "<f8", (9,)),
                         ("flew", "u1"), ("pad", "u1", (7,))]),
    Kind.BATTERY: np.dtype([("voltage_v", "<f8"), ("current_a", "<f8"), ("consumed_mah", "<f8"),
                            ("remaining", "<f8"), ("capacity_mah", "<f8"), ("cells", "u1"), ("pad", "u1", (7,))]),
    Kind.COMMAND: np.dtype([("request_id", "<u4"), ("command", "<u2"), ("pad", "u1", (2,)),
                            ("params", "<f8", (7,)), ("name", "S16")]),
    Kind.REPLY: np.dtype([("request_id", "<u4"), ("command", "<u2"), ("result", "u1"), ("pad", "u1"),
                          ("value", "<f8"), ("text", f"S{TEXT_MAX + 1}")]),
    Kind.STATUS: np.dtype([("mode", "u1"), ("armed", "u1"), ("landed", "u1"), ("failsafe", "u1"),
                           ("errors", "<u4"), ("x_ref", "<f8", (3,)), ("q_ref", "<f8", (4,)),
                           ("loop_p50_us", "<f8"), ("loop_p99_us", "<f8"), ("loop_max_us", "<f8"),
                           ("state_age_s", "<f8"),
                           # at the reference's attitude and acceleration (autopilot/feasibility.py), NaN
                           # without one: 1 - max |F_i| / F_max, and the largest acceleration up, down,
                           # +x, -x, +y, -y (world ENU) [m/s^2]
                           ("margin", "<f8"), ("a_max_w", "<f8", (6,)),
                           ("dropped", "<u4"), ("rejected_setpoints", "<u4"),
                           ("mission_id", "<u4"), ("fence_id", "<u4"), ("rally_id", "<u4"),
                           ("mission_count", "<u2"), ("mission_seq", "<i2"),
                           ("mission_reached", "<i2"), ("mission_reached_n", "<u2"), ("mission_state", "u1"),
                           # kernels: Kernels flags, kernels_done of kernels_total JIT kernels loaded (or
                           # compiled) so far; severity: the Severity of text
                           ("kernels", "u1"), ("severity", "u1"), ("kernels_done", "<u2"), ("kernels_total", "<u2"),
                           # the detected actuator faults (autopilot/fault_detect.py ActuatorFault bits)
                           ("act_faults", "u1"),
                           # sticks: SticksState; orbit_yaw: OrbitYaw; in ORBIT: the centre (world ENU), the
                           # radius (> 0 clockwise) and the speed (NaN otherwise)
                           ("sticks", "u1"), ("orbit_yaw", "u1"), ("pad2", "u1", (5,)),
                           ("orbit_c_w", "<f8", (3,)), ("orbit_r_m", "<f8"), ("orbit_v_m_s", "<f8"),
                           # the reference's velocity (world ENU) [m/s] and angular velocity (desired body
                           # FLU) [rad/s], NaN without one (the flight log's setpoints)
                           ("v_ref", "<f8", (3,)), ("w_ref", "<f8", (3,)),
                           # the battery as the autopilot sees it (autopilot/battery.py), NaN without a
                           # reading: voltage [V], current [A], consumed [mAh], remaining [0, 1], time
                           # remaining [s] (NaN: not yet known); bat_warn: BatteryWarning, bat_cells: 0
                           # without a reading
                           ("bat_v", "<f8"), ("bat_a", "<f8"), ("bat_mah", "<f8"), ("bat_rem", "<f8"),
                           ("bat_time_s", "<f8"), ("bat_warn", "u1"), ("bat_cells", "u1"),
                           # the geofence (autopilot/geofence.py): fence_on 1 when one is defined and checked;
                           # MAVLink FENCE_STATUS's fields: breached now (0/1), the breaches so far, the
                           # last one's FENCE_BREACH, and when it began [simulated ms]
                           ("fence_on", "u1"), ("fence_breached", "u1"), ("fence_count", "<u2"),
                           ("fence_type", "u1"), ("pad3", "u1"), ("fence_t_ms", "<u4"), ("pad4", "u1", (4,)),
                           ("text", f"S{TEXT_MAX + 1}")]),
    Kind.PLANT_STATUS: np.dtype([("mode", "u1"), ("pad", "u1", (3,)), ("dropped", "<u4"),
                                 ("timeouts", "<u4"), ("kernels_done", "<u2"), ("kernels_total", "<u2"),
                                 ("speed", "<f8"), ("rtf", "<f8"), ("text", "S64")]),
    Kind.PARAM: np.dtype([("index", "<u2"), ("count", "<u2"), ("ptype", "u1"), ("pad", "u1", (3,)), ("value", "<f8"),
                          ("min", "<f8"), ("max", "<f8"), ("name", "S16")]),
    # one item of a mission being uploaded; staged by (mission_id, seq) until a MISSION_SET command
    Kind.MISSION_ITEM: np.dtype([("mission_id", "<u4"), ("seq", "<u2"), ("count", "<u2"), ("action", "u1"),
                                 ("autocontinue", "u1"), ("group", "u1"), ("vertices", "<u2"), ("pad", "u1", (3,)),
                                 ("x_w", "<f8", (3,)), ("yaw_rad", "<f8"), ("hold_s", "<f8"), ("accept_m", "<f8"),
                                 ("speed_m_s", "<f8"), ("radius_m", "<f8"),
                                 # which list (ListKind), and the item as the ground station sent it (MAVLink's
                                 # MISSION_ITEM_INT fields): kept, persisted and sent back as they are, for its
                                 # download (the autopilot owns the lists; it reads none of these)
                                 ("list_kind", "u1"), ("mav_frame", "u1"), ("mav_cmd", "<u2"),
                                 ("mav_autocontinue", "u1"), ("pad2", "u1", (3,)), ("mav_x", "<i4"), ("mav_y", "<i4"),
                                 ("mav_z", "<f4"), ("mav_params", "<f4", (4,))]),
    # the bridge's MAVLink links, for the autopilot's data-link failsafe and the launcher; the header's
    # t_ns is the bridge's simulated time when it was made
    Kind.LINK_STATUS: np.dtype([("ready", "u1"), ("gcs_heard", "u1"), ("pad", "u1", (2,)), ("peers", "<u2"),
                                ("peers_dropped", "<u2"), ("errors_comm", "<u4"), ("pad2", "u1", (4,)),
                                ("gcs_hb_age_s", "<f8")]),
    # with each estimate (50 Hz, flying on sensors): the period's IMU sample (body FLU), the filter's
    # 1-sigma (world ENU position and velocity, attitude error about the body FLU axes), its counters,
    # the chi-square of the last aiding innovation and its ratio to the gate (> 1: rejected), the
    # simulated time since an aiding sample was last fused (or the filter (re)started), EstFlags
    Kind.EST_STATUS: np.dtype([("gyro_b", "<f8", (3,)), ("accel_b", "<f8", (3,)), ("pos_sigma_w", "<f8", (3,)),
                               ("vel_sigma_w", "<f8", (3,)), ("att_sigma_b", "<f8", (3,)), ("last_chi2", "<f8"),
                               ("test_ratio", "<f8"), ("aid_age_s", "<f8"),
                               # the outdoor sensors' last readings (0 until flags say so): the GNSS
                               # fix (world ENU, its epoch, the receiver's 1 sigma), the field (body
                               # FLU), the barometer's height
                               ("gnss_pos_w", "<f8", (3,)), ("gnss_vel_w", "<f8", (3,)), ("gnss_t_s", "<f8"),
                               ("gnss_h_sigma_m", "<f8"), ("gnss_v_sigma_m", "<f8"), ("mag_b_gauss", "<f8", (3,)),
                               ("baro_h_m", "<f8"), ("fused", "<u4"), ("rejected", "<u4"),
                               ("in_a_row", "<u4"), ("resets", "<u4"), ("flags", "<u2"), ("pad", "u1", (6,))]),
    # an external pose for the estimator; the header's t_ns is its capture time (the vehicle's
    # simulated time); pos_w world ENU [m], q_wb (w, x, y, z) body FLU -> world; the 1-sigma NaN
    # where the sender gave none (the estimator's default then); source: EvSource
    Kind.EXT_VISION: np.dtype([("pos_w", "<f8", (3,)), ("q_wb", "<f8", (4,)), ("pos_sigma_m", "<f8"),
                               ("att_sigma_rad", "<f8"), ("source", "u1"), ("pad", "u1", (7,))]),
    # a fault (tricopter_common/faults.py): kind FaultKind, instance, value and value2 (NaN: the kind's default)
    Kind.FAULT: np.dtype([("kind", "u1"), ("instance", "u1"), ("pad", "u1", (6,)), ("value", "<f8"),
                          ("value2", "<f8")]),
}
# Kinds whose every float must be finite (the hot path and the setpoints). Their float fields
# come first and are contiguous, so one vectorised check covers them.
FINITE_REQUIRED = {Kind.STATE, Kind.ACTUATOR, Kind.SETPOINT, Kind.READING, Kind.EST_STATUS, Kind.MANUAL, Kind.TARGET,
                   Kind.BATTERY}
SIZES = {k: HEADER.itemsize + d.itemsize for k, d in PAYLOADS.items()}
# (names and fields: structured dtypes have them)
_N_FLOATS = {k: sum(int(np.prod(PAYLOADS[k][n].shape or (1,))) for n in cast("tuple[str, ...]", PAYLOADS[k].names)
                    if PAYLOADS[k][n].base.kind == "f") for k in FINITE_REQUIRED}
for _k in FINITE_REQUIRED:  # the layout promise above
    _names = cast("tuple[str, ...]", PAYLOADS[_k].names)
    assert cast("MappingProxyType[str, tuple]", PAYLOADS[_k].fields)[_names[0]][1] == 0
    assert all(PAYLOADS[_k][n].base.kind == "f" for n in _names[:len(
        [n for n in _names if PAYLOADS[_k][n].base.kind == "f"])])
_HDR = struct.Struct("<HBBHHIIq")


class MessageError(ValueError):
    """A received message is refused; ``reason`` is a short stable key for counting."""

    def __init__(self, reason: str, detail: str = "") -> None:
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason


@dataclass
class Header:
    kind: Kind
    vehicle: int  # a batch kind: the first vehicle's id
    seq: int
    t_ns: int
    flags: int = 0
    count: int = 1  # records in a batch kind's payload


def new(kind: Kind) -> np.ndarray:
    """A zeroed payload record of the kind (fill its fields, then :func:`encode`)."""
    return np.zeros((), dtype=PAYLOADS[kind])


def setpoint(mask: int, **fields: Any) -> np.ndarray:
    """A SETPOINT record with ``mask`` (SetpointMask) and the given fields (the rest 0, q_wb identity)."""
    rec = new(Kind.SETPOINT)
    rec["q_wb"] = (1.0, 0.0, 0.0, 0.0)
    for name, value in fields.items():
        rec[name] = value
    rec["mask"] = int(mask)
    return rec


def encode(kind: Kind, payload: np.ndarray | dict[str, Any] | None, *, seq: int, t_ns: int,
           vehicle: int = 0, flags: int = 0) -> bytes:
    """Header + payload bytes. ``payload`` is a record from :func:`new` or a dict of fields (a
    batch kind: see :class:`BatchEncoder`)."""
    h = np.zeros((), dtype=HEADER)
    h["magic"], h["version"], h["kind"], h["vehicle"] = MAGIC, VERSION, int(kind), vehicle
    h["flags"], h["seq"], h["t_ns"], h["count"] = flags, seq & 0xFFFFFFFF, t_ns, 1
    if payload is None or isinstance(payload, dict):
        rec = new(kind)
        for k, v in (payload or {}).items():
            rec[k] = v.encode()[:rec[k].dtype.itemsize] if isinstance(v, str) else v
    else:
        rec = payload
    return h.tobytes() + rec.tobytes()


class FastEncoder:
    """Preallocated buffer for the 1 kHz kinds: only seq, t_ns and the leading floats change.

    ``pack(seq, t_ns, *blocks)`` writes the float blocks back to back from the payload's start
    (the FINITE_REQUIRED layout) and returns the bytes; other fields keep their set() values.
    """

    def __init__(self, kind: Kind, vehicle: int = 0) -> None:
        self.kind = kind
        self.buf = bytearray(encode(kind, None, seq=0, t_ns=0, vehicle=vehicle))
        self.floats = np.frombuffer(self.buf, dtype="<f8", count=_N_FLOATS[kind], offset=HEADER.itemsize)
        self.rec = np.frombuffer(self.buf, dtype=PAYLOADS[kind], count=1, offset=HEADER.itemsize)

    def set(self, field_name: str, value: Any) -> None:
        self.rec[field_name] = value

    def pack(self, seq: int, t_ns: int, *blocks: np.ndarray) -> bytes:
        struct.pack_into("<I", self.buf, 8, seq & 0xFFFFFFFF)
        struct.pack_into("<q", self.buf, 16, t_ns)
        o = 0
        for b in blocks:
            n = len(b)
            self.floats[o:o + n] = b
            o += n
        return bytes(self.buf)


def decode_header(buf: bytes | bytearray | memoryview, expect: Kind | None = None) -> Header:
    """Check magic, version, kind and size; raises MessageError(reason)."""
    n = len(buf)
    if n < HEADER.itemsize:
        raise MessageError("truncated", f"{n} bytes < header {HEADER.itemsize}")
    magic, version, kind_i, vehicle, flags, seq, count, t_ns = _HDR.unpack_from(buf, 0)
    if magic != MAGIC:
        raise MessageError("bad_magic", f"0x{magic:04x}")
    if version != VERSION:
        raise MessageError("bad_version", f"version {version}, expected {VERSION}")
    try:
        kind = Kind(kind_i)
    except ValueError:
        raise MessageError("unknown_kind", f"kind {kind_i}") from None
    if expect is not None and kind != expect:
        raise MessageError("wrong_kind", f"{kind.name} on a {expect.name} topic")
    if kind in BATCH_OF:
        if not 1 <= count <= MAX_BATCH:
            raise MessageError("bad_count", f"{kind.name} of {count} records")
        size = HEADER.itemsize + count * PAYLOADS[BATCH_OF[kind]].itemsize
    else:
        size = SIZES[kind]
    if n != size:
        raise MessageError("bad_size", f"{kind.name} of {n} bytes, expected {size}")
    return Header(kind, vehicle, seq, t_ns, flags, count)


def floats(buf: bytes | bytearray | memoryview, kind: Kind) -> np.ndarray:
    """The checked-finite leading float block of a FINITE_REQUIRED message (a read-only view)."""
    f = np.frombuffer(buf, dtype="<f8", count=_N_FLOATS[kind], offset=HEADER.itemsize)
    if not np.isfinite(f).all():
        raise MessageError("non_finite", f"{kind.name}: {int(np.count_nonzero(~np.isfinite(f)))} values")
    return f


def decode(buf: bytes | bytearray | memoryview, expect: Kind | None = None) -> tuple[Header, np.ndarray]:
    """Parse and check a message; raises MessageError(reason) on anything malformed."""
    h = decode_header(buf, expect)
    if h.kind in FINITE_REQUIRED:
        floats(buf, h.kind)
    return h, np.frombuffer(buf, dtype=PAYLOADS[h.kind], count=1, offset=HEADER.itemsize)[0]


def decode_batch(buf: bytes | bytearray | memoryview, expect: Kind) -> tuple[Header, np.ndarray, np.ndarray]:
    """Parse a batch message: (header, its records (a read-only structured array, one per vehicle),
    which records are valid). A record with a non-finite float is invalid but the others are not:
    one vehicle's bad state never holds up the fleet. Raises MessageError for a bad header or size."""
    h = decode_header(buf, expect)
    rec_kind = BATCH_OF[expect]
    recs = np.frombuffer(buf, dtype=PAYLOADS[rec_kind], count=h.count, offset=HEADER.itemsize)
    f = np.ndarray((h.count, _N_FLOATS[rec_kind]), dtype="<f8", buffer=buf, offset=HEADER.itemsize,
                   strides=(PAYLOADS[rec_kind].itemsize, 8))
    return h, recs, cast(np.ndarray, np.isfinite(f).all(axis=1))  # 2-d f: an array


class BatchDecoder:
    """Preallocated decoding of the batch messages of one fleet (``kind``, vehicles ``first`` ...
    ``first + count - 1``), for the 1 kHz exchange: :meth:`decode` copies a message into its own
    buffer and checks it in place, so a period allocates nothing. ``rec`` (one row per vehicle),
    its field views (``field(name)``) and ``ok`` (the records whose floats are all finite) then
    hold that message until the next call.

    It refuses exactly what :func:`decode_batch` refuses, with the same reasons, and a message of
    another fleet (``wrong_fleet``); the fast path only compares the header's fixed bytes and
    falls back to :func:`decode_header` to say what is wrong."""

    def __init__(self, kind: Kind, first: int, count: int) -> None:
        if not 1 <= count <= MAX_BATCH:
            raise ValueError(f"a batch of {count} records (1 to {MAX_BATCH})")
        self.kind, self.first, self.count = kind, first, count
        rec_dtype = PAYLOADS[BATCH_OF[kind]]
        self.size = HEADER.itemsize + count * rec_dtype.itemsize
        self.buf = bytearray(self.size)
        self._mv = memoryview(self.buf)
        self.rec = np.frombuffer(self.buf, dtype=rec_dtype, count=count, offset=HEADER.itemsize)
        nf = _N_FLOATS[BATCH_OF[kind]]
        self._floats = np.ndarray((count, nf), dtype="<f8", buffer=self.buf, offset=HEADER.itemsize,
                                  strides=(rec_dtype.itemsize, 8))
        # np.isfinite into a preallocated mask (it raises no floating-point flags, unlike arithmetic
        # on an inf), compared as bytes with the all-finite mask: ~1 us per message; per-row only
        # when something is not finite
        self._finite = np.ones((count, nf), dtype=bool)
        self._all_finite = self._finite.tobytes()
        self.ok = np.ones(count, dtype=bool)
        self.all_ok = True  # every record of the last message is
        # magic, version, kind, vehicle (bytes 0-6) and count (12-16) are the same in every message
        fixed = _HDR.pack(MAGIC, VERSION, int(kind), first, 0, 0, count, 0)
        self._fixed_id, self._fixed_count = fixed[0:6], fixed[12:16]
        self._seq_t = struct.Struct("<I4xq")  # seq and t_ns, from byte 8

    def field(self, name: str) -> np.ndarray:
        """A view of one field of ``rec`` (made once; it follows every decode)."""
        return self.rec[name]

    def decode(self, buf: bytes | bytearray | memoryview) -> tuple[int, int]:
        """(seq, t_ns) of a message of this fleet, copied into ``rec`` with ``ok`` set; raises
        MessageError (and keeps the previous message) for anything malformed or another fleet's."""
        if len(buf) != self.size or buf[0:6] != self._fixed_id or buf[12:16] != self._fixed_count:
            h = decode_header(buf, self.kind)  # raises for what decode_batch refuses
            raise MessageError("wrong_fleet", f"vehicles {h.vehicle}+{h.count}, expected {self.first}+{self.count}")
        self._mv[:] = buf
        np.isfinite(self._floats, out=self._finite)
        was = self.all_ok
        self.all_ok = self._finite.tobytes() == self._all_finite
        if not self.all_ok:
            np.all(self._finite, axis=1, out=self.ok)
        elif not was:
            self.ok.fill(True)
        return self._seq_t.unpack_from(self.buf, 8)


class BatchEncoder:
    """Preallocated buffer of a batch message for ``count`` vehicles from ``first``: write the
    records in place (``rec``: a structured array, one row per vehicle), then :meth:`pack`."""

    def __init__(self, kind: Kind, first: int, count: int) -> None:
        if not 1 <= count <= MAX_BATCH:
            raise ValueError(f"a batch of {count} records (1 to {MAX_BATCH})")
        rec_dtype = PAYLOADS[BATCH_OF[kind]]
        h = np.zeros((), dtype=HEADER)
        h["magic"], h["version"], h["kind"], h["vehicle"], h["count"] = MAGIC, VERSION, int(kind), first, count
        self.buf = bytearray(h.tobytes() + bytes(count * rec_dtype.itemsize))
        self.rec = np.frombuffer(self.buf, dtype=rec_dtype, count=count, offset=HEADER.itemsize)

    def pack(self, seq: int, t_ns: int) -> bytes:
        struct.pack_into("<I", self.buf, 8, seq & 0xFFFFFFFF)
        struct.pack_into("<q", self.buf, 16, t_ns)
        return bytes(self.buf)


def text(field_value: Any) -> str:
    """A fixed-size bytes field as str."""
    return bytes(field_value).split(b"\0", 1)[0].decode("utf-8", "replace")


@dataclass
class DropCounter:
    """Counts refused messages per reason and logs the first of each reason once."""

    log: logging.Logger | logging.LoggerAdapter  # it only calls log.warning
    counts: dict[str, int] = field(default_factory=dict)

    def drop(self, topic: str, err: MessageError) -> None:
        key = f"{topic}:{err.reason}"
        c = self.counts.get(key, 0)
        self.counts[key] = c + 1
        if c == 0:
            self.log.warning("dropped a message on %s: %s (further drops of this kind are counted only)",
                             topic, err)

    @property
    def total(self) -> int:
        return sum(self.counts.values())
