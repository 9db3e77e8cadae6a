"""The multibody equations of motion: base + three vectoring apparatuses (Section II).

Newton-Euler (1a)-(4c) with the corrected VA kinematics (paper-notes E1,
dQ_i/dt = Q_i S(m_omega_i) - S(b_omega) Q_i) and the constraint forces F_c,i eliminated. With the
generalised speeds nu = [v; b_omega; m_omega_1; m_omega_2; m_omega_3] this gives

    M(Q, Q_i) nu_dot = r(t, y, u)                           (our form of eq. (5), see docs/model.md)

with a symmetric positive-definite mass matrix of arrow structure: the 6x6 base block couples to
each VA's 3x3 block, and the VA blocks M_ii = J_p - m_p S(p)^2 are constant. The printed (A5) is
not used (errata E2, E3). We solve by block elimination (Schur complement on the base block), so
one derivative costs a 6x6 Cholesky and a few 3x3 products on register tuples, plus five small
scratch arrays.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import numba
import numpy as np
from numpy.typing import NDArray

from plant.wind import WindTable, build_wind_table, wind_velocity_w
from tricopter_common import vec3 as v3
from tricopter_common.jit import kernel
from tricopter_common.layout import Y_Q, Y_V, Y_VA0, Y_VA_STRIDE, Y_VA_W, Y_W, Y_X
from tricopter_common.params import PlantConfig


class PlantKernel(NamedTuple):
    """PlantConfig packed for the JIT kernels (all SI)."""

    m_b: float
    m_p: float
    d: float
    b_F: float
    b_T: float
    g: float
    rho: float
    J: NDArray[np.float64]
    J_p: NDArray[np.float64]
    Mii_inv: NDArray[np.float64]  # (J_p - m_p S(p)^2)^-1, constant
    b_p: NDArray[np.float64]  # (3, 3)
    lim_on: bool
    tau_gimbal: float
    tau_spin: float
    w_max: float
    contact_on: bool
    k_c: float
    c_c: float
    mu: float
    v_eps: float
    z_ground: float
    feet_b: NDArray[np.float64]  # (n, 3)
    cda: NDArray[np.float64]  # (3,)
    r_cp: NDArray[np.float64]  # (3,)
    wind: WindTable
    # each rotor's thrust (and with it its propeller torque b_T f_i) as a fraction of b_F's: 1
    # healthy, 0 lost (plant/faults.py); a fleet's vehicles each set theirs (integrator.advance_fleet)
    rotor_k: NDArray[np.float64]


def pack_plant(cfg: PlantConfig) -> PlantKernel:
    """The kernels' copy of the configuration: floats, bools and writable C-contiguous arrays, so
    every configuration packs to the same numba type (:func:`kernel_type`)."""
    vp = cfg.vehicle
    s_p = np.array([[0.0, -vp.d, 0.0], [vp.d, 0.0, 0.0], [0.0, 0.0, 0.0]])
    m_ii = vp.J_p - vp.m_p * s_p @ s_p
    lim, con = cfg.limits, cfg.contact
    a = functools.partial(np.array, dtype=float)  # a writable copy
    return PlantKernel(
        float(vp.m_b), float(vp.m_p), float(vp.d), float(vp.b_F), float(vp.b_T), float(vp.g), float(vp.rho),
        a(vp.J), a(vp.J_p), np.linalg.inv(m_ii), a(vp.b_p), bool(lim.enabled), float(lim.gimbal_torque_max_nm),
        float(lim.spin_torque_max_nm), float(lim.rotor_speed_max_rad_s), bool(con.enabled), float(con.stiffness_n_m),
        float(con.damping_n_s_m), float(con.friction_mu), float(con.v_eps_m_s), float(con.ground_z_m), a(con.feet_b),
        a(cfg.wind.cda_m2), a(cfg.wind.r_cp_b_m), build_wind_table(cfg.wind), np.ones(3),
    )


@functools.cache
def kernel_type() -> numba.types.Type:
    """The numba type of a PlantKernel (the kernels' signatures)."""
    from tricopter_common.params import sitl_plant

    return numba.typeof(pack_plant(sitl_plant()))


@kernel("(i8, f8[::1], f8[::1], b1, f8, f8, f8)")
def saturate_va(i, u, y, lim_on, tau_gimbal, tau_spin, w_max):
    """Actuator limits on VA i's commanded torque (returned unchanged unless lim_on).

    Scalars, not the PlantKernel: passing the whole struct per call costs a copy.
    """
    u0, u1, u2 = u[3 * i], u[3 * i + 1], u[3 * i + 2]
    if lim_on:
        u0 = min(max(u0, -tau_gimbal), tau_gimbal)
        u1 = min(max(u1, -tau_gimbal), tau_gimbal)
        u2 = min(max(u2, -tau_spin), tau_spin)
        w3 = y[Y_VA0 + Y_VA_STRIDE * i + Y_VA_W + 2]  # the spin, m_omega_i . e3
        if abs(w3) >= w_max and u2 * w3 > 0.0:  # the motor cannot drive past its top speed
            u2 = 0.0
    return (u0, u1, u2)


@kernel("(i8, f8, f8[::1], b1, f8)")
def spin_cutoff(i, u2, y, lim_on, w_max):
    """VA i's spin torque u2 with the motor's top speed: a drive torque that would spin the rotor
    up past w_max is cut (evaluated at every derivative, as the speed changes within a period)."""
    if lim_on:
        w3 = y[Y_VA0 + Y_VA_STRIDE * i + Y_VA_W + 2]
        if abs(w3) >= w_max and u2 * w3 > 0.0:
            return 0.0
    return u2


@kernel("(f8[::1], f8[::1], P, f8[::1])", types={"P": kernel_type}, lazy=True)
def saturate_input(u, y, P: PlantKernel, out):
    """Actuator limits applied to all nine commanded VA torques, into out."""
    for i in range(3):
        ui = saturate_va(i, u, y, P.lim_on, P.tau_gimbal, P.tau_spin, P.w_max)
        out[3 * i] = ui[0]
        out[3 * i + 1] = ui[1]
        out[3 * i + 2] = ui[2]


@kernel("(V3, M3, V3, f8, f8[::1], f8[::1])")
def wind_loads_b(wind_w, Q, v, rho, cda, r_cp):
    """Drag of the air-relative velocity in body axes: F_D, M_D of (4a)-(4b), docs/model.md "Wind"."""
    vr = v3.mtv(Q, v3.sub(wind_w, v))
    k = 0.5 * rho * v3.norm(vr)
    F = (k * cda[0] * vr[0], k * cda[1] * vr[1], k * cda[2] * vr[2])
    return F, v3.cross((r_cp[0], r_cp[1], r_cp[2]), F)


@kernel("(V3, M3, V3, V3, P)", types={"P": kernel_type})
def contact_loads(x, Q, v, w_b, P: PlantKernel):
    """Penalty ground contact: world force and body moment about the base CM from all feet.

    Called only when P.contact_on (the struct is passed by value, so callers skip the call).
    """
    F = (0.0, 0.0, 0.0)
    M = (0.0, 0.0, 0.0)
    for k in range(P.feet_b.shape[0]):
        fb = v3.row(P.feet_b, k)
        pw = v3.add(x, v3.mv(Q, fb))
        depth = P.z_ground - pw[2]
        if depth <= 0.0:
            continue
        vw = v3.add(v, v3.mv(Q, v3.cross(w_b, fb)))
        fn = P.k_c * depth - P.c_c * vw[2]
        if fn <= 0.0:
            continue
        vt = math.sqrt(vw[0] * vw[0] + vw[1] * vw[1])
        ft = 0.0
        if vt > 1e-12:
            ft = -P.mu * fn * math.tanh(vt / P.v_eps) / vt
        Fk = (ft * vw[0], ft * vw[1], fn)
        F = v3.add(F, Fk)
        M = v3.add(M, v3.cross(fb, v3.mtv(Q, Fk)))
    return F, M


@kernel("(f8[::1], f8[::1], P, V3, f8[::1])", types={"P": kernel_type})
def derivative_w(y, u, P: PlantKernel, wind_w, dy):
    """dy/dt of the plant state (tricopter_common/layout.py) for VA torques u (9,) and wind velocity wind_w.

    Implements (1a)-(4c) through the generalised-speed form of docs/model.md: translational and
    rotational Newton-Euler of the base and each VA with the pivot constraint F_c,i (3a)
    eliminated, thrust f_i = b_F (m_omega_i . e3)^2 along e_i3 (Table I), propeller torque
    b_T F_p,i (2), wind wrench on the base and optional ground contact.
    """
    x = v3.at3(y, Y_X)
    qb = v3.at4(y, Y_Q)
    v = v3.at3(y, Y_V)
    w = v3.at3(y, Y_W)
    Q = v3.quat_to_rot(qb)
    J = v3.m3(P.J)
    Jp = v3.m3(P.J_p)
    N = v3.m3(P.Mii_inv)
    mp = P.m_p
    p = (0.0, 0.0, P.d)
    Sp = v3.hat(p)
    m_tot = P.m_b + 3.0 * mp

    FD, MD = wind_loads_b(wind_w, Q, v, P.rho, P.cda, P.r_cp)
    Fc = (0.0, 0.0, 0.0)
    Mc = (0.0, 0.0, 0.0)
    if P.contact_on:
        Fc, Mc = contact_loads(x, Q, v, w, P)

    # Right-hand side r = generalised forces - velocity-product terms.
    g_p_b = v3.mtv(Q, (0.0, 0.0, -mp * P.g))  # Q^T g_p
    rv = v3.add((0.0, 0.0, -P.m_b * P.g), v3.add(v3.mv(Q, FD), Fc))  # g_b + Q F_D + contact
    rw = v3.add(v3.cross(v3.mv(J, w), w), v3.add(MD, Mc))  # -w x J w + M_D + contact
    sum_bp = (0.0, 0.0, 0.0)
    K = np.empty((6, 6))
    rhs = np.empty(6)
    Sigma_Sbp2 = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    r_va = np.empty((3, 3))
    # Schur complement accumulators: K_vv, K_vw, K_ww and rhs
    Kvv = ((m_tot, 0.0, 0.0), (0.0, m_tot, 0.0), (0.0, 0.0, m_tot))
    Kvw = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    Kww = J
    Tst = np.empty((3, 3, 3))  # T_i = -m_p R_i S(p) per VA (world), for back-substitution
    Wst = np.empty((3, 3, 3))  # W_i = -m_p S(b_p_i) Q_i S(p)
    for i in range(3):
        o = Y_VA0 + Y_VA_STRIDE * i
        Qi = v3.quat_to_rot(v3.at4(y, o))
        wi = v3.at3(y, o + Y_VA_W)
        bp = v3.row(P.b_p, i)
        # u: the period's torques, limited about the gimbal axes and turned into I_i at its start
        # (integrator.gimbal_to_va); here only the motor's top speed, which changes within it
        ui = (u[3 * i], u[3 * i + 1], spin_cutoff(i, u[3 * i + 2], y, P.lim_on, P.w_max))
        sum_bp = v3.add(sum_bp, bp)
        Sb = v3.hat(bp)
        Sigma_Sbp2 = v3.madd(Sigma_Sbp2, v3.mm(Sb, Sb))
        f_i = P.b_F * P.rotor_k[i] * wi[2] * wi[2]
        qi = v3.col(Qi, 2)
        # velocity-product acceleration of the VA CM, base frame (from d/dt of v_i, eq. (A2))
        c_b = v3.add(v3.cross(w, v3.cross(w, bp)), v3.mv(Qi, v3.cross(wi, v3.cross(wi, p))))
        # forces on VA i except the constraint, base frame: Q^T g_p + F_p,i - m_p c_i
        G = v3.add(g_p_b, v3.sub(v3.scale(f_i, qi), v3.scale(mp, c_b)))
        rv = v3.add(rv, v3.mv(Q, G))
        rw = v3.add(rw, v3.add(v3.cross(bp, G), v3.scale(-1.0, v3.mv(Qi, ui))))  # (4b): -Q_i u_i
        # (1b): u_i + b_T f_i e3 - w_i x J_p w_i + p x Q_i^T G
        ri = v3.add(v3.add(ui, (0.0, 0.0, P.b_T * f_i)),
                    v3.sub(v3.cross(p, v3.mtv(Qi, G)), v3.cross(wi, v3.mv(Jp, wi))))
        T = v3.mscale(-mp, v3.mm(v3.mm(Q, Qi), Sp))
        Wm = v3.mscale(-mp, v3.mm(Sb, v3.mm(Qi, Sp)))
        TN = v3.mm(T, N)
        WN = v3.mm(Wm, N)
        Kvv = v3.msub(Kvv, v3.mm(TN, v3.transpose(T)))
        Kvw = v3.msub(Kvw, v3.mm(TN, v3.transpose(Wm)))
        Kww = v3.msub(Kww, v3.mm(WN, v3.transpose(Wm)))
        rv = v3.sub(rv, v3.mv(TN, ri))
        rw = v3.sub(rw, v3.mv(WN, ri))
        for a in range(3):
            r_va[i, a] = ri[a]
            for b in range(3):
                Tst[i, a, b] = T[a][b]
                Wst[i, a, b] = Wm[a][b]
        # quaternion kinematics: (1c) corrected, E1: dQ_i = Q_i S(w_i) - S(b_w) Q_i
        qd1 = v3.quat_rate_right(v3.at4(y, o), wi)
        qd2 = v3.quat_rate_left(v3.at4(y, o), w)
        for a in range(4):
            dy[o + a] = qd1[a] - qd2[a]
    # M_vw = -m_p Q S(sum b_p), M_ww = J - m_p sum S(b_p)^2 (added to the Schur accumulators)
    Kvw = v3.madd(Kvw, v3.mscale(-mp, v3.mm(Q, v3.hat(sum_bp))))
    Kww = v3.msub(Kww, v3.mscale(mp, Sigma_Sbp2))
    for a in range(3):
        rhs[a] = rv[a]
        rhs[3 + a] = rw[a]
        for b in range(3):
            K[a, b] = Kvv[a][b]
            K[a, 3 + b] = Kvw[a][b]
            K[3 + a, b] = Kvw[b][a]
            K[3 + a, 3 + b] = Kww[a][b]
    v3.chol_solve6(K, rhs)
    vdot = (rhs[0], rhs[1], rhs[2])
    wdot = (rhs[3], rhs[4], rhs[5])
    for i in range(3):
        o = Y_VA0 + Y_VA_STRIDE * i + Y_VA_W
        ri = (r_va[i, 0] - (Tst[i, 0, 0] * vdot[0] + Tst[i, 1, 0] * vdot[1] + Tst[i, 2, 0] * vdot[2])
              - (Wst[i, 0, 0] * wdot[0] + Wst[i, 1, 0] * wdot[1] + Wst[i, 2, 0] * wdot[2]),
              r_va[i, 1] - (Tst[i, 0, 1] * vdot[0] + Tst[i, 1, 1] * vdot[1] + Tst[i, 2, 1] * vdot[2])
              - (Wst[i, 0, 1] * wdot[0] + Wst[i, 1, 1] * wdot[1] + Wst[i, 2, 1] * wdot[2]),
              r_va[i, 2] - (Tst[i, 0, 2] * vdot[0] + Tst[i, 1, 2] * vdot[1] + Tst[i, 2, 2] * vdot[2])
              - (Wst[i, 0, 2] * wdot[0] + Wst[i, 1, 2] * wdot[1] + Wst[i, 2, 2] * wdot[2]))
        wid = v3.mv(N, ri)
        dy[o] = wid[0]
        dy[o + 1] = wid[1]
        dy[o + 2] = wid[2]
    dy[Y_X] = v[0]
    dy[Y_X + 1] = v[1]
    dy[Y_X + 2] = v[2]
    qd = v3.quat_rate_right(qb, w)  # (4c)
    for a in range(4):
        dy[Y_Q + a] = qd[a]
    for a in range(3):
        dy[Y_V + a] = vdot[a]
        dy[Y_W + a] = wdot[a]


@kernel("(f8, f8[::1], f8[::1], P, f8[::1])", types={"P": kernel_type}, lazy=True)
def derivative(t, y, u, P: PlantKernel, dy):
    """dy/dt at time t, with the wind velocity evaluated at t (see derivative_w)."""
    derivative_w(y, u, P, wind_velocity_w(t, P.wind), dy)


def mass_matrix(y: NDArray[np.float64], cfg_or_kernel) -> NDArray[np.float64]:
    """The full 15x15 mass matrix M(Q, Q_i) of docs/model.md (numpy; for tests and docs).

    M = blkdiag(m_b I, J, J_p, J_p, J_p) + sum_i m_p A_i^T A_i, where A_i maps nu to the VA CM
    velocity: v_i = v - Q S(b_p_i) b_omega - Q Q_i S(p) m_omega_i.
    """
    from plant.state import unpack
    from tricopter_common.so3 import hat as shat

    P = cfg_or_kernel if isinstance(cfg_or_kernel, PlantKernel) else pack_plant(cfg_or_kernel)
    s = unpack(y)
    Q = s["R_wb"]
    Sp = shat([0.0, 0.0, P.d])
    M = np.zeros((15, 15))
    M[0:3, 0:3] = P.m_b * np.eye(3)
    M[3:6, 3:6] = P.J
    for i in range(3):
        M[6 + 3 * i:9 + 3 * i, 6 + 3 * i:9 + 3 * i] = P.J_p
        A = np.zeros((3, 15))
        A[:, 0:3] = np.eye(3)
        A[:, 3:6] = -Q @ shat(P.b_p[i])
        A[:, 6 + 3 * i:9 + 3 * i] = -Q @ s["R_bi"][i] @ Sp
        M += P.m_p * A.T @ A
    return M
