"""The battery: the electrical power the motors draw, and a pack that gives it. Pure, vectorised
over a fleet (one pack per vehicle); plant/fleet.py steps it, plant/process.py publishes its reading.

Power (per vehicle, from the state y and the applied torques u of the period):

    P_joint,i = u_i . (m_omega_i - Q_i^T b_omega)          the VA torque's power, in I_i

which is exact for the torque the base's motors apply to VA i (eq. (1b)'s u_i, reacting on the
base in (4b)): the work the motors do on the VAs. Its spin component (about e3 of I_i) is the
rotor motor's shaft power, the rest the two gimbal servos'. A motor's electrical power is its
positive shaft power over its efficiency: the ESCs and servos do not regenerate, and a braking
motor's copper loss is not modelled (docs/sensors.md, "Battery").

    P_elec = P_rotor+ / eta_rotor + P_gimbal+ / eta_gimbal + P_avionics

The pack: open-circuit voltage V_oc(SoC) (a LiPo curve, per cell) behind an internal resistance
R. The current that delivers P_elec solves P = (V_oc - R I) I:

    I = (V_oc - sqrt(V_oc^2 - 4 R P)) / (2 R)

(at most V_oc / 2R, the pack's maximum power point, where the load takes what it can). The charge
consumed is the integral of I, the energy drawn the integral of V I, both over the battery's step
(BATTERY_STEP_S, a zero-order hold of the power). The rotors' top speed scales with V / V_full.

PX4 SITL's simulated battery parameters are taken over (SIM_BAT_DRAIN, SIM_BAT_MIN_PCT, set through
the FAULT topic by the autopilot): a drain of the whole capacity in SIM_BAT_DRAIN seconds added
while the rotors spin, and a floor the remaining charge does not fall below (the physics' drain
stops there too, as PX4's simulator holds its floor). An injected empty battery ignores the floor.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from tricopter_common import messages as msg
from tricopter_common.gimbal_mount import OUTER_AXIS
from tricopter_common.layout import N_VA, STATE
from tricopter_common.params import PlantConfig

BATTERY_STEP_S = 0.01  # the power's sampling and the pack's integration step (simulated)
BATTERY_READING_S = 0.1  # the reading's period (the BATTERY topic), simulated
SPINNING_RAD_S = 20.0  # a rotor faster than this counts as spinning (the SIM_BAT_DRAIN drain runs)
_A = np.array(OUTER_AXIS)


def quat_to_rot_batch(q: NDArray[np.float64]) -> NDArray[np.float64]:
    """Rotation matrices (..., 3, 3) of unit quaternions (..., 4) in (w, x, y, z)."""
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], axis=-1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], axis=-1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=-1),
    ], axis=-2)


def shaft_power(Y: NDArray[np.float64], U: NDArray[np.float64], tau_gimbal: float = math.inf,
                tau_spin: float = math.inf, w_max: float = math.inf) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The rotor motors' and the gimbal servos' shaft power [W], (N, 3) each, of states Y (N, 34)
    with torques U (N, 9) about the gimbal frames' axes (the actuator command, limited as the
    plant limits it: plant/dynamics.py saturate_va). Signed: negative is a motor braking."""
    n = Y.shape[0]
    o = STATE.VA0 + STATE.VA_STRIDE * np.arange(N_VA)
    q = Y[:, o[:, None] + np.arange(4)]  # (N, 3, 4)
    w_i = Y[:, o[:, None] + 4 + np.arange(3)]  # (N, 3, 3): m_omega_i in I_i
    R = quat_to_rot_batch(q)  # Q_i, VA -> base
    w_b = Y[:, STATE.W]
    w_rel = w_i - np.einsum("nkji,nj->nki", R, w_b)  # m_omega_i - Q_i^T b_omega
    u = U.reshape(n, N_VA, 3)
    u0 = np.clip(u[..., 0], -tau_gimbal, tau_gimbal)
    u1 = np.clip(u[..., 1], -tau_gimbal, tau_gimbal)
    u2 = np.clip(u[..., 2], -tau_spin, tau_spin)
    w3 = w_i[..., 2]
    u2 = np.where((np.abs(w3) >= w_max) & (u2 * w3 > 0.0), 0.0, u2)
    # the spin phase (tricopter_common.vec3.spin_phase): the gimbal frame's x, y in I_i
    q3, c0 = R[..., :, 2], R[..., :, 0]
    yg = np.cross(q3, _A)
    nrm = np.linalg.norm(yg, axis=-1, keepdims=True)
    lock = nrm[..., 0] < 1e-9
    yg = yg / np.where(nrm < 1e-9, 1.0, nrm)
    xg = np.cross(yg, q3)
    c = np.where(lock, 1.0, np.sum(xg * c0, axis=-1))
    s = np.where(lock, 0.0, np.sum(yg * c0, axis=-1))
    ux, uy = c * u0 + s * u1, -s * u0 + c * u1  # R_z(phi)^T (u0, u1): in I_i
    return u2 * w_rel[..., 2], ux * w_rel[..., 0] + uy * w_rel[..., 1]


