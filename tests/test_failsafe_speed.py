"""Failsafes on simulated time: GCS heartbeat loss and offboard setpoint loss (both decided by the
autopilot; the bridge reports the GCS link's health).

Both timers run on simulated time, so the failsafe fires its timeout after the last message in
simulated time whatever the speed. The simulated time is what the bridge stamps in
ATTITUDE.time_boot_ms. The SITL runs *slower* than real time (--speed 0.3), which every machine
can do: a timer on wall time would fire after the timeout in wall time, 0.3 of it in simulated
time, so each test checks both the simulated delay (the timeout) and the wall delay (over twice
the timeout). Vehicle ids 100-103.
"""

from __future__ import annotations

import math
import struct
import time

from pymavlink.dialects.v20 import development as mavlink

from gcs_bridge.px4_modes import custom_mode
from tests.mavlink_client import DevClient, SimClock, sitl  # noqa: F401  (the fixture)
from tricopter_common.messages import FlightMode

A = mavlink
POS_ONLY = 0b0000_1111_1111_1000


def seen(c: DevClient, mtype: str, cond):
    """The first matching message in what was already received (popped), or None."""
    for i, m in enumerate(c.backlog):
        if m.get_type() == mtype and cond(m):
            return c.backlog.pop(i)
    return None


def set_param(c: DevClient, target: int, name: str, value: float, is_int: bool = False) -> None:
    v = struct.unpack("<f", struct.pack("<i", int(value)))[0] if is_int else value
    ptype = A.MAV_PARAM_TYPE_INT32 if is_int else A.MAV_PARAM_TYPE_REAL32
    c.send(c.mav.param_set_encode(target, 1, name.encode(), v, ptype))
    pv = c.recv("PARAM_VALUE", 5, cond=lambda m: m.param_id == name and m.param_value == v)
    assert pv is not None, f"{name} not set"


def wait_mode(c: DevClient, clock: SimClock, mode: FlightMode, wall_s: float, every=None) -> tuple[float, float]:
    """Poll until a HEARTBEAT shows `mode` (calling every() meanwhile): the simulated time the vehicle
    sent it (its arrival stamp: not when this test read it, which a backlog in its socket delays) and
    the wall time it was read (NaN, NaN if it did not come within wall_s)."""
    deadline = time.monotonic() + wall_s
    for _ in range(100000):
        if every is not None:
            every()
        clock.poll(0.02)
        hb = seen(c, "HEARTBEAT", lambda m: m.custom_mode == custom_mode(mode))
        if hb is not None:
            return (hb.sim_ms * 1e-3 if hb.sim_ms is not None else clock.t_sim), time.monotonic()
        if time.monotonic() > deadline:
            break
    return math.nan, math.nan


def run_for(c: DevClient, clock: SimClock, sim_s: float, every, wall_s: float,
            never: FlightMode | None = None) -> None:
    """Call every() while sim_s of simulated time pass (bounded by wall_s of wall time); no
    HEARTBEAT may show the mode ``never`` meanwhile."""
    t_end = clock.poll() + sim_s
    deadline = time.monotonic() + wall_s
    for _ in range(100000):
        every()
        assert never is None or seen(c, "HEARTBEAT", lambda m: m.custom_mode == custom_mode(never)) is None, never
        if clock.poll(0.02) >= t_end:
            return
        assert time.monotonic() < deadline, f"simulated time stalled at {clock.t_sim:.2f} s"


class GcsHeartbeat:
    """A ground station's HEARTBEAT every 0.1 s of wall time (well under the timeouts at any speed
    here); call() sends one when due and remembers the simulated and wall time of the last one."""

    def __init__(self, c: DevClient, clock: SimClock) -> None:
        self.c, self.clock, self.wall, self.sim = c, clock, 0.0, math.nan

    def __call__(self) -> None:
        if time.monotonic() - self.wall > 0.1:
            self.c.send(self.c.mav.heartbeat_encode(A.MAV_TYPE_GCS, A.MAV_AUTOPILOT_INVALID, 0, 0, A.MAV_STATE_ACTIVE))
            self.wall, self.sim = time.monotonic(), self.clock.t_sim


