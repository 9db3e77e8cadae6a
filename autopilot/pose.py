"""Pose errors (6)-(7), reference accelerations (9) and the compensation term H (10).

Pure JIT kernels on tuples: inputs in, results out.
"""

from __future__ import annotations

import math

from autopilot.config import kernel_type
from tricopter_common import vec3 as v3
from tricopter_common.jit import kernel

# Below this, 1 + tr(Q_d^T Q) is treated as 0: the antipodal case of paper-notes E9, where
# e_Q is 0/0. There e_Q = 0 (the paper's unstable equilibrium), never NaN.
ANTIPODE_EPS = 1e-12


@kernel("(M3, M3, V3, V3)")
def attitude_errors(Q, Qd, w_b, wd_b):
    """(6)-(7) and (A1): returns e_Q, e_omega, Psi, E = Q_d^T Q.

    e_Q = S^-1(E - E^T) / (2 sqrt(1 + tr E)), e_omega = b_omega - Q^T Q_d b_omega_d.
    """
    E = v3.mtm(Qd, Q)
    s = 1.0 + v3.trace(E)
    den = 2.0 * math.sqrt(max(s, ANTIPODE_EPS))
    eQ = ((E[2][1] - E[1][2]) / den, (E[0][2] - E[2][0]) / den, (E[1][0] - E[0][1]) / den)
    psi = 2.0 - math.sqrt(max(s, 0.0))
    ew = v3.sub(w_b, v3.mtv(E, wd_b))
    return eQ, ew, psi, E


@kernel("(V3, V3, V3, V3, V3, C)", types={"C": kernel_type})
def reference_accelerations(ex, ev, ad, eQ, ew, C):
    """(9): v_r' = v_d' - k_v e_v - c_x k_x e_x;  w_r' = -K_omega e_omega - K_Q e_Q (torque level)."""
    kx = C.c_x * C.k_x
    vr = (ad[0] - C.k_v * ev[0] - kx * ex[0], ad[1] - C.k_v * ev[1] - kx * ex[1],
          ad[2] - C.k_v * ev[2] - kx * ex[2])
    wr = (-C.K_w[0] * ew[0] - C.K_Q[0] * eQ[0], -C.K_w[1] * ew[1] - C.K_Q[1] * eQ[1],
          -C.K_w[2] * ew[2] - C.K_Q[2] * eQ[2])
    return vr, wr


@kernel("(V3, M3, V3, V3, M3)")
def h_base(w_b, E, wd_b, wd_dot_b, J):
    """Base part of (10): J b_w x b_w + J (S(b_w) Q^T Q_d b_w_d - Q^T Q_d b_w_d')."""
    Jw = v3.mv(J, w_b)
    ff = v3.sub(v3.cross(w_b, v3.mtv(E, wd_b)), v3.mtv(E, wd_dot_b))
    return v3.add(v3.cross(Jw, w_b), v3.mv(J, ff))


@kernel("(M3, V3, V3, V3, V3, M3)")
def h_va(Qi, wi, alpha_i, A_i, Qt_gp, Jp):
    """VA i's part of (10), reconstructed (docs/model.md "H"):
    Q_i (-J_p m_alpha_i - m_w_i x J_p m_w_i) + A_i x Q^T g_p."""
    t = v3.sub(v3.scale(-1.0, v3.mv(Jp, alpha_i)), v3.cross(wi, v3.mv(Jp, wi)))
    return v3.add(v3.mv(Qi, t), v3.cross(A_i, Qt_gp))
