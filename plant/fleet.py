"""The plant's stepping core for a fleet of vehicles on one clock: states, integer time, one control
period per step. No transport (plant/process.py is the wiring).

Every vehicle has its own state row and command row; the physics is the same
(:func:`plant.integrator.advance_fleet`: each row steps exactly as it would alone). A vehicle
without a command this period has its rotors stopped (gimbal servos hold the VAs, propellers
braked, as servos and ESCs do on signal loss); the others are not affected.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from plant.battery import BATTERY_STEP_S, FleetBattery
from plant.dynamics import pack_plant
from plant.faults import Fault, FaultKind, VehicleFaults
from plant.integrator import advance_fleet, new_work, steps_per_period
from plant.kernels import PLANT
from tricopter_common import gimbal, jit, so3
from tricopter_common.layout import N_STATE, N_VA, STATE, va_q, va_w
from tricopter_common.params import PlantConfig

N_U = 9  # VA torques: (gimbal x, gimbal y, spin) per VA


class FleetSim:
    """N vehicles with one configuration and one clock; ``Y`` (N, 34) and ``U`` (N, 9) are theirs."""

    def __init__(self, cfg: PlantConfig, Y0: NDArray[np.float64], rate_hz: float,
                 seeds: list[int] | None = None) -> None:
        """seeds: each vehicle's for its battery reading's noise (default its row)."""
        self.steps = steps_per_period(rate_hz, cfg.step_s)
        jit.load(PLANT)  # a no-op once loaded (the process loads them first, showing progress)
        self.cfg = cfg
        self.P = pack_plant(cfg)
        self.dt = 1.0 / rate_hz
        self.dt_ns = int(round(1e9 / rate_hz))
        self.Y = np.array(np.atleast_2d(Y0), dtype=float, order="C")
        if self.Y.shape[1] != N_STATE:
            raise ValueError(f"states of {self.Y.shape[1]} floats, expected {N_STATE}")
        self.n = self.Y.shape[0]
        self.U = np.zeros((self.n, N_U))  # what was applied in the last period
        self.k = 0
        self.work = new_work()
        self._hold: list[NDArray[np.float64] | None] = [None] * self.n  # VA attitudes held, rotors stopped
        self._holding = False  # any of them
        self._h = float(cfg.step_s)
        self._advance = jit.entry(advance_fleet)  # no dispatch: its arguments are all this object's own
        # faults (plant/faults.py): each vehicle's, its rotors' thrust fractions a row of K
        self.K = np.ones((self.n, N_VA))
        self.faults = [VehicleFaults(cfg.vehicle) for _ in range(self.n)]
        for i, f in enumerate(self.faults):
            f.rotor_k = self.K[i]
        self._pending: list[tuple[int, Fault]] = []
        self._faulty = False  # any vehicle with an active fault
        # the packs (plant/battery.py), or None: an ideal pack (the paper's vehicle)
        self.battery = FleetBattery(cfg, list(range(self.n)) if seeds is None else seeds) \
            if cfg.battery.enabled else None
        self.battery_every = max(1, round(BATTERY_STEP_S * rate_hz))  # periods per battery step
        self._w_cut = cfg.limits.rotor_speed_max_rad_s if cfg.limits.enabled else math.inf
        self._spin_w = slice(STATE.va(0) + STATE.VA_W + 2, STATE.SIZE, STATE.VA_STRIDE)  # each VA's spin in y
        self._bTbF = cfg.vehicle.b_T * cfg.vehicle.b_F
        self._w_top: NDArray[np.float64] | None = None  # (N, 1): the rotors' top speed now, with a battery
        self._u_top: NDArray[np.float64] | None = None  # (N, 1): the propeller's torque there

    def inject(self, i: int, fault: Fault) -> None:
        """Give vehicle row i a fault, at its t_ns (at the next step if that is past)."""
        if not 0 <= i < self.n:
            raise IndexError(f"vehicle row {i} outside 0..{self.n - 1}")
        self._pending.append((i, fault))

    def _apply_due(self) -> list[tuple[int, Fault]]:
        now = self.t_ns
        due = [(i, f) for i, f in self._pending if f.t_ns <= now]
        if due:
            self._pending = [(i, f) for i, f in self._pending if f.t_ns > now]
            for i, f in due:
                if f.kind == FaultKind.BATTERY_EMPTY:
                    self.inject_battery(i, empty=True)
                elif f.kind == FaultKind.BATTERY_SIM:
                    self.inject_battery(i, sim=(f.value, f.value2))
                else:
                    self.faults[i].apply(f, self.Y[i], self.U[i])
            self._faulty = any(f.any for f in self.faults)
        return due

    @property
    def t(self) -> float:
        return self.k * self.dt  # the same expression as the one-process runner

    @property
    def t_ns(self) -> int:
        return self.k * self.dt_ns

    def step(self, U: NDArray[np.float64], stopped: NDArray[np.bool_] | None = None) -> list[tuple[int, Fault]]:
        """One period with commands U (N, 9); vehicles where ``stopped`` is set have their rotors
        stopped instead (their rows of U are ignored). A faulty vehicle's actuators apply what its
        faults let them (U then holds what was applied). Returns the faults that began now."""
        began = self._apply_due() if self._pending else []
        self.U[:] = U
        if self._faulty:
            for i, f in enumerate(self.faults):
                if f.any:
                    f.torques(self.Y[i], self.U[i], self.U[i])
        if stopped is not None or self._holding:
            for i in range(self.n):
                if stopped is not None and stopped[i]:
                    hold = self._hold[i]
                    if hold is None:
                        hold = self._hold[i] = np.stack([so3.quat_to_rot(self.Y[i, va_q(j)]) for j in range(N_VA)])
                    self.U[i] = stopped_torque(self.cfg, self.Y[i], hold)
                else:
                    self._hold[i] = None
            self._holding = stopped is not None and bool(stopped.any())
        if self.battery is not None:
            if self.k % self.battery_every == 0:
                self.battery.step(self.Y, self.U, self.battery_every * self.dt)
                if self._w_cut < math.inf:  # the top speed of the step's voltage, and its drag torque
                    self._w_top = self._w_cut * self.battery.top_speed_scale()[:, None]
                    self._u_top = self._bTbF * self._w_top * self._w_top
            if self._w_top is not None:
                self._top_speed_cut()
        self._advance(self.k * self.dt, self.Y, self.U, self.P, self._h, self.steps, self.work, self.K)
        self.k += 1
        return began


    def _top_speed_cut(self) -> None:
        """The rotors' top speed falls with the pack's voltage (plant/battery.py): at or past
        w_top = w_max V / V_full the drive torque is at most the propeller's drag at w_top (b_T f),
        which holds a rotor there and slows a faster one to it (the kernel cuts the drive at w_max
        itself, per derivative)."""
        assert self._w_top is not None and self._u_top is not None
        w3 = self.Y[:, self._spin_w]  # (N, 3): a view (the VAs' spins are a stride apart)
        u2 = self.U[:, 2::3]
        if not (np.abs(w3) >= self._w_top).any():  # the usual case: below the top speed
            return
        cut = (np.abs(w3) >= self._w_top) & (u2 * w3 > 0.0)
        if cut.any():
            drag = self.K * self._u_top  # the propeller's torque at the top speed
            u2[cut] = np.sign(w3[cut]) * np.minimum(np.abs(u2[cut]), drag[cut])

    def inject_battery(self, i: int, empty: bool = False, sim: tuple[float, float] | None = None) -> None:
        """Vehicle row i's battery emptied (a failure), or its simulation settings (SIM_BAT_DRAIN
        [s], SIM_BAT_MIN_PCT [%]) set; nothing without a battery model."""
        if self.battery is None:
            return
        if empty:
            self.battery.empty(i)
        if sim is not None:
            self.battery.set_sim(i, *sim)


def stopped_torque(cfg: PlantConfig, y: NDArray[np.float64], hold_R_bi: NDArray[np.float64]) -> NDArray[np.float64]:
    """VA torques with the rotors stopped: each gimbal's servo holds its VA at hold_R_bi[i] (a PD
    loop at 5 Hz, damping 0.8), and the propeller is braked (50 ms time constant)."""
    u = np.zeros(N_U)
    Jp = cfg.vehicle.J_p
    d, mp = cfg.vehicle.d, cfg.vehicle.m_p
    j_eff = Jp[0, 0] + mp * d * d
    kp, kd = j_eff * (2 * math.pi * 5.0) ** 2, 2 * 0.8 * j_eff * (2 * math.pi * 5.0)
    w_b = y[STATE.W]
    lim = cfg.limits
    for i in range(N_VA):
        Qi = so3.quat_to_rot(y[va_q(i)])
        wi = y[va_w(i)]
        e = so3.vee(hold_R_bi[i].T @ Qi - Qi.T @ hold_R_bi[i])
        w_rel = wi - Qi.T @ w_b
        tau = -kp * e - kd * w_rel
        brake = -Jp[2, 2] / 0.05 * wi[2]
        if lim.enabled:
            brake = max(-lim.spin_torque_max_nm, min(lim.spin_torque_max_nm, brake))
        # the servos' torques about the gimbal frame's axes, as the actuator input is (docs/model.md 2.8)
        u[3 * i:3 * i + 3] = so3.rot_z(gimbal.joint_angles(Qi)[2]) @ (tau[0], tau[1], brake)
    return u


class PlantSim:
    """One vehicle alone: a fleet of one (the tests' and tools' stepping core)."""

    def __init__(self, cfg: PlantConfig, y0: NDArray[np.float64], rate_hz: float) -> None:
        self.fleet = FleetSim(cfg, np.asarray(y0, dtype=float)[None, :], rate_hz)
        self.cfg, self.P, self.dt, self.dt_ns, self.steps = cfg, self.fleet.P, self.fleet.dt, self.fleet.dt_ns, \
            self.fleet.steps
        self.y = self.fleet.Y[0]  # views: they follow the fleet's rows
        self.u_applied = self.fleet.U[0]
        self._stopped = np.ones(1, dtype=bool)

    @property
    def k(self) -> int:
        return self.fleet.k

    @property
    def t(self) -> float:
        return self.fleet.t

    @property
    def t_ns(self) -> int:
        return self.fleet.t_ns

    def step(self, u: NDArray[np.float64]) -> None:
        self.fleet.step(np.asarray(u, dtype=float)[None, :])

    def step_stopped(self) -> None:
        """One period with the rotors stopped: gimbal servos hold the VAs, propellers braked."""
        self.fleet.step(self.fleet.U, self._stopped)
