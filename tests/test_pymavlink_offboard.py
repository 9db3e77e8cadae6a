"""MAVSDK's examples' flows made with raw pymavlink against the real processes (the bridge's API link),
PX4's offboard contract as a script without MAVSDK meets it: what was sent is a message of the common
dialect, what the vehicle did is read back on simulated time (SimClock).

1. From the ground: arm, ONE velocity setpoint, DO_SET_MODE OFFBOARD at once; idling on the ground
   while zeros stream; a climb; BODY_NED velocity with a yaw rate; SET_POSITION_TARGET_GLOBAL_INT;
   the stream stopped (brake, then the loss failsafe: HOLD); two refusals (a setpoint whose x and y
   are not alike, OFFBOARD without a setpoint within COM_OF_LOSS_T); DO_ORBIT; land.
2. Attitude + thrust from the ground (SET_ATTITUDE_TARGET); HOLD; the sticks (MANUAL_CONTROL) in
   POSCTL, refused without them; FOLLOW_TARGET; land.

Two SITL starts, vehicle id 112, --speed 1, setpoints paced on simulated time.
"""

from __future__ import annotations

import math
import statistics
import time
from collections.abc import Callable

import pytest
from pymavlink.dialects.v20 import development as mavlink

from gcs_bridge.px4_modes import custom_mode
from tests.mavlink_client import DevClient, SimClock, sitl  # noqa: F401  (the fixture)
from tricopter_common.messages import FlightMode
from tricopter_common.params import sitl_vehicle

pytestmark = pytest.mark.slow
A = mavlink
VID = 112
SYSID = VID + 1
SPEED = "1"
# beside the process tests (tests/conftest.py): the GCS link sends to a port of its own, not to 14550
GCS_LINK = ["--gcs-port", "24712"]
V = sitl_vehicle()
HOVER = V.m_total * V.g / (3 * V.b_F * 170.0 ** 2)  # a level hover's collective thrust, of full thrust (~0.39)
COM_OF_LOSS_T = 1.0  # the default
Z_REST = -0.15  # LOCAL_POSITION_NED z of the body origin landed [m]
SP_PERIOD = 0.1  # setpoints and sticks at 10 Hz of simulated time
TARGET_PERIOD = 0.5  # FOLLOW_TARGET at 2 Hz

# POSITION_TARGET_TYPEMASK: a set bit ignores the field
_P = {n: getattr(A, f"POSITION_TARGET_TYPEMASK_{n}_IGNORE") for n in
      ("X", "Y", "Z", "VX", "VY", "VZ", "AX", "AY", "AZ", "YAW", "YAW_RATE")}
POS_IGNORED = _P["X"] | _P["Y"] | _P["Z"]
VEL_IGNORED = _P["VX"] | _P["VY"] | _P["VZ"]
ACC_IGNORED = _P["AX"] | _P["AY"] | _P["AZ"]
VEL_YAW = POS_IGNORED | ACC_IGNORED | _P["YAW_RATE"]  # velocity + yaw
VEL_YAW_RATE = POS_IGNORED | ACC_IGNORED | _P["YAW"]  # velocity + yaw rate
POS_ONLY = VEL_IGNORED | ACC_IGNORED | _P["YAW"] | _P["YAW_RATE"]
Y_NOT_X = _P["X"] | VEL_IGNORED | ACC_IGNORED | _P["YAW"] | _P["YAW_RATE"]  # y and z set, x ignored
assert (VEL_YAW, VEL_YAW_RATE, POS_ONLY) == (2503, 1479, 3576)
# ATTITUDE_TARGET_TYPEMASK: the body rates ignored, the attitude and the thrust used
ATT_THRUST = (A.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE | A.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
              | A.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE)
assert ATT_THRUST == 7
Q_LEVEL_EAST = (math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4))  # FRD in NED: level, yaw 90 deg (east)

# the flat-earth map at home (WGS-84 radii), to write and read latitudes and longitudes
_E2 = (1.0 / 298.257223563) * (2.0 - 1.0 / 298.257223563)


def metres_per_deg(lat_deg: float) -> tuple[float, float]:
    s = math.sin(math.radians(lat_deg))
    w = math.sqrt(1.0 - _E2 * s * s)
    return (math.radians(1.0) * 6378137.0 * (1.0 - _E2) / w ** 3,
            math.radians(1.0) * 6378137.0 / w * math.cos(math.radians(lat_deg)))