class FleetBattery:
    """One pack per vehicle of a fleet, stepped every BATTERY_STEP_S by :meth:`step`."""

    def __init__(self, cfg: PlantConfig, seeds: list[int]) -> None:
        bp = cfg.battery
        self.p = bp
        self.n = len(seeds)
        lim = cfg.limits
        self._lim = (lim.gimbal_torque_max_nm, lim.spin_torque_max_nm, lim.rotor_speed_max_rad_s) if lim.enabled \
            else (math.inf, math.inf, math.inf)
        self.capacity_c = bp.capacity_mah * 3.6
        self.v_full = bp.v_full
        n = self.n
        self.consumed_c = np.zeros(n)  # the charge drawn, coulombs
        self.energy_j = np.zeros(n)  # the energy drawn at the terminals (integral of V I)
        self.work_rotor_j = np.zeros(n)  # the motors' positive shaft work
        self.work_gimbal_j = np.zeros(n)
        self.p_elec_w = np.zeros(n)
        self.current_a = np.zeros(n)
        self.voltage_v = np.full(n, self.v_full)
        self.drain_s = np.zeros(n)  # SIM_BAT_DRAIN (0: the physics alone)
        self.floor = np.zeros(n)  # SIM_BAT_MIN_PCT / 100: the remaining charge's floor
        self.emptied = np.zeros(n, dtype=bool)  # an injected empty battery: no floor
        self._rng = [np.random.default_rng(bp.seed + s) for s in seeds]

    def ocv(self, soc: NDArray[np.float64]) -> NDArray[np.float64]:
        """The pack's open-circuit voltage at state of charge soc [V]."""
        return np.interp(np.clip(soc, 0.0, 1.0), self.p.ocv_soc, self.p.ocv_v) * self.p.cells

    @property
    def remaining(self) -> NDArray[np.float64]:
        """The charge left as a fraction of the capacity (the state of charge), >= 0."""
        return np.maximum(1.0 - self.consumed_c / self.capacity_c, 0.0)

    def top_speed_scale(self) -> NDArray[np.float64]:
        """The rotors' top speed as a fraction of a full pack's: V / V_full."""
        return np.clip(self.voltage_v / self.v_full, 0.0, 1.0)

    def step(self, Y: NDArray[np.float64], U: NDArray[np.float64], dt_s: float) -> None:
        """dt_s of discharge at the power of state Y with torques U (held over dt_s)."""
        p_rot, p_gim = shaft_power(Y, U, *self._lim)
        p_rot_pos = np.maximum(p_rot, 0.0).sum(axis=1)
        p_gim_pos = np.maximum(p_gim, 0.0).sum(axis=1)
        bp = self.p
        p = p_rot_pos / bp.eta_rotor + p_gim_pos / bp.eta_gimbal + bp.avionics_w
        soc = self.remaining
        v_oc = self.ocv(soc)
        r = bp.r_int_ohm
        disc = v_oc * v_oc - 4.0 * r * p
        i = np.where(disc > 0.0, (v_oc - np.sqrt(np.maximum(disc, 0.0))) / (2.0 * r), v_oc / (2.0 * r))
        spinning = np.any(np.abs(Y[:, [STATE.va(k) + STATE.VA_W + 2 for k in range(N_VA)]]) > SPINNING_RAD_S, axis=1)
        per_s = self.capacity_c / np.where(self.drain_s > 0.0, self.drain_s, 1.0)
        drain = np.where((self.drain_s > 0.0) & spinning, per_s, 0.0)
        dq = (i + drain) * dt_s
        # the floor: what is left above it is all that can go (not for an emptied pack)
        room = np.where(self.emptied, np.inf, np.maximum((1.0 - self.floor) * self.capacity_c - self.consumed_c, 0.0))
        scale = np.where(dq > room, room / np.where(dq > 0.0, dq, 1.0), 1.0)
        # the simulated drain takes charge only (PX4 SITL's is a count, not a load): no sag, no current
        v = v_oc - r * i
        self.consumed_c += dq * scale
        self.energy_j += v * i * dt_s
        self.work_rotor_j += p_rot_pos * dt_s
        self.work_gimbal_j += p_gim_pos * dt_s
        self.p_elec_w[:] = p
        self.current_a[:] = i
        self.voltage_v[:] = v

    def empty(self, k: int) -> None:
        """A failure: vehicle row k's pack empty (all its charge gone, whatever the floor)."""
        self.emptied[k] = True
        self.consumed_c[k] = max(self.consumed_c[k], self.capacity_c)
        self.voltage_v[k] = float(self.ocv(np.zeros(1))[0])

    def set_sim(self, k: int, drain_s: float, min_pct: float) -> None:
        """PX4 SITL's SIM_BAT_DRAIN [s] (0: none) and SIM_BAT_MIN_PCT [%] for vehicle row k."""
        self.drain_s[k] = max(float(drain_s), 0.0) if math.isfinite(drain_s) else 0.0
        self.floor[k] = min(max(float(min_pct), 0.0), 100.0) / 100.0 if math.isfinite(min_pct) else 0.0

    def reading(self, k: int) -> tuple[float, float, float, float]:
        """What vehicle row k's power module and fuel gauge say: (voltage [V], current [A],
        consumed [mAh], remaining [0..1]); the voltage and current with the ADC's noise, the
        consumed charge and the remaining fraction the gauge's coulomb count."""
        rng = self._rng[k]
        v = float(self.voltage_v[k]) + self.p.v_noise_v * float(rng.standard_normal())
        i = float(self.current_a[k]) + self.p.i_noise_a * float(rng.standard_normal())
        return v, i, float(self.consumed_c[k]) / 3.6, float(self.remaining[k])


