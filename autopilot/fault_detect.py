"""Actuator fault detection: a jammed VA or a lost rotor, from the mismatch between what the
controller commanded and how the vehicle moved. Pure: the state flown on, the torques of the last
period and the controller's pointing commands in; the mismatches' ages out.

- **A jammed VA** does not follow its pointing command: its pointing error is above FD_VA_ERR
  while its rotor axis does not turn in the base (below 2 rad/s, from the encoders, low-passed). Healthy,
  the VA loop (Lambda, eta: a bandwidth of 600 rad/s) keeps the rotor axis q_i on the
  allocation's q_i,d within a fraction of a degree, a 180 deg swing takes ~25 ms even at the
  gimbal torque limit, and a VA that lags a fast command (GNSS noise, a force setpoint's step) is
  turning to catch it: a lag is not a jam. A jam that the commands never ask to move (a steady hover at the
  jammed angle) makes none, and needs none: the VA is where it is wanted. Nor is a rotor asked
  for less than a quarter of its hover thrust checked: its direction is then loose (a touchdown).
- **A lost rotor** (a share L of its thrust gone) shows on its spin axis, where the VA's dynamics
  (1b) are exact and known: J_p3 w_i3' = u_i3 + b_T f_i, with f_i = (1 - L) b_F w_i3^2 (the
  pivot offset p and the gyroscopic term have no e3 component for an axisymmetric rotor). Over a
  window of FD_WINDOW_S the estimate is

      L = 1 - (J_p3 (w_i3(t) - w_i3(t - T)) - sum u_i3 dt) / (b_T b_F sum w_i3^2 dt),

  and L above FD_ROT_LOSS is a mismatch. With the model's errors (Section V: 3.3 % on b_F and
  b_T) a healthy rotor reads L within a few percent; on sensors the ESC's noise over 50 ms adds
  about 1 % (docs/faults.md).

The 1 kHz loop only adds each period's spin, torque and squared spin to block sums (~2 us); the
checks run once a block of FD_BLOCK periods (100 Hz), on the blocks of the window. A mismatch's
age is how long it has lasted; once it passes FD_TIME the fault is latched (its age
keeps growing) until the vehicle disarms: the failsafe table (autopilot/failsafe.py, ACTUATOR)
takes the action. Only armed and in the air, with the rotor spinning (|w_i3| > 20 rad/s). At the
spin limit MOT_W_MAX a torque driving the rotor faster is cut by the motor, and counted as zero.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from autopilot.allocation import VA_FREE, VA_JAMMED, VA_LOST
from autopilot.controller import AUX_F, AUX_QD
from autopilot.params import ParamStore
from tricopter_common.layout import N_VA, va_q, va_w
from tricopter_common.params import VehicleParams

FD_WINDOW_S = 0.05
FD_BLOCK = 10  # periods per evaluation: the checks run at 100 Hz, each period only adds to sums
SPIN_MIN_RAD_S = 20.0
# a rotor axis turning slower than this in the base (low-passed over RATE_TAU_S: the encoders'
# 14-bit steps, differentiated, are 0.4 rad/s of noise) is not moving; one lagging its command by
# FD_VA_ERR turns at tens of rad/s (the loop's 600 rad/s bandwidth times the lag)
STILL_RAD_S = 2.0
RATE_TAU_S = 0.02
THRUST_MIN_SHARE = 0.25  # of a rotor's hover share: below it the pointing command is not checked
SPIN_LIMIT_BAND_RAD_S = 0.5  # within this of MOT_W_MAX a drive torque counts as cut, as the plant cuts it


class ActuatorFault(enum.IntFlag):
    """The detected faults, as bits of STATUS ``act_faults``."""

    VA1_JAM = 1
    VA2_JAM = 2
    VA3_JAM = 4
    ROTOR1_LOSS = 8
    ROTOR2_LOSS = 16
    ROTOR3_LOSS = 32


JAM = (ActuatorFault.VA1_JAM, ActuatorFault.VA2_JAM, ActuatorFault.VA3_JAM)
LOSS = (ActuatorFault.ROTOR1_LOSS, ActuatorFault.ROTOR2_LOSS, ActuatorFault.ROTOR3_LOSS)
# A rotor that lost this share of its thrust or more is flown as lost, on the two others
# (docs/faults.md "Two rotors"): its hover share would need 1/sqrt(1 - 0.6) = 1.58 times the hover
# spin, 168 rad/s against MOT_W_MAX = 170, and nothing left to control with (a smaller loss is
# made up by the spin). Between 60 and 80 %, flown on three, the rotor sat at MOT_W_MAX and the
# vehicle swung by 50-70 deg and landed inverted.
LOST_FROM = 0.6


def allocation_faults(latched: ActuatorFault, loss: NDArray[np.float64]) -> tuple[NDArray[np.float64],
                                                                                 NDArray[np.float64]]:
    """What the allocation flies on (TricopterController.set_faults): each VA's mode and the share
    of its thrust lost, from the detected faults and the loss estimates at their detection."""
    modes = np.full(N_VA, VA_FREE)
    share = np.zeros(N_VA)
    for i in range(N_VA):
        if latched & LOSS[i]:
            share[i] = min(max(float(loss[i]), 0.0), 1.0) if math.isfinite(loss[i]) else 1.0
            if share[i] >= LOST_FROM:
                modes[i], share[i] = VA_LOST, 0.0
        if latched & JAM[i] and modes[i] != VA_LOST:
            modes[i] = VA_JAMMED
    return modes, share
ROTOR_FAULTS = ActuatorFault.ROTOR1_LOSS | ActuatorFault.ROTOR2_LOSS | ActuatorFault.ROTOR3_LOSS


@dataclass(frozen=True)
class Detection:
    fault: ActuatorFault
    t_s: float  # when the mismatch began (simulated)
    text: str


class FaultDetector:
    """Per period: :meth:`update` with the state, the torques applied over the last period and
    the controller's pointing commands of that period; :attr:`latched` the faults declared."""

    def __init__(self, model: VehicleParams, params: ParamStore, rate_hz: float) -> None:
        self.p = params
        self.dt = 1.0 / rate_hz
        self.nb = max(2, int(round(FD_WINDOW_S * rate_hz / FD_BLOCK)))  # blocks in a window
        self.J3 = float(model.J_p[2, 2])
        self.bTbF = float(model.b_T * model.b_F)
        # a rotor's desired thrust below this leaves its direction loose (a touchdown asks for none)
        self.f_min = THRUST_MIN_SHARE * (model.m_b + 3 * model.m_p) * model.g / 3
        self._w3_at = [va_w(i).start + 2 for i in range(N_VA)]
        self._q_at = [va_q(i).start for i in range(N_VA)]
        self.w_max_scale = 1.0  # the rotors' top speed at the battery's voltage, a fraction of MOT_W_MAX (the core's)
        self._reset()

    def _reset(self) -> None:
        self.latched = ActuatorFault(0)
        self._onset: dict[ActuatorFault, float] = {}
        self._restart()
        self.loss = np.full(N_VA, math.nan)  # the last estimates, for the status and the tests
        self.va_err_deg = np.zeros(N_VA)
        self.va_rate = np.zeros(N_VA)  # how fast each rotor axis turns in the base [rad/s], low-passed

    def _restart(self) -> None:
        """The window starts again (a landing, a hold on the ground, a disarm)."""
        self._k = 0  # periods in the current block
        self._u3 = [0.0] * N_VA  # the block's sums: u3 dt, w3^2 dt
        self._w2 = [0.0] * N_VA
        # per block, oldest first: (w3 at its start, sum u3 dt, sum w3^2 dt) per rotor
        self._blocks: list[tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]] = []
        self._w_start: tuple[float, ...] | None = None
        self._q_prev: list[tuple[float, float, float]] | None = None

    def disarmed(self) -> None:
        """On the ground, disarmed: every latch and window cleared."""
        if self.latched or self._blocks or self._k:
            self._reset()

    def update(self, t: float, y: NDArray[np.float64], u_prev: NDArray[np.float64],
               aux_prev: NDArray[np.float64], flying: bool) -> list[Detection]:
        """The faults declared now (their mismatch has lasted FD_TIME)."""
        if not flying:
            if self._k or self._blocks:
                self._restart()
                self._onset = {f: t0 for f, t0 in self._onset.items() if self.latched & f}
            return []
        w3 = [float(y[a]) for a in self._w3_at]
        if self._w_start is None:  # the first sample: the window's start (its torques came before it)
            self._w_start = tuple(w3)
            return []
        w_max = self.p["MOT_W_MAX"]
        # below it, the top speed the battery's voltage allows (set by the core): there the motor's drive
        # is at most the propeller's drag at that speed (plant/fleet.py _top_speed_cut), known to within
        # the voltage's change since the reading (1 % of the speed)
        w_top = w_max * self.w_max_scale
        band_top = SPIN_LIMIT_BAND_RAD_S + 0.01 * w_top
        u_top = self.bTbF * w_top * w_top
        dt = self.dt
        for i in range(N_VA):
            u3 = float(u_prev[3 * i + 2])
            if abs(w3[i]) >= w_max - SPIN_LIMIT_BAND_RAD_S and u3 * w3[i] > 0.0:
                u3 = 0.0  # the motor cannot drive it past its top speed: the plant cuts that torque
            elif w_top < w_max and abs(w3[i]) >= w_top - band_top and u3 * w3[i] > 0.0 and abs(u3) > u_top:
                u3 = math.copysign(u_top, u3)
            self._u3[i] += u3 * dt  # the torque of the period before this sample
            self._w2[i] += w3[i] * w3[i] * dt
        self._k += 1
        if self._k < FD_BLOCK:
            return []
        self._blocks.append((self._w_start, tuple(self._u3), tuple(self._w2)))
        if len(self._blocks) > self.nb:
            del self._blocks[0]
        self._k, self._u3, self._w2, self._w_start = 0, [0.0] * N_VA, [0.0] * N_VA, tuple(w3)
        return self._check(t, y, w3, aux_prev)

    def _check(self, t: float, y: NDArray[np.float64], w3: list[float],
               aux_prev: NDArray[np.float64]) -> list[Detection]:
        """Once a block: both mismatches of each rotor, then their persistence."""
        mism: dict[ActuatorFault, str] = {}
        q_now = []
        a = min(1.0, FD_BLOCK * self.dt / RATE_TAU_S)
        for i in range(N_VA):
            qw, qx, qy, qz = (float(v) for v in y[self._q_at[i]:self._q_at[i] + 4])
            q = (2.0 * (qx * qz + qw * qy), 2.0 * (qy * qz - qw * qx), 1.0 - 2.0 * (qx * qx + qy * qy))  # R_i e3
            q_now.append(q)
            o = AUX_QD + 3 * i
            qd = (float(aux_prev[o]), float(aux_prev[o + 1]), float(aux_prev[o + 2]))
            nq = math.sqrt(qd[0] ** 2 + qd[1] ** 2 + qd[2] ** 2)
            f = AUX_F + 3 * i
            f_d = math.sqrt(float(aux_prev[f]) ** 2 + float(aux_prev[f + 1]) ** 2 + float(aux_prev[f + 2]) ** 2)
            if self._q_prev is not None:
                # how fast the rotor axis turns in the base: from the encoders alone (an estimate's VA
                # rates mix the 100 rad/s spin into their transverse axes at its attitude's error)
                p = self._q_prev[i]
                turn = math.dist(q, p) / (FD_BLOCK * self.dt)
                self.va_rate[i] += a * (turn - self.va_rate[i])
            if nq > 0.5 and f_d > self.f_min:  # the controller's command (unit) of a real thrust, not a hold
                c = (q[0] * qd[0] + q[1] * qd[1] + q[2] * qd[2]) / nq
                self.va_err_deg[i] = math.degrees(math.acos(max(-1.0, min(1.0, c))))
                if self.va_err_deg[i] > self.p["FD_VA_ERR"] and self.va_rate[i] < STILL_RAD_S \
                        and self._q_prev is not None:
                    mism[JAM[i]] = f"VA {i + 1} jammed: {self.va_err_deg[i]:.1f} deg off its pointing"
            if len(self._blocks) == self.nb:  # a full window: from the first block's start to now
                w_old = self._blocks[0][0][i]
                if min(abs(w3[i]), abs(w_old)) > SPIN_MIN_RAD_S:
                    s_u = sum(b[1][i] for b in self._blocks)
                    aero = self.bTbF * sum(b[2][i] for b in self._blocks)
                    self.loss[i] = 1.0 - (self.J3 * (w3[i] - w_old) - s_u) / aero
                    if self.loss[i] > self.p["FD_ROT_LOSS"]:
                        mism[LOSS[i]] = f"rotor {i + 1} lost {100 * min(self.loss[i], 1.0):.0f} % of its thrust"
        self._q_prev = q_now
        out: list[Detection] = []
        for f in (*JAM, *LOSS):
            if f in mism:
                t0 = self._onset.setdefault(f, t)
                if not self.latched & f and t - t0 >= self.p["FD_TIME"]:
                    self.latched |= f
                    out.append(Detection(f, t0, mism[f]))
            elif not self.latched & f:
                self._onset.pop(f, None)
        return out

    def age(self, t: float) -> float | None:
        """The failsafe's input: how long the oldest latched fault's mismatch has lasted (None: none)."""
        if not self.latched:
            return None
        return t - min(t0 for f, t0 in self._onset.items() if self.latched & f)