class Flight:
    """One vehicle seen through its API link: everything received, by simulated time; the streams a
    script keeps up (setpoints, sticks, a target), each paced on simulated time."""

    def __init__(self, c: DevClient) -> None:
        self.c, self.clock = c, SimClock(c)
        self.last: dict[str, object] = {}
        self.texts: list[tuple[float, str]] = []
        self.heartbeats: list[tuple[float, object]] = []
        self.positions: list = []  # LOCAL_POSITION_NED
        self.orbits: list = []  # ORBIT_EXECUTION_STATUS
        self.landed: list[tuple[float, int]] = []  # EXTENDED_SYS_STATE.landed_state
        self.streams: dict[str, tuple[float, Callable[[], object]]] = {}
        self.sent_at: dict[str, float] = {}  # each stream's last message [s simulated]
        # the test's own pacing slips (a stalled test process): (stream, when, gap) over 0.3 s simulated
        self.late: list[tuple[str, float, float]] = []
        self.acks: list = []  # COMMAND_ACKs since the last command (see command())

    # --- receiving ---------------------------------------------------------------------------
    def pump(self, timeout: float = 0.02) -> float:
        t = self.clock.poll(timeout)
        for m in self.c.backlog:
            if m.get_srcSystem() != SYSID:
                continue
            kind = m.get_type()
            self.last[kind] = m
            # when the vehicle sent it (its arrival stamp), not when this test read it: a backlog read
            # at once is stamped with the newest time otherwise
            ts = m.sim_ms * 1e-3 if m.sim_ms is not None else t
            if kind == "STATUSTEXT":
                self.texts.append((ts, m.text))
            elif kind == "HEARTBEAT":
                self.heartbeats.append((ts, m))
            elif kind == "LOCAL_POSITION_NED":
                self.positions.append(m)
            elif kind == "ORBIT_EXECUTION_STATUS":
                self.orbits.append(m)
            elif kind == "EXTENDED_SYS_STATE":
                self.landed.append((ts, m.landed_state))
            elif kind == "COMMAND_ACK":
                self.acks.append(m)
        self.c.backlog.clear()
        for name, (period, make) in list(self.streams.items()):
            last = self.sent_at.get(name, -math.inf)
            if not t - last < period:
                self.c.send(make())
                self.sent_at[name] = t
                if t - last > 0.3:
                    self.late.append((name, round(last, 2), round(t - last, 2)))
        return t

    def run(self, sim_s: float, until: Callable[[], bool] | None = None, wall_s: float | None = None) -> float:
        """Pump while sim_s of simulated time pass, or until until() holds: the simulated time then
        (NaN if until never held). Bounded in wall time (default 30 s + 4x sim_s)."""
        t_end = self.pump() + sim_s
        deadline = time.monotonic() + (wall_s if wall_s is not None else 30.0 + 4.0 * sim_s)
        for _ in range(1_000_000):
            t = self.pump()
            if until is not None and until():
                return t
            if t >= t_end:
                return math.nan if until is not None else t
            assert time.monotonic() < deadline, f"simulated time stalled at {t:.2f} s (wanted {t_end:.2f})"
        return math.nan

    def stream(self, name: str, make: Callable[[], object] | None, period: float = SP_PERIOD,
               now: bool = True) -> None:
        """Keep sending make() every period of simulated time (None: stop); now: the first one at once."""
        if make is None:
            self.streams.pop(name, None)
            return
        self.streams[name] = (period, make)
        if now:
            self.c.send(make())
        self.sent_at[name] = self.clock.t_sim

    def command(self, cmd: int, *p: float, wall_s: float = 10.0):
        """COMMAND_LONG, and its final COMMAND_ACK (IN_PROGRESS ones skipped, each restarting the wait),
        pumping meanwhile: the streams go on while a client waits for an answer, as MAVSDK's (its
        setpoints come from a thread of their own)."""
        self.acks.clear()
        self.c.send(self.c.mav.command_long_encode(SYSID, 1, cmd, 0, *(list(p) + [0.0] * (7 - len(p)))))
        deadline = time.monotonic() + wall_s
        for _ in range(100_000):  # bounded; the deadline ends it first
            self.pump()
            for ack in self.acks:
                if ack.command == cmd and ack.result != A.MAV_RESULT_IN_PROGRESS:
                    return ack
                if ack.command == cmd:
                    deadline = time.monotonic() + wall_s
            self.acks.clear()
            assert time.monotonic() < deadline, f"no COMMAND_ACK for {cmd}"
        raise AssertionError(f"no COMMAND_ACK for {cmd}")

    def set_mode(self, main: int, sub: int = 0):
        return self.command(A.MAV_CMD_DO_SET_MODE, A.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub)

    # --- what it reports ----------------------------------------------------------------------
    def mode(self) -> int:
        return self.heartbeats[-1][1].custom_mode if self.heartbeats else -1

    def armed(self) -> bool:
        return bool(self.heartbeats and self.heartbeats[-1][1].base_mode & A.MAV_MODE_FLAG_SAFETY_ARMED)

    def pos(self):
        return self.last["LOCAL_POSITION_NED"]

    def speed(self) -> float:
        p = self.pos()
        return math.hypot(p.vx, p.vy, p.vz)

    def position_at(self, t: float):
        """The LOCAL_POSITION_NED received nearest simulated time t."""
        return min(self.positions, key=lambda q: abs(q.time_boot_ms * 1e-3 - t))

    def yaw(self) -> float:
        return self.clock.attitudes[-1].yaw

    def text_since(self, t: float, needle: str) -> list[str]:
        return [s for ts, s in self.texts if ts >= t - 0.05 and needle in s]

    def in_mode(self, mode: FlightMode, wall_s: float = 20.0) -> float:
        """Pump until a HEARTBEAT shows mode: the simulated time then (NaN if not within 10 s of it)."""
        return self.run(10.0, until=lambda: self.mode() == custom_mode(mode), wall_s=wall_s)

    def home(self) -> tuple[float, float]:
        if "HOME_POSITION" not in self.last:
            assert self.c.command(SYSID, A.MAV_CMD_REQUEST_MESSAGE, A.MAVLINK_MSG_ID_HOME_POSITION) is not None
            self.run(3.0, until=lambda: "HOME_POSITION" in self.last)
        h = self.last["HOME_POSITION"]
        return h.latitude * 1e-7, h.longitude * 1e-7

    def to_global(self, north: float, east: float) -> tuple[int, int]:
        lat0, lon0 = self.home()
        m_lat, m_lon = metres_per_deg(lat0)
        return round((lat0 + north / m_lat) * 1e7), round((lon0 + east / m_lon) * 1e7)

    def to_local(self, lat_e7: int, lon_e7: int) -> tuple[float, float]:
        lat0, lon0 = self.home()
        m_lat, m_lon = metres_per_deg(lat0)
        return (lat_e7 * 1e-7 - lat0) * m_lat, (lon_e7 * 1e-7 - lon0) * m_lon

    def land(self) -> float:
        assert self.command(A.MAV_CMD_NAV_LAND).result == A.MAV_RESULT_ACCEPTED
        t = self.run(60.0, until=lambda: not self.armed(), wall_s=150.0)
        assert math.isfinite(t), ("still armed after 60 s of simulated time", self.texts[-8:])
        return t

    # --- the messages ----------------------------------------------------------------------------
    def local_ned(self, mask: int, frame: int = A.MAV_FRAME_LOCAL_NED, pos=(0.0, 0.0, 0.0), vel=(0.0, 0.0, 0.0),
                  yaw: float = 0.0, yaw_rate: float = 0.0):
        return self.c.mav.set_position_target_local_ned_encode(0, SYSID, 1, frame, mask, *pos, *vel, 0, 0, 0, yaw,
                                                               yaw_rate)

    def attitude(self, q, thrust: float):
        return self.c.mav.set_attitude_target_encode(0, SYSID, 1, ATT_THRUST, q, 0, 0, 0, thrust)

    def sticks(self, x: int = 0, y: int = 0, z: int = 500, r: int = 0):
        return self.c.mav.manual_control_encode(SYSID, x, y, z, r, 0)


