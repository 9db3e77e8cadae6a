"""The sticks (MANUAL_CONTROL), follow-me (FOLLOW_TARGET), orbit (DO_ORBIT, ORBIT_EXECUTION_STATUS)
through the bridge core, driven as tests/test_bridge_core.py drives it: real MAVLink frames in, the
real Zenoh messages out, fake clocks."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import development as mavlink

from gcs_bridge import ned, sticks
from tests.test_bridge_core import GCS_DEST, HOME, SYSID, Client, Rig
from tricopter_common import messages as msg
from tricopter_common.messages import Command, FlightMode

A = mavlink
INT16_MAX = 32767
NAN = math.nan


@pytest.fixture
def ready() -> Rig:
    r = Rig()
    r.make_ready()
    return r


def manuals(rig: Rig) -> list:
    return [rec for _, rec in rig.topic("manual", msg.Kind.MANUAL)]


def targets(rig: Rig) -> list:
    return [rec for _, rec in rig.topic("target", msg.Kind.TARGET)]


def send_sticks(c: Client, x: int, y: int, z: int, r: int, target: int = SYSID, **ext) -> None:
    c.send(c.mav.manual_control_encode(target, x, y, z, r, ext.pop("buttons", 0), **ext))


# --- MANUAL_CONTROL ----------------------------------------------------------------------------
@pytest.mark.parametrize("xyzr, expect", [
    ((0, 0, 500, 0), (0.0, 0.0, 0.0, 0.0)),  # centred
    ((1000, 1000, 1000, 1000), (1.0, 1.0, 1.0, 1.0)),
    ((-1000, -1000, 0, -1000), (-1.0, -1.0, -1.0, -1.0)),  # z = 0: throttle -1
    ((500, -250, 750, 100), (0.5, -0.25, 0.5, 0.1)),
    ((INT16_MAX,) * 4, (0.0, 0.0, 0.0, 0.0)),  # INT16_MAX: "invalid axis", not given (PX4: 0)
    ((1001, -1001, -1, 1200), (0.0, 0.0, 0.0, 0.0)),  # out of range: as PX4, not given
    ((0, 0, 1001, 0), (0.0, 0.0, 0.0, 0.0)),
])
def test_sticks_are_normalised_as_px4(ready, xyzr, expect):
    c = Client(ready, "gcs", ("127.0.0.1", 40001))
    send_sticks(c, *xyzr)
    (rec,) = manuals(ready)
    assert (rec["pitch"], rec["roll"], rec["throttle"], rec["yaw"]) == pytest.approx(expect)
    assert list(rec["aux"]) == [0.0] * 6 and rec["extensions"] == 0 and rec["buttons"] == 0


def test_aux_only_with_their_extension_bits_and_buttons(ready):
    c = Client(ready, "gcs", ("127.0.0.1", 40001))
    aux = dict(aux1=1000, aux2=-500, aux3=700, aux4=250, aux5=-1000, aux6=2000)
    send_sticks(c, 0, 0, 500, 0, **aux)  # no extension bit: no aux
    # bits 2, 3, 5, 6, 7: aux1, aux2, aux4, aux5 and aux6 (out of range: not given); bits 0, 1 (the
    # pitch- and roll-only axes) are not aux
    send_sticks(c, 0, 0, 500, 0, buttons=0b101, buttons2=0b11, enabled_extensions=0b1110_1111, **aux)
    none, some = manuals(ready)
    assert list(none["aux"]) == [0.0] * 6 and none["extensions"] == 0
    assert list(some["aux"]) == pytest.approx([1.0, -0.5, 0.0, 0.25, -1.0, 0.0])
    assert some["extensions"] == 0b11011  # aux1, aux2, aux4, aux5
    assert some["buttons"] == 0b101 | 0b11 << 16


def test_link_and_sender_and_every_message_is_published(ready):
    gcs = Client(ready, "gcs", ("127.0.0.1", 40001), sysid=255)
    api = Client(ready, "api", ("127.0.0.1", 40100), sysid=1)
    for i in range(20):  # a 50 Hz stream: each one goes on
        send_sticks(gcs if i % 2 else api, 0, 0, 500 + i, 0)
    recs = manuals(ready)
    assert len(recs) == 20
    assert [(int(r["link"]), int(r["sender"])) for r in recs[:2]] == [(1, 1), (0, 255)]
    assert [r["throttle"] for r in recs] == pytest.approx([i / 500 for i in range(20)])


def test_sticks_addressed_elsewhere_are_dropped(ready):
    c = Client(ready, "gcs", ("127.0.0.1", 40001))
    before = ready.bridge.counters["wrong_target"]
    send_sticks(c, 1000, 0, 500, 0, target=SYSID + 1)
    assert manuals(ready) == [] and ready.bridge.counters["wrong_target"] == before + 1
    send_sticks(c, 1000, 0, 500, 0, target=0)  # PX4 takes a target of 0
    assert len(manuals(ready)) == 1


def test_sticks_before_ready_are_not_replayed():
    r = Rig()
    c = Client(r, "gcs", ("127.0.0.1", 40001))
    send_sticks(c, 1000, 0, 500, 0)
    r.make_ready()
    assert manuals(r) == [] and r.bridge.counters["not_ready"] == 1
    send_sticks(c, 1000, 0, 500, 0)
    assert len(manuals(r)) == 1


def test_manual_record_is_pure():
    m = A.MAVLink(None, 7, 1).manual_control_encode(SYSID, 250, -1000, 0, INT16_MAX, 3)
    m.pack(A.MAVLink(None, 7, 1))  # the header (its source system)
    rec = sticks.manual(m, 1)
    assert (rec["pitch"], rec["roll"], rec["throttle"], rec["yaw"]) == (0.25, -1.0, -1.0, 0.0)
    assert (rec["link"], rec["sender"], rec["buttons"]) == (1, 7, 3)
    assert sticks.addressed_to(m, SYSID) and not sticks.addressed_to(m, SYSID + 1)


# --- FOLLOW_TARGET -----------------------------------------------------------------------------
POS_VEL = int(sticks.FollowCapability.POS | sticks.FollowCapability.VEL)


def send_target(c: Client, lat_e7: int, lon_e7: int, alt: float, vel=(0.0, 0.0, 0.0), caps: int = POS_VEL) -> None:
    c.send(c.mav.follow_target_encode(123, caps, lat_e7, lon_e7, alt, list(vel), [NAN] * 3, [1.0, NAN, NAN, NAN],
                                      [NAN] * 3, [NAN] * 3, 0))


def test_follow_target_is_converted_to_world_enu(ready):
    c = Client(ready, "api", ("127.0.0.1", 40100))
    lat, lon, alt = ned.local_enu_to_global((30.0, -40.0, 12.0), HOME)
    e7 = (round(lat * 1e7), round(lon * 1e7))
    send_target(c, *e7, alt, vel=(1.0, 2.0, -0.5))  # NED: north 1, east 2, up 0.5
    send_target(c, *e7, alt, vel=(1.0, 2.0, -0.5), caps=int(sticks.FollowCapability.POS))  # MAVSDK's: no VEL
    send_target(c, *e7, alt, vel=(NAN, 2.0, -0.5))  # VEL, but not finite
    valid, no_vel, nan_vel = targets(ready)
    for rec in (valid, no_vel, nan_vel):
        assert rec["pos_w"] == pytest.approx((30.0, -40.0, 12.0), abs=0.02)  # degE7: ~1 cm
    assert valid["vel_valid"] == 1 and valid["vel_w"] == pytest.approx((2.0, 1.0, 0.5))
    for rec in (no_vel, nan_vel):
        assert rec["vel_valid"] == 0 and list(rec["vel_w"]) == [0.0, 0.0, 0.0]
    assert c.texts() == []


def test_follow_target_refusals_are_counted_and_told_once_a_second_per_sender(ready):
    c = Client(ready, "api", ("127.0.0.1", 40100))
    other = Client(ready, "gcs", ("127.0.0.1", 40001))
    bad = [(91 * 10**7, 0, 500.0), (0, -181 * 10**7, 500.0), (473977420, 85455940, NAN),
           (473977420, 85455940, math.inf)]
    for i in range(10):  # 10 Hz for 0.5 s of wall clock
        send_target(c, *bad[i % len(bad)])
        ready.wall.t += 0.05
    send_target(other, *bad[0])  # another sender is told at once
    assert targets(ready) == []
    assert c.texts() == ["follow target refused: lat/lon out of range"]
    assert other.texts() == ["follow target refused: lat/lon out of range"]
    ready.wall.t += 1.0
    send_target(c, *bad[2])
    assert c.texts()[1:] == ["follow target refused: altitude not finite"]
    counted = {k: v for k, v in ready.bridge.counters.items() if k.startswith("target_")}
    assert counted == {"target_bad_latlon": 7, "target_bad_alt": 5}  # every one, both senders


# --- DO_ORBIT, DO_CHANGE_SPEED and DO_REPOSITION through the core ----------------------------------
def test_orbit_change_speed_and_reposition_are_forwarded_from_long_and_int(ready):
    c = Client(ready, "api", ("127.0.0.1", 40100))
    lat, lon, alt = ned.local_enu_to_global((10.0, 20.0, 5.0), HOME)
    c.send(c.mav.command_int_encode(SYSID, 1, A.MAV_FRAME_GLOBAL_RELATIVE_ALT, A.MAV_CMD_DO_ORBIT, 0, 0, 6.0, 2.0,
                                    1, NAN, round(lat * 1e7), round(lon * 1e7), alt))  # MAVSDK's do_orbit
    c.command(A.MAV_CMD_DO_ORBIT, -6.0, 2.0, 0, NAN, lat, lon, alt)
    c.command(A.MAV_CMD_DO_CHANGE_SPEED, A.SPEED_TYPE_GROUNDSPEED, 4.0, -1)
    c.send(c.mav.command_int_encode(SYSID, 1, A.MAV_FRAME_GLOBAL, A.MAV_CMD_DO_REPOSITION, 0, 0, 3.0, 0, 0, NAN,
                                    round(lat * 1e7), round(lon * 1e7), alt))
    (_, o_int, p_int, _), (_, o_long, p_long, _), (_, cs, p_cs, _), (_, rp, p_rp, _) = ready.commands()[-4:]
    assert (o_int, o_long, cs, rp) == (Command.ORBIT, Command.ORBIT, Command.CHANGE_SPEED, Command.REPOSITION)
    assert p_int[:3] == pytest.approx((6.0, 2.0, 1.0)) and math.isnan(p_int[3])
    assert p_int[4:] == pytest.approx((10.0, 20.0, 5.0), abs=0.02)
    assert p_long[:3] == pytest.approx((-6.0, 2.0, 0.0))
    assert p_long[4:] == pytest.approx((10.0, 20.0, 5.0), abs=0.5)  # COMMAND_LONG: float32 degrees (~0.4 m)
    assert list(p_cs[:2]) == [1.0, 4.0]
    assert p_rp[:3] == pytest.approx((10.0, 20.0, 5.0), abs=0.02) and p_rp[4] == 3.0
    # a refused one is acked at once, with why
    c.command(A.MAV_CMD_DO_ORBIT, 5.0, 1.0, 9)
    assert c.acks(A.MAV_CMD_DO_ORBIT)[-1].result == A.MAV_RESULT_DENIED
    assert c.texts()[-1] == "orbit: yaw behaviour 9 not supported"


# --- ORBIT_EXECUTION_STATUS ------------------------------------------------------------------------
def orbit_status(rig: Rig) -> list:
    return rig.got("gcs", GCS_DEST, "ORBIT_EXECUTION_STATUS")


def test_orbit_execution_status_only_in_orbit_at_2_hz_of_simulated_time(ready):
    centre = np.array([3.0, -4.0, 10.0])
    ready.status(mode=int(FlightMode.HOLD), orbit_c_w=np.full(3, np.nan), orbit_r_m=NAN, orbit_v_m_s=NAN)
    ready.run(2.0)
    assert orbit_status(ready) == []
    ready.status(mode=int(FlightMode.ORBIT), orbit_c_w=centre, orbit_r_m=-7.5, orbit_v_m_s=2.0)
    t0 = ready.t_sim
    ready.run(3.0)
    got = orbit_status(ready)
    assert len(got) in (6, 7), len(got)  # 2 Hz for 3 s
    lat, lon, alt = ned.local_enu_to_global(centre, HOME)
    m = got[-1]
    assert (m.radius, m.frame, m.x, m.y) == (-7.5, A.MAV_FRAME_GLOBAL, round(lat * 1e7), round(lon * 1e7))
    assert m.z == pytest.approx(alt, abs=1e-3)
    times = [g.time_usec * 1e-6 for g in got]
    assert times[0] >= t0 and np.diff(times) == pytest.approx(0.5, abs=0.021)  # simulated time
    ready.clear()
    ready.status(mode=int(FlightMode.HOLD))
    ready.run(2.0)
    assert orbit_status(ready) == []
