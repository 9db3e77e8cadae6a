"""Flying on two rotors: the wrench they can make, and the attitude that lets them hold the pose
(docs/faults.md "Two rotors").

With one rotor lost, the two left (centres A_a, A_b in I_b) map their six thrust components to a
wrench space of rank 5. The one component no thrust makes is along the left null vector of
[I, I; B_a, B_b] (B_i = b_T I + S(A_i)):

    n_b = u = (A_a - A_b) / |A_a - A_b|,  n_t = A_a x u - b_T u:   n_t . F + u . tau = 0

The torque about the line through the two rotors is fixed by the force along n_t, which is about
the base's normal times half the arm. So:
- the torque comes first (:func:`torque_first`): the force along n_t is the one the torque needs,
  and the position gives there, as a multirotor's does along its body axes;
- the position along that direction is held by the attitude instead (:func:`tilted_reference`):
  the reference is turned about u until the force the position asks for lies in the plane
  normal to n_t, as a multirotor tilts its thrust to translate. In a hover that stands the base
  on its edge, at about 90 deg about u from level; a level hover would need n_t . F = 0 with F
  along the normal.
The tilt's position loop is slower than the pose loop (9): the normal force the torque takes
also pushes the base, a non-minimum-phase zero at sqrt(g m / (J_u |n_t|)) ~ 7 rad/s.
"""

from __future__ import annotations

import math

from autopilot.allocation import VA_FREE, VA_LOST
from tricopter_common import vec3 as v3
from tricopter_common.jit import kernel

# The tilt's position loop [1/s^2, 1/s]: critically damped at 2 rad/s, below the zero above.
TILT_KX = 4.0
TILT_KV = 4.0
# Both position loops' accelerations are bounded [m/s^2] on two rotors: 0.35 g keeps the force
# within 1.35 times the weight, 80 % of what two rotors make at MOT_W_MAX on this vehicle (2 x
# 9.85 N for 11.6 N): the rest is the torque's. It bounds the tilt from the force by atan(0.35).
A_MAX = 3.4
# The attitude loop's torque gains on two rotors, times the pose loop's K_Q and K_omega (9): 1.41
# times the bandwidth at the same damping. The flip to the edge loses height, since the force
# along the normal goes to the torque: at the paper's gains the vehicle fell 2 m from a 2 m hover
# and hit the ground at 2.1 m/s; at 2 and 1.41 it recovered and touched down at 0.5 m/s; at 3 and
# 1.73, or 4 and 2, the spins saturated after the flip and it came down at 1.4-3 m/s.
TILT_KQ = 2.0
TILT_KW = 1.41
# A landing on two rotors comes down on the base's edge: below this height of its lowest foot
# [m] the edge-on attitude leans toward level by TOUCHDOWN_LEAN_RAD, so that it touches down
# leaning toward its feet, not its back (the caller sets it: TricopterController.set_lean).
# Leaning, the angle is held (the position loop would undo the lean), and the force tilted out of
# the plane drifts the base toward its feet at g tan(15 deg) = 2.6 m/s^2 over the last 0.15 m.
TOUCHDOWN_LEAN_BELOW_M = 0.15
TOUCHDOWN_LEAN_RAD = math.radians(15.0)
# In contact, the lean grows at this rate [rad/s] to level: the foot on the ground takes the force
# the two rotors cannot make, and the base turns about it onto its feet.
CONTACT_LEAN_RATE = math.radians(90.0)
# rotors closer than this [m] have no line (not this vehicle's geometry; guards the division)
PAIR_MIN_M = 1e-6


@kernel("(f8, f8, f8)")
def lost_rotor(m1, m2, m3):
    """The index of the one lost rotor when the other two VAs are free, else -1."""
    if m1 == VA_LOST and m2 == VA_FREE and m3 == VA_FREE:
        return 0
    if m2 == VA_LOST and m1 == VA_FREE and m3 == VA_FREE:
        return 1
    if m3 == VA_LOST and m1 == VA_FREE and m2 == VA_FREE:
        return 2
    return -1


@kernel("(V3, V3, f8)")
def null_direction(Aa, Ab, b_T):
    """(u, n_t): the wrench component the two rotors at A_a, A_b cannot make (module docstring)."""
    d = v3.sub(Aa, Ab)
    nd = max(v3.norm(d), PAIR_MIN_M)
    u = v3.scale(1.0 / nd, d)
    return u, v3.sub(v3.cross(Aa, u), v3.scale(b_T, u))


