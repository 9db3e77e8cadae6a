"""Failsafes at --speed 10: GCS heartbeat loss (bridge) and offboard setpoint loss (autopilot).

Both timers run on simulated time, so the failsafe fires its timeout after the last message in
simulated time whatever the speed-up. The simulated time is what the bridge stamps in
ATTITUDE.time_boot_ms. Each test also checks the run was well faster than real time: at 1x
wall-clock and simulated timers would agree and the test could not tell them apart.
Vehicle ids 100-103.
"""

from __future__ import annotations

import math
import struct
import time

from pymavlink.dialects.v20 import development as mavlink

from gcs_bridge.px4_modes import custom_mode
from tests.mavlink_client import DevClient, sitl  # noqa: F401  (the fixture)
from tricopter_common.messages import FlightMode

A = mavlink


def seen(c: DevClient, mtype: str, cond) -> bool:
    """Is a matching message in what was already received? (pops it)"""
    for i, m in enumerate(c.backlog):
        if m.get_type() == mtype and cond(m):
            c.backlog.pop(i)
            return True
    return False


class SimClock:
    """The latest simulated time [s] seen in the vehicle's ATTITUDE stream, and the wall time then."""

    def __init__(self, c: DevClient) -> None:
        self.c = c
        self.t_sim = math.nan
        self.wall0 = time.monotonic()
        self.sim0 = math.nan

    def poll(self, timeout: float = 0.05) -> float:
        """Read what has arrived (waiting up to timeout for an ATTITUDE); the latest simulated time."""
        a = self.c.recv("ATTITUDE", timeout)
        for _ in range(1000):
            if a is None:
                break
            self.t_sim = a.time_boot_ms * 1e-3
            if math.isnan(self.sim0):
                self.sim0, self.wall0 = self.t_sim, time.monotonic()
            a = self.c.recv("ATTITUDE", 0.001)
        return self.t_sim

    def ratio(self) -> float:
        return (self.t_sim - self.sim0) / max(time.monotonic() - self.wall0, 1e-9)


def set_param(c: DevClient, target: int, name: str, value: float, is_int: bool = False) -> None:
    v = struct.unpack("<f", struct.pack("<i", int(value)))[0] if is_int else value
    c.send(c.mav.param_set_encode(target, 1, name.encode(), v, A.MAV_PARAM_TYPE_INT32 if is_int else A.MAV_PARAM_TYPE_REAL32))
    pv = c.recv("PARAM_VALUE", 5, cond=lambda m: m.param_id == name and m.param_value == v)
    assert pv is not None, f"{name} not set"


def wait_mode(c: DevClient, clock: SimClock, mode: FlightMode, wall_s: float, every=None) -> float | None:
    """Poll until a HEARTBEAT shows `mode` (calling every() meanwhile); the simulated time then."""
    deadline = time.monotonic() + wall_s
    for _ in range(100000):
        if every is not None:
            every()
        clock.poll(0.02)
        if seen(c, "HEARTBEAT", lambda m: m.custom_mode == custom_mode(mode)):
            return clock.t_sim
        if time.monotonic() > deadline:
            return None
    return None


class GcsHeartbeat:
    """A ground station's HEARTBEAT every 0.1 s of wall time (well under the timeouts at any speed
    here); call() sends one when due and remembers the simulated time of the last one."""

    def __init__(self, c: DevClient, clock: SimClock) -> None:
        self.c, self.clock, self.wall, self.sim = c, clock, 0.0, math.nan

    def __call__(self) -> None:
        if time.monotonic() - self.wall > 0.1:
            self.c.send(self.c.mav.heartbeat_encode(A.MAV_TYPE_GCS, A.MAV_AUTOPILOT_INVALID, 0, 0, A.MAV_STATE_ACTIVE))
            self.wall, self.sim = time.monotonic(), self.clock.t_sim