def battery_message(b: FleetBattery, k: int, seq: int, t_ns: int, vehicle: int) -> bytes:
    """Vehicle row k's reading as a BATTERY message (the topic's payload)."""
    volt, amp, mah, rem = b.reading(k)
    return msg.encode(msg.Kind.BATTERY, {
        "voltage_v": volt, "current_a": amp, "consumed_mah": mah, "remaining": rem,
        "capacity_mah": b.p.capacity_mah, "cells": b.p.cells}, seq=seq, t_ns=t_ns, vehicle=vehicle)


def discharge_of_run(cfg: PlantConfig, t_s: NDArray[np.float64], Y: NDArray[np.float64],
                     U: NDArray[np.float64]) -> dict[str, float]:
    """A recorded flight's discharge (states Y and applied torques U per period at times t_s) through
    cfg.battery's pack, stepped every BATTERY_STEP_S as the plant steps it: what ``tricopter-sim
    paper-fig2 --battery`` reports. Exact for a vehicle without actuator limits (the paper's), whose
    rotors' top speed does not bind; the floor is none (PX4 SITL's SIM_BAT_MIN_PCT 0)."""
    b = FleetBattery(cfg, [0])
    dt = float(t_s[1] - t_s[0]) if t_s.size > 1 else BATTERY_STEP_S
    every = max(1, round(BATTERY_STEP_S / dt))
    v_min, i_max, p_sum, n = math.inf, 0.0, 0.0, 0
    for k in range(0, t_s.size, every):
        b.step(Y[k:k + 1], U[k:k + 1], every * dt)
        v_min, i_max = min(v_min, float(b.voltage_v[0])), max(i_max, float(b.current_a[0]))
        p_sum += float(b.p_elec_w[0])
        n += 1
    return {"capacity_mah": b.p.capacity_mah, "cells": b.p.cells, "consumed_mah": float(b.consumed_c[0]) / 3.6,
            "remaining": float(b.remaining[0]), "energy_wh": float(b.energy_j[0]) / 3600.0,
            "rotor_work_wh": float(b.work_rotor_j[0]) / 3600.0, "gimbal_work_wh": float(b.work_gimbal_j[0]) / 3600.0,
            "mean_power_w": p_sum / max(n, 1), "peak_current_a": i_max, "min_voltage_v": v_min}