@kernel("(V3, V3, f8, V3, V3)")
def torque_first(Aa, Ab, b_T, w_top, w_bot):
    """The wrench's force with its component along n_t replaced by the one the torque needs: the
    nearest wrench in the two rotors' range that keeps the torque (n_t . F + u . tau = 0)."""
    u, nt = null_direction(Aa, Ab, b_T)
    r = (v3.dot(nt, w_top) + v3.dot(u, w_bot)) / v3.dot(nt, nt)
    return v3.sub(w_top, v3.scale(r, nt))


@kernel("(V3,)")
def bounded(a):
    """The acceleration a [m/s^2] with its norm bounded by A_MAX."""
    n = v3.norm(a)
    return v3.scale(A_MAX / n, a) if n > A_MAX else a


@kernel("(V3, V3, f8[::1], f8[::1])")
def attitude_torque(eQ, ew, K_Q, K_w):
    """w_r' of (9) with the gains TILT_KQ K_Q, TILT_KW K_omega."""
    return (-TILT_KW * K_w[0] * ew[0] - TILT_KQ * K_Q[0] * eQ[0], -TILT_KW * K_w[1] * ew[1] - TILT_KQ * K_Q[1] * eQ[1],
            -TILT_KW * K_w[2] * ew[2] - TILT_KQ * K_Q[2] * eQ[2])


@kernel("(f8,)")
def _wrap(a):
    return math.atan2(math.sin(a), math.cos(a))


@kernel("(M3, M3, V3, V3, f8, V3, V3, V3, f8, f8, f8[::1], i8)")
def tilted_reference(Q, Qd, Aa, Ab, b_T, ex, ev, ad, m_tot, g, mem, o):
    """The attitude reference Q_d R(u, theta): Q_d turned about the rotors' line u (base frame) until
    the force that the tilt's position loop asks for is normal to n_t. Of the two such angles, the
    one nearest the previous one (mem[o], with mem[o + 1] = 1 once set), or at the first call the
    one nearest the base's attitude Q; then leaned toward level by mem[o + 2] [rad] (a touchdown:
    the base comes down on its edge leaning toward its feet, and falls onto them)."""
    u, nt = null_direction(Aa, Ab, b_T)
    nh = v3.scale(1.0 / v3.norm(nt), nt)
    beta = v3.dot(u, nh)
    e1 = v3.sub(nh, v3.scale(beta, u))
    alpha = v3.norm(e1)
    e1 = v3.scale(1.0 / alpha, e1)
    e2 = v3.cross(u, e1)
    # the force asked for (world), in the reference's base frame
    a = (ad[0] - TILT_KV * ev[0] - TILT_KX * ex[0], ad[1] - TILT_KV * ev[1] - TILT_KX * ex[1],
         ad[2] - TILT_KV * ev[2] - TILT_KX * ex[2])
    a = bounded(a)
    f = v3.mtv(Qd, v3.scale(m_tot, v3.add(a, (0.0, 0.0, g))))
    g1, g2, gu = v3.dot(e1, f), v3.dot(e2, f), v3.dot(u, f)
    rho = math.sqrt(g1 * g1 + g2 * g2)
    # R(u, th) nh = alpha (e1 cos th + e2 sin th) + beta u, normal to f:
    # rho cos(th - phi0) = -beta gu / alpha
    c = -beta * gu / (alpha * max(rho, 1e-12))
    c = min(1.0, max(-1.0, c))
    phi0 = math.atan2(g2, g1)
    s = math.acos(c)
    th1, th2 = phi0 + s, phi0 - s
    if mem[o + 1] == 0.0:  # nearest the attitude the base has now: E = Q_d^T Q about u
        E = v3.mtm(Qd, Q)
        Ee1 = v3.mv(E, e1)
        prev = math.atan2(v3.dot(e2, Ee1), v3.dot(e1, Ee1))
    else:
        prev = mem[o]
    th = th1 if abs(_wrap(th1 - prev)) <= abs(_wrap(th2 - prev)) else th2
    th = prev + _wrap(th - prev)  # continuous, not wrapped: the nearest of the two each time
    if mem[o + 2] > 0.0 and mem[o + 1] != 0.0:  # leaning: the angle held, or the loop would undo the lean
        th = prev
    mem[o] = th
    mem[o + 1] = 1.0
    lean = min(mem[o + 2], abs(_wrap(th)))
    th = th - lean if _wrap(th) > 0.0 else th + lean
    # R(u, th) by Rodrigues, then Q_d R
    ct, st = math.cos(th), math.sin(th)
    K = v3.hat(u)
    KK = v3.mm(K, K)
    R = v3.madd(((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)),
                v3.madd(v3.mscale(st, K), v3.mscale(1.0 - ct, KK)))
    return v3.mm(Qd, R)