def offboard_at_once(f: Flight, first) -> None:
    """MAVSDK's offboard.start() right after its first set_*: the setpoint, streamed from then on (MAVSDK's
    set_* starts its 20 Hz stream), and DO_SET_MODE(1, 6, 0) at once (ACCEPTED, as PX4's: the setpoint is
    younger than COM_OF_LOSS_T)."""
    f.stream("sp", lambda: first)
    ack = f.set_mode(6)
    if ack.result != A.MAV_RESULT_ACCEPTED:
        f.run(0.5)  # for the STATUSTEXT that says why
    assert ack.result == A.MAV_RESULT_ACCEPTED, (ack.result, f.texts[-5:])


def regression_slope(ts: list[float], ys: list[float]) -> float:
    tm, ym = statistics.fmean(ts), statistics.fmean(ys)
    return sum((t - tm) * (y - ym) for t, y in zip(ts, ys, strict=True)) / sum((t - tm) ** 2 for t in ts)


def unwrap(a: list[float]) -> list[float]:
    out = [a[0]]
    for x in a[1:]:
        out.append(out[-1] + math.remainder(x - out[-1], 2 * math.pi))
    return out


def test_offboard_from_the_ground_velocity_body_global_loss_refusals_then_orbit(sitl):
    c, ps = sitl(VID, speed=SPEED, bridge_args=GCS_LINK)
    f = Flight(c)
    f.run(1.0)
    assert f.command(A.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == A.MAV_RESULT_ACCEPTED

    # MAVSDK's offboard_velocity_ned.py: ONE setpoint (zeros), then OFFBOARD at once, armed on the ground
    offboard_at_once(f, f.local_ned(VEL_YAW))
    assert math.isfinite(f.in_mode(FlightMode.OFFBOARD))
    t0 = f.run(2.0)
    idle = [s for t, s in f.landed if t >= t0 - 2.0]
    assert idle and set(idle) == {A.MAV_LANDED_STATE_ON_GROUND}, idle  # idles: zeros do not ask up
    assert f.armed() and abs(f.pos().z - Z_REST) < 0.05 and f.speed() < 0.05, f.pos()

    # up 1 m/s: lifts off and climbs
    up = f.local_ned(VEL_YAW, vel=(0.0, 0.0, -1.0))
    f.stream("sp", lambda: up)
    f.run(4.0)
    p = f.pos()
    print(f"climb: after 4 s at 1 m/s up: z {p.z:.2f} vz {p.vz:.2f}")
    assert p.vz == pytest.approx(-1.0, abs=0.1) and p.z < Z_REST - 2.5, (p, f.texts[-5:], "setpoints late:", f.late)
    assert f.landed[-1][1] == A.MAV_LANDED_STATE_IN_AIR
    assert f.mode() == custom_mode(FlightMode.OFFBOARD)

    # offboard_velocity_body.py: BODY_NED forward 1 m/s turning clockwise at 0.4 rad/s; the velocity
    # turned by the heading
    rate = 0.4
    body = f.local_ned(VEL_YAW_RATE, frame=A.MAV_FRAME_BODY_NED, vel=(1.0, 0.0, 0.0), yaw_rate=rate)
    f.stream("sp", lambda: body)
    # settled on the vehicle's own answer, not a fixed 1.5 s: a stalled test process sends the switch
    # later in simulated time than it reads (its socket's backlog), which a fixed wait counts against
    # the vehicle
    t_switch = f.clock.t_sim
    t_set = f.run(6.0, until=lambda: abs(math.hypot(f.pos().vx, f.pos().vy) - 1.0) < 0.03)
    assert math.isfinite(t_set), (f.pos(), "setpoints late:", f.late)
    print(f"body velocity: 1 m/s within 0.03 after {t_set - t_switch:.2f} s (simulated)")
    f.run(0.5)
    f.clock.attitudes.clear()
    f.late.clear()
    n_pos = len(f.positions)
    f.run(3.0)
    att = list(f.clock.attitudes)
    turn = regression_slope([a.time_boot_ms * 1e-3 for a in att], unwrap([a.yaw for a in att]))
    att_at = {a.time_boot_ms: a.yaw for a in att}
    moving = [p for p in f.positions[n_pos:] if p.time_boot_ms in att_at]
    speeds = [math.hypot(p.vx, p.vy) for p in moving]
    off = [abs(math.remainder(math.atan2(p.vy, p.vx) - att_at[p.time_boot_ms], 2 * math.pi)) for p in moving]
    print(f"body velocity: yaw rate {turn:.3f} rad/s (asked {rate}), speed {min(speeds):.3f}..{max(speeds):.3f}, "
          f"velocity off the heading by at most {math.degrees(max(off)):.1f} deg, vz {f.pos().vz:.3f}")
    assert turn == pytest.approx(rate, abs=0.05), turn
    slow = [(p.time_boot_ms, round(s, 3)) for p, s in zip(moving, speeds, strict=True) if abs(s - 1.0) >= 0.1]
    assert len(moving) > 30 and not slow, (slow, "setpoints late:", f.late)
    assert max(off) < math.radians(20.0), [round(math.degrees(o), 1) for o in off]
    assert abs(f.pos().vz) < 0.1 and f.mode() == custom_mode(FlightMode.OFFBOARD)

    # SET_POSITION_TARGET_GLOBAL_INT (GLOBAL_RELATIVE_ALT_INT) 3 m north of where it is now
    p = f.pos()
    goal = (p.x + 3.0, p.y, p.z)
    lat, lon = f.to_global(goal[0], goal[1])
    glob = f.c.mav.set_position_target_global_int_encode(0, SYSID, 1, A.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, POS_ONLY,
                                                         lat, lon, -goal[2], 0, 0, 0, 0, 0, 0, 0, 0)
    f.stream("sp", lambda: glob)

    def at_goal() -> bool:
        q = f.pos()
        return math.dist((q.x, q.y, q.z), goal) < 0.1 and f.speed() < 0.05

    t2 = f.run(30.0, until=at_goal)
    assert math.isfinite(t2), (f.pos(), goal, f.texts[-5:])

    # the stream stops while moving east at 1 m/s: the vehicle flies on while the last setpoint is
    # fresh (0.5 s), brakes, and COM_OF_LOSS_T after it the loss failsafe holds (no sticks: HOLD)
    east = f.local_ned(VEL_YAW, vel=(0.0, 1.0, 0.0), yaw=f.yaw())
    f.stream("sp", lambda: east)
    f.run(3.0)
    assert f.pos().vy == pytest.approx(1.0, abs=0.1)
    f.stream("sp", None)
    t_last, n_pos = f.sent_at["sp"], len(f.positions)
    hold = custom_mode(FlightMode.HOLD)
    assert math.isfinite(f.run(5.0, until=lambda: f.mode() == hold)), (f.mode(), f.texts[-5:])
    # the HOLD when the vehicle sent it (the heartbeat goes out at the mode change), not when this test read it
    t_hold = next(t for t, hb in f.heartbeats if t >= t_last and hb.custom_mode == hold)
    dt = t_hold - t_last
    after = [(q.time_boot_ms * 1e-3 - t_last, q.vy) for q in f.positions[n_pos:]]
    v_fresh = [vy for t, vy in after if 0.0 < t < 0.4]
    v_at_hold = min((abs(t - dt), vy) for t, vy in after)[1]
    print(f"offboard loss: HOLD {dt:.3f} s (simulated) after the last setpoint; vy {min(v_fresh):.2f} while it was "
          f"fresh, {v_at_hold:.2f} at the HOLD")
    assert COM_OF_LOSS_T - 0.1 <= dt <= COM_OF_LOSS_T + 0.6, dt
    assert min(v_fresh) > 0.9 and v_at_hold < 0.6, after  # flew on while fresh, braking before the failsafe
    assert f.text_since(t_last, "offboard lost"), f.texts[-5:]
    f.run(3.0)
    y_stop = f.pos().y
    y_last = f.position_at(t_last).y
    assert f.speed() < 0.05 and 0.4 < y_stop - y_last < 1.5, (y_stop - y_last, f.pos())
    assert f.mode() == custom_mode(FlightMode.HOLD)

    # refused: a setpoint that sets y but not x, at 10 Hz: told why (at most once a second), never
    # flown, and it does not count as a setpoint (OFFBOARD is refused after COM_OF_LOSS_T of them)
    p = f.pos()
    bad = f.local_ned(Y_NOT_X, pos=(p.x, p.y + 5.0, p.z))
    t_bad, w_bad = f.clock.t_sim, time.monotonic()
    f.stream("sp", lambda: bad)
    f.run(2.0)
    refusals = f.text_since(t_bad, "set x and y alike")
    w_refused = time.monotonic() - w_bad  # the bridge tells at most once a second of wall time
    assert 1 <= len(refusals) <= 1 + w_refused, (refusals, w_refused, f.texts[-5:])
    q = f.pos()
    assert math.dist((q.x, q.y, q.z), (p.x, p.y, p.z)) < 0.05 and f.mode() == custom_mode(FlightMode.HOLD)
    t_ask = f.clock.t_sim
    ack = f.set_mode(6)
    f.run(0.5)
    why = f.text_since(t_ask, "offboard refused")
    print(f"refusals: {refusals[0]!r} x{len(refusals)} in {w_refused:.2f} s (wall); OFFBOARD: result {ack.result}, "
          f"{why}")
    assert ack.result != A.MAV_RESULT_ACCEPTED and why and "COM_OF_LOSS_T" in why[0], (ack, f.texts[-5:])
    assert f.mode() == custom_mode(FlightMode.HOLD)
    f.stream("sp", None)

    # do_orbit: radius 3 m clockwise at 1 m/s around where it is (the centre NaN: here, the height kept)
    p = f.pos()
    centre = (p.x, p.y)
    ack = f.command(A.MAV_CMD_DO_ORBIT, 3.0, 1.0, A.ORBIT_YAW_BEHAVIOUR_HOLD_FRONT_TO_CIRCLE_CENTER, math.nan,
                    math.nan, math.nan, math.nan)
    assert ack.result == A.MAV_RESULT_ACCEPTED, (ack, f.texts[-5:])
    assert math.isfinite(f.in_mode(FlightMode.ORBIT))
    f.run(12.0)
    n_pos = len(f.positions)
    t3 = f.clock.t_sim
    t4 = f.run(6.0)
    ring = f.positions[n_pos:]
    radii = [math.hypot(q.x - centre[0], q.y - centre[1]) for q in ring]
    speeds = [math.hypot(q.vx, q.vy) for q in ring]
    statuses = [o for o in f.orbits if t3 <= o.time_usec * 1e-6 < t4]  # by their own stamps
    rate_hz = len(statuses) / (t4 - t3)
    o = statuses[-1]
    c_n, c_e = f.to_local(o.x, o.y)
    print(f"orbit: radius {min(radii):.2f}..{max(radii):.2f} m, speed {min(speeds):.2f}..{max(speeds):.2f} m/s, "
          f"ORBIT_EXECUTION_STATUS {rate_hz:.2f} Hz (r {o.radius}, centre {c_n - centre[0]:+.2f} N "
          f"{c_e - centre[1]:+.2f} E of the start)")
    assert all(abs(r - 3.0) < 0.3 for r in radii), radii
    assert all(abs(s - 1.0) < 0.15 for s in speeds), speeds
    assert abs(max(q.z for q in ring) - p.z) < 0.2 and abs(min(q.z for q in ring) - p.z) < 0.2
    assert 1.6 <= rate_hz <= 2.4 and o.radius == pytest.approx(3.0) and o.frame == A.MAV_FRAME_GLOBAL
    assert math.hypot(c_n - centre[0], c_e - centre[1]) < 0.2
    # a quarter of the circle, at least, went by clockwise (seen from above: north to east)
    bearings = unwrap([math.atan2(q.y - centre[1], q.x - centre[0]) for q in ring])
    assert bearings[-1] - bearings[0] > 1.5, bearings[-1] - bearings[0]

    f.land()
    assert all(x.alive() for x in ps)


def test_attitude_thrust_from_the_ground_then_sticks_then_follow_target(sitl):
    c, ps = sitl(VID, speed=SPEED, bridge_args=GCS_LINK)
    f = Flight(c)
    f.run(1.0)
    assert f.command(A.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == A.MAV_RESULT_ACCEPTED

    # offboard_attitude.py: thrust 0, OFFBOARD at once: it idles on the ground
    offboard_at_once(f, f.attitude(Q_LEVEL_EAST, 0.0))
    assert math.isfinite(f.in_mode(FlightMode.OFFBOARD))
    t0 = f.run(2.0)
    on_ground = [s for t, s in f.landed if t >= t0 - 2.0]
    assert on_ground and set(on_ground) == {A.MAV_LANDED_STATE_ON_GROUND}, (on_ground, f.texts[-5:])
    assert f.armed() and abs(f.pos().z - Z_REST) < 0.05

    # hover + 0.08: lifts off and climbs
    climb = f.attitude(Q_LEVEL_EAST, HOVER + 0.08)
    f.stream("sp", lambda: climb)
    f.run(1.5)
    p = f.pos()
    print(f"attitude + thrust: hover {HOVER:.3f}; after 1.5 s at {HOVER + 0.08:.3f}: z {p.z:.2f} vz {p.vz:.2f}")
    assert p.vz < -0.5 and p.z < Z_REST - 0.5, (p, f.texts[-5:])
    assert f.landed[-1][1] in (A.MAV_LANDED_STATE_IN_AIR, A.MAV_LANDED_STATE_TAKEOFF)
    assert math.degrees(abs(math.remainder(f.yaw() - math.pi / 2, 2 * math.pi))) < 3.0  # facing east

    # HOLD (MAVSDK's offboard.stop()): it brakes and holds
    assert f.set_mode(4, 3).result == A.MAV_RESULT_ACCEPTED
    f.stream("sp", None)
    assert math.isfinite(f.in_mode(FlightMode.HOLD))
    assert math.isfinite(f.run(15.0, until=lambda: f.speed() < 0.05)), f.pos()

    # manual_control.py: sticks at 10 Hz, then POSCTL
    f.stream("sticks", lambda: f.sticks())
    f.run(1.0)
    assert f.set_mode(3).result == A.MAV_RESULT_ACCEPTED, f.texts[-5:]
    assert math.isfinite(f.in_mode(FlightMode.POSCTL))
    # armed, no sticks for 1 s: POSCTL refused, with the reason
    assert f.set_mode(4, 3).result == A.MAV_RESULT_ACCEPTED
    assert math.isfinite(f.in_mode(FlightMode.HOLD))
    f.stream("sticks", None)
    f.run(1.0)
    t_ask = f.clock.t_sim
    ack = f.set_mode(3)
    f.run(0.5)
    why = f.text_since(t_ask, "position mode refused")
    print(f"POSCTL without sticks: result {ack.result}, {why}")
    assert ack.result != A.MAV_RESULT_ACCEPTED and why and "sticks" in why[0], (ack, f.texts[-5:])
    assert f.mode() == custom_mode(FlightMode.HOLD)
    # the sticks again: POSCTL; full forward: REF_V_MAX (2 m/s) along the heading (east)
    f.stream("sticks", lambda: f.sticks())
    f.run(1.0)
    assert f.set_mode(3).result == A.MAV_RESULT_ACCEPTED
    assert math.isfinite(f.in_mode(FlightMode.POSCTL))
    f.stream("sticks", lambda: f.sticks(x=1000))
    f.run(4.0)
    p, psi = f.pos(), f.yaw()
    along = p.vx * math.cos(psi) + p.vy * math.sin(psi)
    across = -p.vx * math.sin(psi) + p.vy * math.cos(psi)
    print(f"full forward stick: {along:.2f} m/s along the heading ({math.degrees(psi):.1f} deg), {across:.2f} across")
    assert along == pytest.approx(2.0, abs=0.1) and abs(across) < 0.1 and abs(p.vz) < 0.1, p
    # centred: it stops and holds there
    f.stream("sticks", lambda: f.sticks())
    f.run(4.0)
    p = f.pos()
    f.run(2.0)
    q = f.pos()
    assert f.speed() < 0.05 and math.dist((p.x, p.y, p.z), (q.x, q.y, q.z)) < 0.05, (p, q)
    f.stream("sticks", None)

    # follow_me_example.py: a target walking north at 1 m/s from home, FOLLOW_TARGET at 2 Hz, then
    # AUTO.FOLLOW_TARGET: FLW_TGT_DST (8 m) behind it, FLW_TGT_HT (8 m) above home
    lat0, lon0 = f.home()
    m_lat, _ = metres_per_deg(lat0)
    walk = {"t0": f.clock.t_sim}

    def target():
        n = f.clock.t_sim - walk["t0"]
        return f.c.mav.follow_target_encode(int(f.clock.t_sim * 1e3), 1 | 2, round((lat0 + n / m_lat) * 1e7),
                                            round(lon0 * 1e7), 488.0, (1.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                                            (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0)

    f.stream("target", target, period=TARGET_PERIOD)
    f.run(1.0)
    assert f.set_mode(4, 8).result == A.MAV_RESULT_ACCEPTED, f.texts[-5:]
    assert math.isfinite(f.in_mode(FlightMode.FOLLOW))
    f.run(20.0)
    n = f.clock.t_sim - walk["t0"]
    p = f.pos()
    print(f"follow: target {n:.1f} m north; vehicle {p.x:.2f} N {p.y:.2f} E {-p.z:.2f} up, vx {p.vx:.2f}")
    assert p.x == pytest.approx(n - 8.0, abs=1.0) and abs(p.y) < 1.0 and -p.z == pytest.approx(8.0, abs=1.0), (p, n)
    assert p.vx == pytest.approx(1.0, abs=0.2)
    f.stream("target", None)
    f.land()
    assert all(x.alive() for x in ps)