def check_failsafe(c: DevClient, clock: SimClock, t_fs: float | None, t_last: float, timeout_s: float,
                   text: str, log: str, what: str) -> None:
    """The failsafe fired (t_fs) its timeout after the last message (t_last), in simulated time, said
    so in a STATUSTEXT, and the run was fast enough for that to tell simulated from wall timers."""
    assert t_fs is not None, log
    dt = t_fs - t_last
    assert timeout_s - 0.1 <= dt <= timeout_s + 0.6, dt
    assert c.recv("STATUSTEXT", 5, cond=lambda m: text in m.text) is not None
    assert clock.ratio() > 1.5, f"simulation ran at {clock.ratio():.2f}x: cannot tell simulated from wall timers"
    print(f"{what}: failsafe {dt:.3f} s (simulated) after the last message; timeout {timeout_s} s; "
          f"simulation at {clock.ratio():.2f}x real time")


def take_off(c: DevClient, target: int, clock: SimClock, every) -> None:
    assert c.command(target, A.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == A.MAV_RESULT_ACCEPTED
    ack = c.command(target, A.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, 488.0 + 1.5)
    assert ack.result == A.MAV_RESULT_ACCEPTED
    assert wait_mode(c, clock, FlightMode.HOLD, 60, every) is not None


def test_gcs_heartbeat_loss_returns_after_the_timeout_in_simulated_time(sitl):
    vid, target, timeout_s = 100, 101, 4.0
    _, ps, c = sitl(vid, speed="10", gcs_port=24650)  # c: a ground station on the GCS link
    clock = SimClock(c)
    beat = GcsHeartbeat(c, clock)
    beat()
    set_param(c, target, "COM_DL_LOSS_T", timeout_s)
    take_off(c, target, clock, beat)
    # with heartbeats: no failsafe for three timeouts of simulated time
    t_end = clock.poll() + 3 * timeout_s
    for _ in range(100000):
        beat()
        assert not seen(c, "HEARTBEAT", lambda m: m.custom_mode == custom_mode(FlightMode.RETURN))
        if clock.poll(0.02) >= t_end:
            break
    # silence: RETURN (COM_DL_ACT default 2) after the timeout, measured in simulated time
    t_fs = wait_mode(c, clock, FlightMode.RETURN, 30)
    check_failsafe(c, clock, t_fs, beat.sim, timeout_s, "GCS link lost", ps[2].log()[-2000:], "GCS loss")


def test_offboard_loss_lands_after_the_timeout_in_simulated_time(sitl):
    vid, target, timeout_s = 101, 102, 1.5
    _, ps, c = sitl(vid, speed="10", gcs_port=24651)
    clock = SimClock(c)
    beat = GcsHeartbeat(c, clock)
    last = {"sim": math.nan, "t": -1.0}

    def stream():  # a position setpoint every 0.1 s of simulated time (10 Hz), plus the heartbeat
        beat()
        if clock.t_sim - last["t"] >= 0.1:
            c.send(c.mav.set_position_target_local_ned_encode(0, target, 1, A.MAV_FRAME_LOCAL_NED, 0b0000_1111_1111_1000,
                                                              0.5, 0.0, -1.65, 0, 0, 0, 0, 0, 0, 0, 0))
            last["t"] = last["sim"] = clock.t_sim

    beat()
    set_param(c, target, "COM_OF_LOSS_T", timeout_s)
    set_param(c, target, "COM_OBL_ACT", 1, is_int=True)  # land
    take_off(c, target, clock, beat)
    t_on = clock.poll() + 1.5
    for _ in range(100000):  # >= 1 s of stream before offboard (the PX4 contract)
        stream()
        if clock.poll(0.01) >= t_on:
            break
    assert c.command(target, A.MAV_CMD_DO_SET_MODE, 1, 6, 0).result == A.MAV_RESULT_ACCEPTED
    assert wait_mode(c, clock, FlightMode.OFFBOARD, 10, stream) is not None
    t_end = clock.poll() + 3 * timeout_s
    for _ in range(100000):  # streaming: stays in offboard
        stream()
        assert not seen(c, "HEARTBEAT", lambda m: m.custom_mode == custom_mode(FlightMode.LAND))
        if clock.poll(0.01) >= t_end:
            break
    t_fs = wait_mode(c, clock, FlightMode.LAND, 30, beat)  # setpoints stop; heartbeats go on
    check_failsafe(c, clock, t_fs, last["sim"], timeout_s, "offboard lost", ps[0].log()[-2000:], "offboard loss")
