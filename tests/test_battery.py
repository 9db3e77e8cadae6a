"""The battery (plant/battery.py, autopilot/battery.py, the failsafe table's BATTERY_ACT): the power
from the physics, the pack, the reading, the thresholds' failsafes on simulated time, arming, the
rotors' top speed. One process (sitl/managed_loop.py); the MAVLink side in test_bridge_core.py and
test_mavsdk.py."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot.battery import BatteryMonitor, BatteryReading
from autopilot.params import ParamStore
from plant.battery import BATTERY_STEP_S, FleetBattery, shaft_power
from plant.fleet import FleetSim
from plant.state import make_state
from sitl.managed_loop import ManagedLoop
from tricopter_common import gimbal, so3
from tricopter_common.layout import N_VA, STATE, va_q, va_w
from tricopter_common.messages import BatteryWarning, Command, Result
from tricopter_common.params import BatteryParams, sitl_plant


def shaft_power_ref(y: np.ndarray, u_g: np.ndarray, cfg) -> tuple[list[float], list[float]]:
    """The motors' shaft power, one VA at a time from the gimbal's joint rates: the spin motor's
    torque times the spin relative to the inner frame, the servos' torques (about the gimbal frame's
    axes) times the VA's rate relative to the base in that frame (tricopter_common/gimbal.py)."""
    lim = cfg.limits
    rot, gim = [], []
    for i in range(N_VA):
        R_bi = so3.quat_to_rot(y[va_q(i)])
        phi = gimbal.joint_angles(R_bi)[2]
        w_rel_g = so3.rot_z(phi) @ (y[va_w(i)] - R_bi.T @ y[STATE.W])  # in the gimbal frame
        u0, u1, u2 = (float(v) for v in u_g[3 * i:3 * i + 3])
        if lim.enabled:
            u0, u1 = (min(max(v, -lim.gimbal_torque_max_nm), lim.gimbal_torque_max_nm) for v in (u0, u1))
            u2 = min(max(u2, -lim.spin_torque_max_nm), lim.spin_torque_max_nm)
        rot.append(u2 * float(w_rel_g[2]))
        gim.append(u0 * float(w_rel_g[0]) + u1 * float(w_rel_g[1]))
    return rot, gim