def check_failsafe(c: DevClient, clock: SimClock, at: tuple[float, float], last: tuple[float, float],
                   timeout_s: float, text: str, log: str, what: str) -> None:
    """The failsafe fired (at: simulated, wall time) its timeout after the last message (last), in
    simulated time, said so in a STATUSTEXT, and its wall delay is unlike a wall-clock timer's."""
    assert math.isfinite(at[0]), log
    dt_sim, dt_wall = at[0] - last[0], at[1] - last[1]
    assert timeout_s - 0.1 <= dt_sim <= timeout_s + 0.6, (dt_sim, dt_wall)
    assert dt_wall > 2.0 * timeout_s, (dt_sim, dt_wall)  # at --speed 0.3: ~3.3 x the timeout in wall time
    assert c.recv("STATUSTEXT", 10, cond=lambda m: text in m.text) is not None
    print(f"{what}: failsafe {dt_sim:.3f} s (simulated), {dt_wall:.2f} s (wall) after the last message; "
          f"timeout {timeout_s} s; simulation at {clock.ratio():.2f}x real time")


def take_off(c: DevClient, target: int, clock: SimClock, every) -> None:
    assert c.command(target, A.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == A.MAV_RESULT_ACCEPTED
    ack = c.command(target, A.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, 488.0 + 1.0, timeout=30)
    assert ack.result == A.MAV_RESULT_ACCEPTED
    assert math.isfinite(wait_mode(c, clock, FlightMode.HOLD, 120, every)[0])


def test_gcs_heartbeat_loss_returns_after_the_timeout_in_simulated_time(sitl):
    vid, target, timeout_s = 100, 101, 2.0
    _, ps, c = sitl(vid, speed="0.3", gcs_port=24650)  # c: a ground station on the GCS link
    clock = SimClock(c)
    beat = GcsHeartbeat(c, clock)
    beat()
    set_param(c, target, "COM_DL_LOSS_T", timeout_s)
    take_off(c, target, clock, beat)
    # with heartbeats: no failsafe for two timeouts of simulated time
    run_for(c, clock, 2 * timeout_s, beat, 120, never=FlightMode.RETURN)
    # silence: RETURN (COM_DL_ACT default 2) after the timeout, measured in simulated time
    at = wait_mode(c, clock, FlightMode.RETURN, 60)
    check_failsafe(c, clock, at, (beat.sim, beat.wall), timeout_s, "GCS link lost", ps[0].log()[-2000:], "GCS loss")


def test_offboard_loss_lands_after_the_timeout_in_simulated_time(sitl):
    vid, target, timeout_s = 101, 102, 1.5
    _, ps, c = sitl(vid, speed="0.3", gcs_port=24651)
    clock = SimClock(c)
    beat = GcsHeartbeat(c, clock)
    last = {"sim": math.nan, "wall": math.nan, "t": -1.0}

    def stream():  # a position setpoint every 0.1 s of simulated time (10 Hz), plus the heartbeat
        beat()
        if clock.t_sim - last["t"] >= 0.1:
            c.send(c.mav.set_position_target_local_ned_encode(0, target, 1, A.MAV_FRAME_LOCAL_NED, POS_ONLY,
                                                              0.5, 0.0, -1.15, 0, 0, 0, 0, 0, 0, 0, 0))
            last["t"] = last["sim"] = clock.t_sim
            last["wall"] = time.monotonic()

    beat()
    set_param(c, target, "COM_OF_LOSS_T", timeout_s)
    set_param(c, target, "COM_OBL_RC_ACT", 4, is_int=True)  # land
    take_off(c, target, clock, beat)
    run_for(c, clock, 1.5, stream, 60)  # a stream before offboard
    assert c.command(target, A.MAV_CMD_DO_SET_MODE, 1, 6, 0, timeout=10).result == A.MAV_RESULT_ACCEPTED
    assert math.isfinite(wait_mode(c, clock, FlightMode.OFFBOARD, 30, stream)[0])
    run_for(c, clock, 2 * timeout_s, stream, 120, never=FlightMode.LAND)  # streaming: stays in offboard
    at = wait_mode(c, clock, FlightMode.LAND, 60, beat)  # setpoints stop; heartbeats go on
    check_failsafe(c, clock, at, (last["sim"], last["wall"]), timeout_s, "offboard lost", ps[0].log()[-2000:],
                   "offboard loss")
