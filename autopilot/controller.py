"""The full-pose controller of Section III: pose errors, allocation and three vectoring loops.

One update, at the control rate, with zero-order hold on its output:
  1. errors (6)-(7) and reference accelerations (9) from the state and the reference;
  2. H (10) with each VA's desired acceleration from the previous update (one-sample delay: the
     allocation output's own derivative would otherwise be an algebraic loop);
  3. allocation (8) and the VA commands (11)-(12);
  4. the spin command's rate through a backward difference and a first-order low-pass;
  5. the vectoring torques (18a) per VA.

:func:`control_step` is the pure JIT kernel; :class:`TricopterController` is the pure object
around it (inputs in, commands out, no clock or transport).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from autopilot.allocation import VA_FREE, allocate, allocate_faulty, va_command
from autopilot.config import ControllerGains, ControllerKernel, kernel_type, pack_controller
from autopilot.kernels import FLIGHT, HOLD
from autopilot.pose import attitude_errors, h_base, h_va, reference_accelerations
from autopilot.two_rotor import attitude_torque, bounded, lost_rotor, tilted_reference, torque_first
from autopilot.vectoring import va_alpha, va_hold_step, vectoring_torque
from tricopter_common import jit
from tricopter_common import messages as msg
from tricopter_common import vec3 as v3
from tricopter_common.layout import (
    R_A,
    R_Q,
    R_V,
    R_W,
    R_W_DOT,
    R_X,
    REF_SIZE,  # noqa: F401  (re-exported: the length of ref)
    Y_Q,
    Y_V,
    Y_VA0,
    Y_VA_STRIDE,
    Y_VA_W,
    Y_W,
    Y_X,
)
from tricopter_common.params import VehicleParams

# Layout of the controller memory (between updates). MEM_VA_MODE: each VA's allocation mode
# (allocation.VA_FREE, VA_JAMMED, VA_LOST); MEM_VA_LOSS: the share of its rotor's thrust lost,
# which its spin command makes up for. Both are the fault detector's, set by the caller
# (TricopterController.set_faults) and zero for a healthy vehicle. MEM_TILT: on two rotors, the
# reference's angle about their line, whether it is set, and its lean toward level, set by the
# caller (TricopterController.set_lean; two_rotor.tilted_reference).
MEM_INIT, MEM_BWD, MEM_BWD_DOT, MEM_WD, MEM_WD_DOT, MEM_QD, MEM_VA_MODE, MEM_VA_LOSS = 0, 1, 10, 19, 22, 25, 34, 37
MEM_TILT = 40
MEM_SIZE = 43
# Layout of the diagnostic output: desired thrusts F_i,d (I_b), spin commands, q_i,d, Psi, |e_x|.
AUX_F, AUX_WD, AUX_QD, AUX_PSI, AUX_EX = 0, 9, 12, 21, 22
AUX_SIZE = 23
assert AUX_SIZE == msg.VIEW_AUX_SIZE  # the VIEW message carries aux whole


@jit.kernel("(f8[::1], f8[::1], C, f8[::1], f8, f8[::1], f8[::1])", types={"C": kernel_type}, entry=True)
def control_step(y, ref, C: ControllerKernel, mem, dt, u, aux):
    """One controller update: state y (34), reference ref (19) -> VA torques u (9) in place."""
    x = v3.at3(y, Y_X)
    Q = v3.quat_to_rot(v3.at4(y, Y_Q))
    v = v3.at3(y, Y_V)
    w = v3.at3(y, Y_W)
    p = (0.0, 0.0, C.d)
    o1, o2, o3 = Y_VA0, Y_VA0 + Y_VA_STRIDE, Y_VA0 + 2 * Y_VA_STRIDE  # the VA blocks
    Qis = (v3.quat_to_rot(v3.at4(y, o1)), v3.quat_to_rot(v3.at4(y, o2)), v3.quat_to_rot(v3.at4(y, o3)))
    wis = (v3.at3(y, o1 + Y_VA_W), v3.at3(y, o2 + Y_VA_W), v3.at3(y, o3 + Y_VA_W))
    A1 = v3.add(v3.mv(Qis[0], p), (C.b_p[0, 0], C.b_p[0, 1], C.b_p[0, 2]))
    A2 = v3.add(v3.mv(Qis[1], p), (C.b_p[1, 0], C.b_p[1, 1], C.b_p[1, 2]))
    A3 = v3.add(v3.mv(Qis[2], p), (C.b_p[2, 0], C.b_p[2, 1], C.b_p[2, 2]))
    As = (A1, A2, A3)
    m1, m2, m3 = mem[MEM_VA_MODE], mem[MEM_VA_MODE + 1], mem[MEM_VA_MODE + 2]
    lost = lost_rotor(m1, m2, m3)
    Aa, Ab = As[(lost + 1) % 3], As[(lost + 2) % 3]  # the two rotors left, when one is lost
    m_tot = C.m_b + 3.0 * C.m_p
    ex = v3.sub(x, v3.at3(ref, R_X))
    ev = v3.sub(v, v3.at3(ref, R_V))
    Qd = v3.quat_to_rot(v3.at4(ref, R_Q))
    if lost >= 0:  # on two rotors the attitude holds the position along n_t (docs/faults.md)
        Qd = tilted_reference(Q, Qd, Aa, Ab, C.b_T, ex, ev, v3.at3(ref, R_A), m_tot, C.g, mem, MEM_TILT)
    wd = v3.at3(ref, R_W)
    eQ, ew, psi, E = attitude_errors(Q, Qd, w, wd)  # (6)-(7)
    vr, wr = reference_accelerations(ex, ev, v3.at3(ref, R_A), eQ, ew, C)  # (9)
    if lost >= 0:
        vr = bounded(vr)
        wr = attitude_torque(eQ, ew, C.K_Q, C.K_w)
    J = v3.m3(C.J)
    Jp = v3.m3(C.J_p)
    Qt_gp = v3.mtv(Q, (0.0, 0.0, -C.m_p * C.g))  # Q^T g_p
    H = h_base(w, E, wd, v3.at3(ref, R_W_DOT), J)  # (10)
    for i in range(3):
        alpha = va_alpha(Qis[i], wis[i], w, v3.at3(mem, MEM_BWD + 3 * i), v3.at3(mem, MEM_BWD_DOT + 3 * i))
        H = v3.add(H, h_va(Qis[i], wis[i], alpha, As[i], Qt_gp, Jp))
    # (8): w = [Q^T (m_b v_r' - g_S); w_r' - H], g_S = -(m_b + 3 m_p) g E3
    w_top = v3.mtv(Q, v3.add(v3.scale(C.m_b, vr), (0.0, 0.0, m_tot * C.g)))
    w_bot = v3.sub(wr, H)
    if lost >= 0:  # the torque first: the force along n_t is the torque's
        w_top = torque_first(Aa, Ab, C.b_T, w_top, w_bot)
    if m1 == VA_FREE and m2 == VA_FREE and m3 == VA_FREE:
        Fs = allocate(A1, A2, A3, C.b_T, w_top, w_bot)
    else:  # on the actuators left (docs/faults.md "Reallocation")
        Fs = allocate_faulty(A1, A2, A3, C.b_T, w_top, w_bot, v3.col(Qis[0], 2), v3.col(Qis[1], 2),
                             v3.col(Qis[2], 2), m1, m2, m3)
    first = mem[MEM_INIT] == 0.0
    vr_b = v3.mtv(Q, vr)
    for i in range(3):
        F = Fs[i]
        qfb = v3.col(Qis[i], 2) if first else v3.at3(mem, MEM_QD + 3 * i)
        # (11)-(12); a rotor that lost a share of its thrust spins faster for the same F
        qd, wdi = va_command(F, C.b_F * (1.0 - min(mem[MEM_VA_LOSS + i], 0.9)), C.spin_sign, qfb)
        # spin-command rate: backward difference through a first-order low-pass
        if first:
            wdot = 0.0
        else:
            raw = (wdi - mem[MEM_WD + i]) / dt
            wdot = mem[MEM_WD_DOT + i] + dt / (C.tau_spin + dt) * (raw - mem[MEM_WD_DOT + i])
        bwd = v3.scale(wdi, qd)  # b_w_i,d = Q_i,d m_w_i,d, literal (11): along q_i,d
        bwd_dot = v3.scale(wdot, qd)
        bp = (C.b_p[i, 0], C.b_p[i, 1], C.b_p[i, 2])
        # estimated VA CM acceleration, I_b: commanded base acceleration + centripetal terms of (A2)
        a_hat = v3.add(vr_b, v3.add(v3.cross(w, v3.cross(w, bp)),
                                    v3.mv(Qis[i], v3.cross(wis[i], v3.cross(wis[i], p)))))
        ui, _ = vectoring_torque(Qis[i], wis[i], w, qd, bwd, bwd_dot, a_hat, Qt_gp, C)
        # about the gimbal frame's axes, what the VA's motors apply: the input's spin phase drops
        # out (docs/model.md 2.8), so a state rebuilt from the encoders gives the same torque
        c_phi, s_phi = v3.spin_phase(Qis[i])
        ui = v3.to_gimbal(c_phi, s_phi, ui)
        for a in range(3):
            u[3 * i + a] = ui[a]
            mem[MEM_BWD + 3 * i + a] = bwd[a]
            mem[MEM_BWD_DOT + 3 * i + a] = bwd_dot[a]
            mem[MEM_QD + 3 * i + a] = qd[a]
            aux[AUX_F + 3 * i + a] = F[a]
            aux[AUX_QD + 3 * i + a] = qd[a]
        mem[MEM_WD + i] = wdi
        mem[MEM_WD_DOT + i] = wdot
        aux[AUX_WD + i] = wdi
    mem[MEM_INIT] = 1.0
    aux[AUX_PSI] = psi
    aux[AUX_EX] = v3.norm(ex)


class TricopterController:
    """Pure controller object: ``update(y, ref) -> u`` at a fixed period with zero-order hold.

    Holds the autopilot's model (separate from the plant's truth), the gains and the memory of the
    previous update. No clock, no transport.
    """

    def __init__(self, model: VehicleParams, gains: ControllerGains | None = None,
                 rate_hz: float = 1000.0) -> None:
        if not (np.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"rate_hz: must be finite and > 0, got {rate_hz}")
        self.model = model
        self.gains = gains or ControllerGains()
        self.rate_hz = float(rate_hz)
        self.dt = 1.0 / self.rate_hz
        self.kernel = pack_controller(model, self.gains)
        self.mem = np.zeros(MEM_SIZE)
        self._modes = np.zeros(3)  # set_faults()
        self._loss = np.zeros(3)
        self._faulty = False  # any mode or loss set: the ground hold's reset writes them back
        self.aux = np.zeros(AUX_SIZE)
        self.u = np.zeros(9)
        self._step = self._hold = None  # the kernels' entry points, once loaded (jit.entry)

    def reset(self) -> None:
        self.mem[:] = 0.0
        self._write_faults()

    def set_faults(self, modes: NDArray[np.float64], loss: NDArray[np.float64]) -> None:
        """Each VA's allocation mode (allocation.VA_FREE, VA_JAMMED, VA_LOST) and the share of its
        rotor's thrust lost, from the fault detector; kept across :meth:`reset` and the ground hold."""
        self._modes[:] = modes
        self._loss[:] = np.clip(loss, 0.0, 1.0)
        self._faulty = bool(self._modes.any() or self._loss.any())
        self.mem[MEM_VA_MODE:MEM_VA_MODE + 3] = self._modes
        self.mem[MEM_VA_LOSS:MEM_VA_LOSS + 3] = self._loss

    def set_lean(self, lean_rad: float) -> None:
        """On two rotors: lean the edge-on attitude toward level by this much [rad] (a touchdown)."""
        self.mem[MEM_TILT + 2] = lean_rad

    def _write_faults(self) -> None:
        if self._faulty:  # (the resets zero the memory; healthy, that is all)
            self.mem[MEM_VA_MODE:MEM_VA_MODE + 3] = self._modes
            self.mem[MEM_VA_LOSS:MEM_VA_LOSS + 3] = self._loss

    @staticmethod
    def warm_up() -> None:
        """Load (or compile) every controller kernel now (autopilot/kernels.py)."""
        from autopilot.kernels import ALL

        jit.load(ALL)

    def set_gains(self, gains: ControllerGains) -> None:
        self.gains = gains
        self.kernel = pack_controller(self.model, gains)

    def update(self, y: NDArray[np.float64], ref: NDArray[np.float64]) -> NDArray[np.float64]:
        """VA torques (9,) for state y (34,) and reference ref (19,). Returns an internal buffer."""
        if self._step is None and jit.loaded(FLIGHT):
            self._step = jit.entry(control_step)
        if self._step is not None and _is_vector(y) and _is_vector(ref):  # the declared types: no dispatch
            self._step(y, ref, self.kernel, self.mem, self.dt, self.u, self.aux)
        else:  # numba's dispatch: it refuses other types (and kernels not loaded yet)
            control_step(y, ref, self.kernel, self.mem, self.dt, self.u, self.aux)
        return self.u

    def hold_vas(self, y: NDArray[np.float64], spin_rad_s: float) -> NDArray[np.float64]:
        """Ground use: VAs held along body +e3, propellers at spin_rad_s (signed). Resets the
        pose loop's memory, so the next update() starts afresh."""
        self.mem[:] = 0.0
        self._write_faults()
        if self._hold is None and jit.loaded(HOLD):
            self._hold = jit.entry(va_hold_step)
        if self._hold is not None and _is_vector(y) and type(spin_rad_s) is float:
            self._hold(y, self.kernel, spin_rad_s, self.u)
        else:
            va_hold_step(y, self.kernel, spin_rad_s, self.u)
        return self.u


_F8 = np.dtype(np.float64)
_STRIDES = (8,)


def _is_vector(a: object) -> bool:
    """Is ``a`` of the kernels' f8[::1] type (a writable, C-contiguous float64 vector)?"""
    # strides (8,): one dimension, contiguous; the dtype singleton is what every float64 array carries
    return type(a) is np.ndarray and a.strides == _STRIDES and a.dtype is _F8 and a.flags.writeable

