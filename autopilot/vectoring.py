"""The vectoring sliding-mode controller of one VA, (13)-(18), with the E1 kinematics.

Points VA i along q_i,d (in I_b) while driving its propeller to the commanded spin; treats the
VA as a separate rigid body whose interaction wrench with the base is estimated (18c).
Docs: docs/model.md "Vectoring controller".
"""

from __future__ import annotations

from autopilot.config import ControllerKernel, kernel_type
from tricopter_common import vec3 as v3
from tricopter_common.jit import kernel
from tricopter_common.layout import Y_Q, Y_VA0, Y_VA_STRIDE, Y_VA_W, Y_W


@kernel("(M3, V3, V3, V3, V3)")
def va_alpha(Qi, wi, w_b, bwd, bwd_dot):
    """(18b) with E1: m_alpha_i = Q_i^T b_w_d' - S(m_w_i) Q_i^T b_w_d + Q_i^T (b_w x b_w_d).

    The desired VA angular acceleration in I_i: d/dt of Q_i^T b_w_i,d along the true kinematics.
    """
    return v3.add(v3.sub(v3.mtv(Qi, bwd_dot), v3.cross(wi, v3.mtv(Qi, bwd))),
                  v3.mtv(Qi, v3.cross(w_b, bwd)))


@kernel("(M3, V3, V3, V3, V3, V3, V3, V3, C)", types={"C": kernel_type})
def vectoring_torque(Qi, wi, w_b, qd, bwd, bwd_dot, a_hat_b, Qt_gp, C):
    """^m u_i of (18a) for VA i.

    Qi: Q_i; wi: m_omega_i; w_b: b_omega; qd: b_q_i,d; bwd, bwd_dot: b_omega_i,d and its rate;
    a_hat_b: estimated acceleration of the VA CM in I_b; Qt_gp: Q^T g_p (model mass).
    """
    qi = v3.col(Qi, 2)
    psi = 1.0 - v3.dot(qi, qd)  # (13)
    c = v3.cross(qd, qi)
    eq = v3.mtv(Qi, c)  # (14)
    ew = v3.sub(wi, v3.mtv(Qi, bwd))  # (14)
    qi_dot = v3.cross(v3.sub(v3.mv(Qi, wi), w_b), qi)  # dq_i/dt in I_b (E1)
    qd_dot = v3.cross(bwd, qd)  # zero for the literal (11): b_w_d is along q_d
    # (15) with E1: d/dt Q_i^T y = Q_i^T (y' + b_w x y) - S(m_w_i) Q_i^T y
    eq_dot = v3.sub(v3.mtv(Qi, v3.add(v3.add(v3.cross(qd_dot, qi), v3.cross(qd, qi_dot)),
                                      v3.cross(w_b, c))), v3.cross(wi, eq))
    psi_dot = -(v3.dot(qi_dot, qd) + v3.dot(qi, qd_dot))
    alpha = va_alpha(Qi, wi, w_b, bwd, bwd_dot)  # (18b)
    lp = C.Lam + psi
    S = v3.add(v3.scale(lp, eq), v3.scale(C.eta, ew))  # (16)
    # (18c): f_i = J_p^-1 (Q_i^T (M_c + M_p) - m_w_i x J_p m_w_i)
    Jp = v3.m3(C.J_p)
    Mp = v3.scale(C.b_T * C.b_F * wi[2] * wi[2], qi)
    Mc = v3.cross(v3.scale(-C.d, qi), v3.sub(v3.scale(C.m_p, a_hat_b), Qt_gp))
    f = v3.mv(v3.m3(C.J_p_inv), v3.sub(v3.mtv(Qi, v3.add(Mc, Mp)), v3.cross(wi, v3.mv(Jp, wi))))
    # (18a) with E4 (psi_dot): u = J_p eta^-1 (eta alpha - eta f - psi' e_q - (Lam + psi) e_q' - gamma S)
    inner = v3.sub(v3.scale(C.eta, v3.sub(alpha, f)),
                   v3.add(v3.add(v3.scale(psi_dot, eq), v3.scale(lp, eq_dot)), v3.scale(C.gamma, S)))
    return v3.scale(1.0 / C.eta, v3.mv(Jp, inner)), psi


@kernel("(f8[::1], C, f8, f8[::1])", types={"C": kernel_type}, entry=True)
def va_hold_step(y, C: ControllerKernel, spin, u):
    """Vectoring only, for the ground: every VA points along the body's +e3 and spins at `spin`
    (rad/s, signed; 0 brakes the propellers). Used while disarmed (gimbals hold, rotors stopped)
    and armed idle (rotors at idle speed); no pose control."""
    Q = v3.quat_to_rot(v3.at4(y, Y_Q))
    w = v3.at3(y, Y_W)
    Qt_gp = v3.mtv(Q, (0.0, 0.0, -C.m_p * C.g))
    p = (0.0, 0.0, C.d)
    qd = (0.0, 0.0, 1.0)
    bwd = v3.scale(spin, qd)
    for i in range(3):
        o = Y_VA0 + Y_VA_STRIDE * i
        Qi = v3.quat_to_rot(v3.at4(y, o))
        wi = v3.at3(y, o + Y_VA_W)
        bp = (C.b_p[i, 0], C.b_p[i, 1], C.b_p[i, 2])
        a_hat = v3.add(v3.cross(w, v3.cross(w, bp)), v3.mv(Qi, v3.cross(wi, v3.cross(wi, p))))
        ui, _ = vectoring_torque(Qi, wi, w, qd, bwd, (0.0, 0.0, 0.0), a_hat, Qt_gp, C)
        c_phi, s_phi = v3.spin_phase(Qi)
        ui = v3.to_gimbal(c_phi, s_phi, ui)  # about the gimbal frame's axes (docs/model.md 2.8)
        u[3 * i] = ui[0]
        u[3 * i + 1] = ui[1]
        u[3 * i + 2] = ui[2]