finite = st.floats(-3.0, 3.0, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(st.lists(finite, min_size=3, max_size=3), st.lists(finite, min_size=3, max_size=3),
       st.lists(st.floats(-1.5, 1.5), min_size=6, max_size=6), st.lists(finite, min_size=9, max_size=9),
       st.lists(st.floats(-0.6, 0.6), min_size=9, max_size=9), st.floats(-150.0, 150.0))
def test_the_fleet_s_shaft_power_is_each_va_s_torque_times_its_joint_rates(rpy, w_b, joints, w_va, u, spin):
    """The vectorised power (every VA of every vehicle at once) equals the one-VA-at-a-time
    reference, whatever the attitudes, rates and torques (away from the gimbal lock)."""
    y = make_state(R_wb=so3.q_r(*rpy))
    y[STATE.W] = w_b
    for i in range(N_VA):
        R_bi = gimbal.gimbal_frame(joints[2 * i], joints[2 * i + 1]) @ so3.rot_z(0.3 * i)
        y[va_q(i)] = so3.rot_to_quat(R_bi)
        y[va_w(i)] = np.array(w_va[3 * i:3 * i + 3]) + (0.0, 0.0, spin)
    cfg = sitl_plant()
    Y, U = np.stack([y, y]), np.stack([np.array(u), -np.array(u)])
    p_rot, p_gim = shaft_power(Y, U, cfg.limits.gimbal_torque_max_nm, cfg.limits.spin_torque_max_nm)
    for k in range(2):
        rot, gim = shaft_power_ref(Y[k], U[k], cfg)
        np.testing.assert_allclose(p_rot[k], rot, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(p_gim[k], gim, rtol=1e-9, atol=1e-9)


def test_the_pack_delivers_the_power_behind_its_resistance_and_counts_its_charge():
    cfg = sitl_plant().replace(battery=BatteryParams(enabled=True))
    b = FleetBattery(cfg, [0])
    Y = make_state(x=(0.0, 0.0, 1.0))[None, :]  # nothing spins: the avionics alone
    b.step(Y, np.zeros((1, 9)), 10.0)
    bp = cfg.battery
    v_oc = bp.v_full
    i = b.current_a[0]
    assert b.voltage_v[0] == pytest.approx(v_oc - bp.r_int_ohm * i)
    assert b.voltage_v[0] * i == pytest.approx(bp.avionics_w, rel=1e-9)  # P = V I
    assert b.consumed_c[0] == pytest.approx(i * 10.0)
    assert b.energy_j[0] == pytest.approx(bp.avionics_w * 10.0, rel=1e-9)
    # the open-circuit curve: half charged, on its plateau
    assert float(b.ocv(np.array([0.5]))[0]) == pytest.approx(3.82 * bp.cells)


def hover_loop(params: ParamStore | None = None, **battery) -> ManagedLoop:
    cfg = sitl_plant().replace(battery=BatteryParams(enabled=True, **battery))
    L = ManagedLoop(cfg, params=params)
    L.step(300)
    assert L.cmd(Command.ARM)[0] == Result.ACCEPTED
    assert L.cmd(Command.TAKEOFF, 1.5)[0] == Result.ACCEPTED
    return L


def test_the_energy_drawn_is_the_motors_work_over_their_efficiency_and_the_charge_the_current_s_integral():
    """A takeoff and 6 s of hover: the pack's energy equals the shaft work (integrated here every
    period from the joint rates, independently of the plant's 100 Hz sampling) over each motor's
    efficiency, plus the avionics; the charge consumed equals the integral of the reported current;
    in the hover each rotor's shaft power is its propeller's b_T f w."""
    L = hover_loop()
    fleet, cfg = L.sim.fleet, L.cfg
    b = fleet.battery
    assert b is not None
    e0, w_rot, w_gim, t0 = b.energy_j[0], 0.0, 0.0, L.t
    readings: list[tuple[float, float, float]] = []  # (t, current, consumed mAh) as the autopilot gets them
    orig = L.node.on_battery

    def spy(msg_bytes: bytes) -> None:
        orig(msg_bytes)
        r = L.ap.battery.reading
        readings.append((L.ap.battery.t_s, r.current_a, r.consumed_mah))
    L.node.on_battery = spy
    n = int(round(6.0 / L.sim.dt))
    for _ in range(n):
        L.step(1)  # then the period's torques at its end state (the plant samples at its start, 100 Hz)
        rot, gim = shaft_power_ref(fleet.Y[0], fleet.U[0], cfg)
        w_rot += sum(max(p, 0.0) for p in rot) * L.sim.dt
        w_gim += sum(max(p, 0.0) for p in gim) * L.sim.dt
    T = L.t - t0
    bp = cfg.battery
    expected = w_rot / bp.eta_rotor + w_gim / bp.eta_gimbal + bp.avionics_w * T
    drawn = b.energy_j[0] - e0
    print(f"6 s: drawn {drawn:.2f} J, the shaft work over the efficiencies {expected:.2f} J (rotors {w_rot:.2f} J, "
          f"gimbals {w_gim:.4f} J); {b.p_elec_w[0]:.2f} W, {b.current_a[0]:.3f} A at {b.voltage_v[0]:.3f} V")
    assert drawn == pytest.approx(expected, rel=0.01)
    # the hover: each rotor's shaft power is its propeller's, b_T f w = b_T b_F |w|^3
    vp = cfg.vehicle
    rot, _ = shaft_power_ref(fleet.Y[0], fleet.U[0], cfg)
    for i in range(N_VA):
        w = fleet.Y[0][STATE.va(i) + STATE.VA_W + 2]
        assert rot[i] == pytest.approx(vp.b_T * vp.b_F * abs(w) ** 3, rel=0.02), (i, rot[i], w)
    # the gauge: consumed = the integral of the current it reports (trapezoids over the 10 Hz readings)
    ts, cur, mah = (np.array(v) for v in zip(*readings, strict=True))
    integral_mah = float(np.sum(0.5 * (cur[1:] + cur[:-1]) * np.diff(ts))) / 3.6
    assert len(ts) >= 55 and integral_mah == pytest.approx(mah[-1] - mah[0], rel=0.01), (integral_mah, mah[-1] - mah[0])


@pytest.mark.parametrize("act,expect", [
    (0, {"low": None, "critical": None, "emergency": None}),
    (1, {"low": None, "critical": "return", "emergency": "return"}),
    (2, {"low": None, "critical": "land", "emergency": "land"}),
    (3, {"low": None, "critical": "return", "emergency": "land"}),
])
def test_each_threshold_fires_once_on_simulated_time_with_px4_s_actions(act, expect):
    """A 12 mAh pack (a minute's hover) and no floor: each level's text comes once, when the
    remaining fraction the autopilot reads crosses its threshold; the action is COM_LOW_BAT_ACT's."""
    p = ParamStore(None)
    p.set("SIM_BAT_MIN_PCT", 0.0)
    p.set("COM_LOW_BAT_ACT", act)
    L = hover_loop(p, capacity_mah=12.0)
    texts: list[tuple[float, str, float]] = []
    seen = 0
    for _ in range(1200):  # 120 s at most
        L.step(100)
        fm = L.ap.fm
        for text, _sev in fm.events[len(fm.events) - (fm.n_events - seen):] if fm.n_events > seen else ():
            texts.append((L.t, text, L.ap.battery.reading.remaining))
        seen = fm.n_events
        if not fm.armed and act != 0:
            break
        if act == 0 and L.ap.battery.warning == BatteryWarning.EMERGENCY and L.t > texts[-1][0] + 2.0:
            break
    bat = [(t, s, r) for t, s, r in texts if s.startswith(("battery ", "failsafe: battery "))]
    print(act, bat)
    for level, thr in (("low", p["BAT_LOW_THR"]), ("critical", p["BAT_CRIT_THR"]), ("emergency", p["BAT_EMERGEN_THR"])):
        hits = [(t, s, r) for t, s, r in bat if f"battery {level}" in s]
        assert len(hits) == 1, (level, bat)
        t, s, r = hits[0]
        assert r < thr and r > thr - 0.01, (level, r)  # at the crossing (a reading every 0.1 s)
        action = expect[level]
        if action is None:
            assert s.startswith("battery "), s  # a warning only
        else:
            assert s.startswith("failsafe: ") and (s.endswith(f": {action}") or f": {action}: already" in s), s
    if act == 0:
        assert L.ap.fm.armed and L.ap.fm.in_air  # warnings only: it flies on
    else:
        assert not L.ap.fm.armed and L.ap.fm.landed.name == "ON_GROUND"


def test_arming_is_refused_below_bat_low_thr_and_the_floor_holds():
    """SIM_BAT_MIN_PCT holds the charge at its floor (the drain stops there); arming below BAT_LOW_THR
    is refused with the reason; an injected empty battery ignores the floor."""
    p = ParamStore(None)
    p.set("SIM_BAT_DRAIN", 20.0)  # the whole capacity in 20 s, on top of the physics
    p.set("SIM_BAT_MIN_PCT", 40.0)
    L = hover_loop(p)
    L.step(30_000)  # 30 s
    rem = L.ap.battery.reading.remaining
    assert rem == pytest.approx(0.40, abs=1e-6), rem
    r, text = L.cmd(Command.LAND)
    assert r == Result.ACCEPTED, (r, text)
    assert L.run_until(lambda: not L.ap.fm.armed, 30.0)
    p.set("SIM_BAT_MIN_PCT", 10.0)
    L.step(200)
    L.sim.fleet.inject_battery(0, empty=True)
    L.step(300)
    assert L.ap.battery.reading.remaining == 0.0
    r, text = L.cmd(Command.ARM)
    assert r != Result.ACCEPTED and "battery low: 0 %" in text, (r, text)


def test_the_rotors_top_speed_falls_with_the_voltage():
    """Full spin torque on every rotor: on a full pack they reach the motor's top speed, on an empty
    one (loaded voltage below 10 V of 12.6) the speed its voltage allows."""
    top, scale = {}, {}
    for empty in (False, True):
        cfg = sitl_plant().replace(battery=BatteryParams(enabled=True))
        sim = FleetSim(cfg, make_state(x=(0.0, 0.0, 5.0))[None, :], 1000.0)
        if empty:
            sim.inject_battery(0, empty=True)
        U = np.zeros((1, 9))
        U[0, 2::3] = -cfg.limits.spin_torque_max_nm  # the SITL vehicle spins negative (spin_sign -1)
        for _ in range(1000):
            sim.Y[0, STATE.X] = (0.0, 0.0, 5.0)  # held in place: only the rotors matter
            sim.Y[0, STATE.V] = 0.0
            sim.Y[0, STATE.Q] = (1.0, 0.0, 0.0, 0.0)
            sim.Y[0, STATE.W] = 0.0
            sim.step(U)
        top[empty] = max(abs(sim.Y[0, STATE.va(i) + STATE.VA_W + 2]) for i in range(N_VA))
        assert sim.battery is not None
        scale[empty] = float(sim.battery.top_speed_scale()[0])
    w_max = sitl_plant().limits.rotor_speed_max_rad_s
    print(f"top speed: full pack {top[False]:.1f} rad/s (x{scale[False]:.3f} of {w_max:g}, loaded), "
          f"empty {top[True]:.1f} rad/s (x{scale[True]:.3f})")
    assert top[False] == pytest.approx(w_max * scale[False], abs=0.5) and 0.97 < scale[False] < 1.0
    assert top[True] == pytest.approx(w_max * scale[True], abs=0.5) and top[True] < 0.85 * w_max


def test_the_monitor_s_warning_only_rises_in_flight_and_its_time_remaining():
    p = ParamStore(None)
    m = BatteryMonitor(p)
    def r(rem: float, amp: float = 2.0) -> BatteryReading:
        return BatteryReading(11.5, amp, 1300 * (1 - rem), rem, 1300.0, 3)
    assert m.update(0.0, r(0.5), armed=True) is None and m.warning == BatteryWarning.NONE
    assert m.update(1.0, r(0.14), armed=True) == BatteryWarning.LOW
    assert m.update(2.0, r(0.16), armed=True) is None and m.warning == BatteryWarning.LOW  # a recovery: held
    assert m.update(3.0, r(0.04), armed=True) == BatteryWarning.EMERGENCY  # a jump past CRITICAL: one decision
    assert m.update(4.0, r(0.5), armed=False) is None and m.warning == BatteryWarning.NONE  # disarmed: follows
    assert m.time_remaining_s() == pytest.approx(0.5 * 1300 * 3.6 / 2.0)
    assert m.top_speed_scale(4.0) == pytest.approx(11.5 / 12.6)
    assert m.top_speed_scale(10.0) == 1.0  # stale: no voltage known
    assert "no battery reading" in m.arming_refusal(10.0)


def test_without_a_battery_model_the_plant_is_the_ideal_pack_s():
    """The paper's vehicle and the default configurations fly an ideal pack: no battery stepped, no
    top speed cut (the figures stay bit for bit)."""
    assert not sitl_plant().battery.enabled
    sim = FleetSim(sitl_plant(), make_state(x=(0.0, 0.0, 1.0))[None, :], 1000.0)
    assert sim.battery is None
    assert sim.battery_every == BATTERY_STEP_S * 1000.0
