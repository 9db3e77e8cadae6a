"""State estimation from the sensors (READING layout): an error-state EKF for the base and the
VA states from the joint encoders, the ESC and the gyro (docs/estimator.md).

The base filter is a multiplicative (error-state) EKF at the IMU rate (one IMU sample per control
period), as in PX4's EKF2 and the ESKF literature (Sola, "Quaternion kinematics for the
error-state Kalman filter", 2017):

- nominal state (X_*): position and velocity of the IMU's own point (world), attitude R_wb, gyro
  and accelerometer biases and scale errors, and outdoors the barometer's offset and the GNSS
  position's Gauss-Markov walk. Filtering the IMU's point makes its specific force exact
  kinematics (a_imu = R f + g), with no lever-arm terms and no angular acceleration to
  differentiate; the CM's position and velocity follow from it and the gyro (x = p - R r,
  v = v_p - R (w x r));
- error state (E_*, 25): dp, dv, dtheta (right perturbation, R = R^ Exp(dtheta)), db_g, db_a,
  ds_a (f = (1 + s_a) f_true + b_a, per axis), db_baro, db_gnss, ds_g (g = (1 + s_g) w + b_g);
- measurements: vision (the plant's, or a user's over MAVLink: add_external_pose), or GNSS,
  barometer and magnetometer; each fused at its capture period: the filter keeps the last HIST
  periods of its state, covariance and IMU samples, goes back to the earliest measurement due
  and propagates the periods since again with their IMU samples, fusing each in its own period
  (buffer and re-propagation; docs/estimator.md says why, against EKF2's delayed horizon).
  ``delayed=False`` fuses vision on arrival instead (for the comparison test);
- innovations are gated (chi-square at p = 0.999 of their dof) and counted per source (Source).

Pure kernels with their memory in arrays (no clock, no transport); :class:`Estimator` is the
object around them.
"""

from __future__ import annotations

import collections
import enum
import functools
import math
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from autopilot import kalman
from tricopter_common import vec3 as v3
from tricopter_common.jit import kernel
from tricopter_common.layout import (
    N_STATE,
    S_BARO_H,
    S_BARO_NEW,
    S_ENC,
    S_ESC,
    S_GNSS_NEW,
    S_GNSS_T,
    S_GNSS_V,
    S_GNSS_X,
    S_GYRO,
    S_MAG,
    S_MAG_NEW,
    S_VIS_NEW,
    S_VIS_Q,
    S_VIS_T,
    S_VIS_X,
    Y_Q,
    Y_V,
    Y_VA0,
    Y_VA_STRIDE,
    Y_VA_W,
    Y_W,
    Y_X,
)
from tricopter_common.sensor_params import SensorSuite

# nominal state x
X_P, X_V, X_Q, X_BG, X_BA, X_SA, X_BB, X_GB, X_SG, X_SIZE = 0, 3, 6, 10, 13, 16, 19, 20, 23, 26
# error state (covariance P) offsets
E_P, E_V, E_TH, E_BG, E_BA, E_SA, E_BB, E_GB, E_SG, E_SIZE = 0, 3, 6, 9, 12, 15, 18, 19, 22, 25
HIST = 64  # periods of history for delayed fusion (64 ms at 1 kHz: vision's 5-20 ms, GNSS's 50 ms; 128, for
# EKF2's 110 ms GNSS delay, would hold 640 kB of covariances per vehicle, beyond a core's cache)
GATE_CHI2 = 22.46  # chi-square, 6 dof, p = 0.999 (vision, GNSS)
GATE_CHI2_3 = 16.27  # 3 dof (magnetometer)
GATE_CHI2_1 = 10.83  # 1 dof (barometer)
M_MAX = 6  # the largest measurement


class Source(enum.IntEnum):
    """What a measurement comes from (the per-source counters: C_SRC + C_STRIDE * source)."""

    VISION = 0  # the plant's motion capture
    EXT_VISION = 1  # a user's, over MAVLink (add_external_pose)
    GNSS = 2
    BARO = 3
    MAG = 4


N_SRC = len(Source)
# the same as plain ints, for the kernels
SRC_VISION, SRC_EXT, SRC_GNSS, SRC_BARO, SRC_MAG = (int(m) for m in Source)
AIDING = (Source.VISION, Source.EXT_VISION, Source.GNSS)  # the position sources (C_FUSED and the rest add them up)
# va_mem: each VA's last gimbal frame (quaternion), whether they are set; the last magnetometer sample
VA_G, VA_SET, VA_MAG_SET, VA_MAG, VA_MEM_SIZE = 0, 12, 13, 14, 17
# counters: the position aiding's (all sources) and then each source's block
C_INIT, C_FUSED, C_REJECTED, C_LATE, C_LAST_CHI2, C_IN_A_ROW, C_RESETS, C_RES_POS, C_RES_ATT, C_AIDED_K = range(10)
C_SRC, C_STRIDE = 10, 5
S_FUSED, S_REJECTED, S_IN_A_ROW, S_LAST_CHI2, S_FIRST_REJ_K = range(C_STRIDE)  # offsets in a source's block
C_SIZE = C_SRC + C_STRIDE * N_SRC
RESET_AFTER = 100  # vision samples rejected in a row (1 s at 100 Hz): reset to vision, as EKF2 does after a timeout
RESET_AFTER_S = (1.0, 1.0, 5.0)  # per aiding source: rejected for this long, reset to it (GNSS: EKF2's 5 s)
EXT_SIZE = 11  # an external pose: new, t [s], x (3), q (4), position and attitude variances
EXT_NEW, EXT_T, EXT_X, EXT_Q, EXT_RPOS, EXT_RATT = 0, 1, 2, 5, 9, 10
EXT_QUEUE = 64  # external poses waiting for update() (one per period is taken)


class EstimatorKernel(NamedTuple):
    dt: float
    g: float
    r_imu: tuple
    q_theta: float  # gyro white noise variance per step of the attitude error [rad^2]
    q_vel: float  # accel white noise variance per step of the velocity error [(m/s)^2]
    q_bg: float  # gyro bias random walk variance per step
    q_ba: float
    p0_pos: float  # initial variances (from vision)
    p0_vel: float
    p0_att: float
    p0_bg: float
    p0_ba: float
    p0_sa: float
    p0_sg: float  # the gyro's scale errors
    r_pos: float  # vision noise variances
    r_att: float
    delayed: bool
    accel_range: float  # a reading at the range is clipped: its error is unknown
    clip_var: float  # velocity variance added per step and clipped axis [(m/s)^2]
    gyro_range: float
    gyro_clip_var: float  # attitude variance added per step with a clipped gyro axis [rad^2]
    jp_inv: tuple  # the model's 1 / J_p (transverse, transverse, spin) [1/(kg m^2)]
    tau_gimbal: float  # the gimbal motors' torque limit (inf: none): what the last command applied
    # outdoor: GNSS, barometer, magnetometer
    outdoor: bool  # start from GNSS and the magnetometer (else from vision)
    gnss_a: float  # the GNSS error's Gauss-Markov factor per period, exp(-dt / tau)
    q_gb_h: float  # its driving variance per period, horizontal and vertical
    q_gb_v: float
    p0_gb_h: float  # its stationary variance
    p0_gb_v: float
    r_gnss_h: float  # the fix's white noise variances
    r_gnss_v: float
    r_gnss_vel: float
    r_baro: float
    q_bb: float  # the barometer offset's walk per period
    p0_bb: float
    r_mag: float
    mag_w: tuple  # the Earth's field, world [gauss]
    p0_att_outdoor: float  # the attitude from the accelerometer and the magnetometer (TRIAD)


def pack_estimator(s: SensorSuite, rate_hz: float, g: float, J_p, delayed: bool = True,
                   torque_limit_nm: float = math.inf) -> EstimatorKernel:
    """The filter's model from the sensors' parameters (the same numbers the plant's models use),
    the autopilot's rotor inertia J_p (3x3, diagonal) and the gimbal motors' torque limit."""
    dt = 1.0 / rate_hz
    im, gn, ba, mg = s.imu, s.gnss, s.baro, s.mag
    for name, lat in (("VisionParams.latency_s", s.vision.latency_s), ("GnssParams.latency_s", gn.latency_s)):
        if round(lat * rate_hz) >= HIST:
            from tricopter_common.params import ParameterError

            raise ParameterError(f"{name}: {lat:g} s, beyond the estimator's history of {HIST} periods "
                                 f"({(HIST - 1) * dt:g} s at {rate_hz:g} Hz)")
    # white noise of one sample (density^2 / dt) and its quantization (lsb^2 / 12), over dt
    var_g = im.gyro_noise_density ** 2 / dt + im.gyro_lsb ** 2 / 12.0
    var_a = im.accel_noise_density ** 2 / dt + im.accel_lsb ** 2 / 12.0
    a = math.exp(-dt / gn.pos_gm_tau_s)
    m_w = s.field_enu_gauss()
    # TRIAD's error: the accelerometer's turn-on bias tilts gravity, the magnetometer's noise the field
    att0 = max(im.accel_turn_on_bias / g, mg.noise_gauss / math.hypot(*m_w))
    return EstimatorKernel(
        dt=dt, g=float(g), r_imu=tuple(float(a) for a in im.lever_arm_b_m),
        q_theta=var_g * dt * dt, p0_sg=im.gyro_scale_error ** 2,
        q_vel=var_a * dt * dt,
        q_bg=im.gyro_bias_rw ** 2 * dt, q_ba=im.accel_bias_rw ** 2 * dt,
        p0_pos=(3 * s.vision.pos_noise_m) ** 2, p0_vel=1.0, p0_att=(3 * s.vision.att_noise_rad) ** 2,
        # the turn-on biases and scale errors are drawn with these sigmas: what a hover cannot
        # observe (s_a on x and y, b_a against s_a on z) keeps its prior, and a 3 sigma one there
        # left the filter 9 times too unsure of them (tests/test_estimator_nees.py)
        p0_bg=im.gyro_turn_on_bias ** 2, p0_ba=im.accel_turn_on_bias ** 2, p0_sa=im.accel_scale_error ** 2,
        r_pos=s.vision.pos_noise_m ** 2, r_att=s.vision.att_noise_rad ** 2, delayed=bool(delayed),
        accel_range=im.accel_range * (1.0 - 1e-9), clip_var=(im.accel_range * dt) ** 2,
        gyro_range=im.gyro_range * (1.0 - 1e-9), gyro_clip_var=(im.gyro_range * dt) ** 2,
        jp_inv=tuple(1.0 / float(np.asarray(J_p)[i, i]) for i in range(3)), tau_gimbal=float(torque_limit_nm),
        outdoor=s.has_gnss, gnss_a=a, q_gb_h=gn.pos_gm_h_m ** 2 * (1.0 - a * a),
        q_gb_v=gn.pos_gm_v_m ** 2 * (1.0 - a * a), p0_gb_h=gn.pos_gm_h_m ** 2, p0_gb_v=gn.pos_gm_v_m ** 2,
        r_gnss_h=gn.pos_white_h_m ** 2, r_gnss_v=gn.pos_white_v_m ** 2, r_gnss_vel=gn.vel_noise_m_s ** 2,
        r_baro=ba.noise_m ** 2, q_bb=ba.offset_rw ** 2 * dt, p0_bb=ba.turn_on_offset_m ** 2,
        r_mag=mg.noise_gauss ** 2, mag_w=tuple(float(c) for c in m_w), p0_att_outdoor=(3 * att0) ** 2)


@functools.cache
def estimator_kernel_type():
    """The numba type of an EstimatorKernel (the kernels' signatures)."""
    import numba

    return numba.typeof(pack_estimator(SensorSuite(), 1000.0, 9.81, np.diag([1e-5, 1e-5, 1e-5])))


@kernel("(V3,)")
def _exp_quat(e):
    th = v3.norm(e)
    sh = 0.5 - th * th / 48.0 if th < 1e-6 else math.sin(0.5 * th) / th
    return (math.cos(0.5 * th), sh * e[0], sh * e[1], sh * e[2])


@kernel("(Q4,)")
def _quat_normalize(q):
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


@kernel("(Q4,)")
def _log_quat(q):
    """The rotation vector of unit quaternion q (shortest: w >= 0)."""
    w, x, y, z = q
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    s = math.sqrt(x * x + y * y + z * z)
    k = 2.0 if s < 1e-9 else 2.0 * math.atan2(s, w) / s
    return (k * x, k * y, k * z)


_E = {"E": lambda: estimator_kernel_type()}
_M = "f8[:, ::1]"


@kernel("(f8[::1], f8[::1])")
def _rate(gyro, x):
    """The base's rate from a gyro sample: (gyro - b_g) / (1 + s_g) per axis."""
    return ((gyro[0] - x[X_BG]) / (1.0 + x[X_SG]), (gyro[1] - x[X_BG + 1]) / (1.0 + x[X_SG + 1]),
            (gyro[2] - x[X_BG + 2]) / (1.0 + x[X_SG + 2]))


@kernel(f"({_M}, {_M}, b1, f8, M3, M3, V3, V3, M3, f8)")
def _f_times(src, dst, tr, dt, R, RSf, f, w, Sw, a_gb):
    """dst = F src (tr: F src^T), F = I + A dt the error dynamics of :func:`propagate`, from its
    nonzero blocks alone (~30 of 484 entries: a dense product costs 20x more)."""
    for j in range(E_SIZE):
        for i in range(3):
            sp, sv, st = (src[j, E_P + i], src[j, E_V + i], src[j, E_TH + i]) if tr else \
                (src[E_P + i, j], src[E_V + i, j], src[E_TH + i, j])
            dst[E_P + i, j] = sp + dt * sv
            acc = 0.0
            rot = 0.0
            for m in range(3):
                th_m = src[j, E_TH + m] if tr else src[E_TH + m, j]
                ba_m = src[j, E_BA + m] if tr else src[E_BA + m, j]
                sa_m = src[j, E_SA + m] if tr else src[E_SA + m, j]
                acc -= RSf[i][m] * th_m + R[i][m] * ba_m + R[i][m] * f[m] * sa_m
                rot -= Sw[i][m] * th_m
            dst[E_V + i, j] = sv + dt * acc
            bg = src[j, E_BG + i] if tr else src[E_BG + i, j]
            sg = src[j, E_SG + i] if tr else src[E_SG + i, j]
            dst[E_TH + i, j] = st + dt * (rot - bg - w[i] * sg)
            dst[E_SG + i, j] = sg
            dst[E_BG + i, j] = bg
            dst[E_BA + i, j] = src[j, E_BA + i] if tr else src[E_BA + i, j]
            dst[E_SA + i, j] = src[j, E_SA + i] if tr else src[E_SA + i, j]
            dst[E_GB + i, j] = a_gb * (src[j, E_GB + i] if tr else src[E_GB + i, j])
        dst[E_BB, j] = src[j, E_BB] if tr else src[E_BB, j]


@kernel(f"(f8[::1], {_M}, f8[::1], f8[::1], E, {_M}, {_M})", types=_E)
def propagate(x, P, gyro, accel, E, F, tmp):
    """One IMU period: the nominal state through the IMU's mean rate and specific force, the
    covariance through the error dynamics (F, tmp: E_SIZE x E_SIZE scratch)."""
    dt = E.dt
    q = (x[X_Q], x[X_Q + 1], x[X_Q + 2], x[X_Q + 3])
    R = v3.quat_to_rot(q)
    w = _rate(gyro, x)
    f = ((accel[0] - x[X_BA]) / (1.0 + x[X_SA]), (accel[1] - x[X_BA + 1]) / (1.0 + x[X_SA + 1]),
         (accel[2] - x[X_BA + 2]) / (1.0 + x[X_SA + 2]))
    qn = _quat_normalize(v3.quat_mul(q, _exp_quat(v3.scale(dt, w))))
    Rn = v3.quat_to_rot(qn)
    a = v3.add(v3.scale(0.5, v3.add(v3.mv(R, f), v3.mv(Rn, f))), (0.0, 0.0, -E.g))
    for i in range(3):
        x[X_P + i] += x[X_V + i] * dt + 0.5 * a[i] * dt * dt
        x[X_V + i] += a[i] * dt
        x[X_GB + i] *= E.gnss_a
    for i in range(4):
        x[X_Q + i] = qn[i]
    # P = F P F^T + Q, F = I + A dt: dp' = dv; dv' = -R [f]x dth - R dba - R diag(f) dsa;
    # dth' = -[w]x dth - dbg - diag(w) dsg; the GNSS error decays (Gauss-Markov); the rest are walks
    RSf = v3.mm(R, v3.hat(f))
    Sw = v3.hat(w)
    _f_times(P, tmp, False, dt, R, RSf, f, w, Sw, E.gnss_a)  # tmp = F P
    _f_times(tmp, F, True, dt, R, RSf, f, w, Sw, E.gnss_a)  # F <- F (F P)^T = (F P F^T)^T
    for i in range(E_SIZE):
        for j in range(i, E_SIZE):
            s = 0.5 * (F[i, j] + F[j, i])
            P[i, j] = s
            P[j, i] = s
    # Both sensors' scale errors are states (ds_g, ds_a). The gyro's as a walk of an effective
    # bias b_g + s_g w: the walk, driven by the rate's change per step, had to be told from the
    # samples' noise, and either charged the noise's excess (~270 times q_bg per step: a NEES at
    # 0.6 of its mean) or, thresholded, nothing in a smooth 90 deg roll, where the filter then drifted
    # 0.35 deg against vision and the gate locked it out for 1 s (tests/test_estimator.py).
    clipped = abs(accel[0]) >= E.accel_range or abs(accel[1]) >= E.accel_range or abs(accel[2]) >= E.accel_range
    g_clipped = abs(gyro[0]) >= E.gyro_range or abs(gyro[1]) >= E.gyro_range or abs(gyro[2]) >= E.gyro_range
    for i in range(3):
        P[E_V + i, E_V + i] += E.q_vel + (E.clip_var if clipped else 0.0)
        P[E_TH + i, E_TH + i] += E.q_theta + (E.gyro_clip_var if g_clipped else 0.0)
        P[E_BG + i, E_BG + i] += E.q_bg
        P[E_BA + i, E_BA + i] += E.q_ba
    if E.outdoor:
        P[E_GB, E_GB] += E.q_gb_h
        P[E_GB + 1, E_GB + 1] += E.q_gb_h
        P[E_GB + 2, E_GB + 2] += E.q_gb_v
        P[E_BB, E_BB] += E.q_bb


@kernel(f"({_M}, i8, M3, V3)")
def _h_cm_position(H, row, R, r):
    """Rows row..row+2 of H: the CM's position p - R r (dp: I; dtheta: R [r]x)."""
    RSr = v3.mm(R, v3.hat(r))
    for i in range(3):
        H[row + i, E_P + i] = 1.0
        for j in range(3):
            H[row + i, E_TH + j] = RSr[i][j]


# The measurements' models: each fills the innovation res, its Jacobian H and its noise rvar, and
# returns its size; _fuse_due makes the one update (one call site of the update: numba's LLVM inlines
# every call, and four copies of it made the estimator's first compile 2.5x longer).


@kernel(f"(f8[::1], f8[::1], f8[::1], E, f8, f8, {_M}, f8[::1], f8[::1])", types=_E)
def pose_rows(x, zx, zq, E, r_pos, r_att, H, res, rvar):
    """Vision: the CM's position zx (world) and attitude zq, with noise variances r_pos, r_att
    (H = [I, 0, R [r]x, 0...] and [0, 0, I, 0...])."""
    q = (x[X_Q], x[X_Q + 1], x[X_Q + 2], x[X_Q + 3])
    R = v3.quat_to_rot(q)
    Rr = v3.mv(R, E.r_imu)
    for i in range(3):
        res[i] = zx[i] - (x[X_P + i] - Rr[i])
    rth = _log_quat(v3.quat_mul((q[0], -q[1], -q[2], -q[3]), (zq[0], zq[1], zq[2], zq[3])))
    H[:, :] = 0.0
    _h_cm_position(H, 0, R, E.r_imu)
    for i in range(3):
        res[3 + i] = rth[i]
        H[3 + i, E_TH + i] = 1.0
        rvar[i] = r_pos
        rvar[3 + i] = r_att
    return 6


@kernel(variants={"outdoor": f"(f8[::1], f8[::1], f8[::1], f8[::1], E, {_M}, f8[::1], f8[::1])"}, types=_E)
def gnss_rows(x, zx, zv, imu, E, H, res, rvar):
    """A GNSS fix at the CM: position zx = p - R r + b_gnss (the Gauss-Markov error is a state)
    and velocity zv = v - R (w x r), w = gyro - b_g (imu: that period's sample)."""
    q = (x[X_Q], x[X_Q + 1], x[X_Q + 2], x[X_Q + 3])
    R = v3.quat_to_rot(q)
    r = E.r_imu
    w = _rate(imu, x)
    Rr = v3.mv(R, r)
    wr = v3.cross(w, r)
    Rwr = v3.mv(R, wr)
    H[:, :] = 0.0
    _h_cm_position(H, 0, R, r)
    RSwr = v3.mm(R, v3.hat(wr))  # d(-R (w x r))/dtheta = R [w x r]x
    RSr = v3.mm(R, v3.hat(r))  # d(-R (w x r))/db_g = -R [r]x
    for i in range(3):
        res[i] = zx[i] - (x[X_P + i] - Rr[i] + x[X_GB + i])
        res[3 + i] = zv[i] - (x[X_V + i] - Rwr[i])
        H[i, E_GB + i] = 1.0
        H[3 + i, E_V + i] = 1.0
        for j in range(3):
            H[3 + i, E_TH + j] = RSwr[i][j]
            H[3 + i, E_BG + j] = -RSr[i][j]
            H[3 + i, E_SG + j] = -RSr[i][j] * w[j]  # (w = (g - b) / (1 + s): dw = -db - w ds)
        rvar[i] = E.r_gnss_v if i == 2 else E.r_gnss_h
        rvar[3 + i] = E.r_gnss_vel
    return 6


@kernel(variants={"outdoor": f"(f8[::1], f8, E, {_M}, f8[::1], f8[::1])"}, types=_E)
def baro_rows(x, z, E, H, res, rvar):
    """A barometer height: the CM's z plus the barometer's offset (a state)."""
    q = (x[X_Q], x[X_Q + 1], x[X_Q + 2], x[X_Q + 3])
    R = v3.quat_to_rot(q)
    Rr = v3.mv(R, E.r_imu)
    H[:, :] = 0.0
    _h_cm_position(H, 0, R, E.r_imu)  # its z row is the one
    for j in range(E_SIZE):
        H[0, j] = H[2, j]
    H[0, E_BB] = 1.0
    res[0] = z - (x[X_P + 2] - Rr[2] + x[X_BB])
    rvar[0] = E.r_baro
    return 1


@kernel(variants={"outdoor": f"(f8[::1], f8[::1], E, {_M}, f8[::1], f8[::1])"}, types=_E)
def mag_rows(x, z, E, H, res, rvar):
    """The magnetometer: the Earth's field in I_b, R^T m_w (dtheta: [R^T m_w]x)."""
    q = (x[X_Q], x[X_Q + 1], x[X_Q + 2], x[X_Q + 3])
    R = v3.quat_to_rot(q)
    m_b = v3.mtv(R, E.mag_w)
    Sm = v3.hat(m_b)
    H[:, :] = 0.0
    for i in range(3):
        res[i] = z[i] - m_b[i]
        rvar[i] = E.r_mag
        for j in range(3):
            H[i, E_TH + j] = Sm[i][j]
    return 3


@kernel(f"(f8[::1], {_M}, f8[::1], f8[::1], E, b1)", types=_E)
def _init_from_vision(x, P, zx, zq, E, keep_biases):
    """The filter from a vision sample: its pose, velocity 0 with a wide variance, the biases 0
    (or kept: a reset), the initial variances."""
    R = v3.quat_to_rot((zq[0], zq[1], zq[2], zq[3]))
    Rr = v3.mv(R, E.r_imu)
    for i in range(3):
        x[X_P + i] = zx[i] + Rr[i]
        x[X_V + i] = 0.0
        if not keep_biases:
            x[X_BG + i] = 0.0
            x[X_BA + i] = 0.0
            x[X_SA + i] = 0.0
            x[X_SG + i] = 0.0
    for i in range(4):
        x[X_Q + i] = zq[i]
    P[:, :] = 0.0
    for i in range(3):
        P[E_P + i, E_P + i] = E.p0_pos
        P[E_V + i, E_V + i] = E.p0_vel
        P[E_TH + i, E_TH + i] = E.p0_att
        P[E_BG + i, E_BG + i] = E.p0_bg
        P[E_BA + i, E_BA + i] = E.p0_ba
        P[E_SA + i, E_SA + i] = E.p0_sa
        P[E_SG + i, E_SG + i] = E.p0_sg


@kernel(variants={"outdoor": "(M3,)"})
def _rot_to_quat(R):
    """The unit quaternion (w >= 0) of rotation matrix R (Shepperd: from its largest component)."""
    t = R[0][0] + R[1][1] + R[2][2]
    if t > 0.0:
        s = 2.0 * math.sqrt(1.0 + t)
        q = (0.25 * s, (R[2][1] - R[1][2]) / s, (R[0][2] - R[2][0]) / s, (R[1][0] - R[0][1]) / s)
    elif R[0][0] > R[1][1] and R[0][0] > R[2][2]:
        s = 2.0 * math.sqrt(1.0 + R[0][0] - R[1][1] - R[2][2])
        q = ((R[2][1] - R[1][2]) / s, 0.25 * s, (R[0][1] + R[1][0]) / s, (R[0][2] + R[2][0]) / s)
    elif R[1][1] > R[2][2]:
        s = 2.0 * math.sqrt(1.0 + R[1][1] - R[0][0] - R[2][2])
        q = ((R[0][2] - R[2][0]) / s, (R[0][1] + R[1][0]) / s, 0.25 * s, (R[1][2] + R[2][1]) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + R[2][2] - R[0][0] - R[1][1])
        q = ((R[1][0] - R[0][1]) / s, (R[0][2] + R[2][0]) / s, (R[1][2] + R[2][1]) / s, 0.25 * s)
    if q[0] < 0.0:
        q = (-q[0], -q[1], -q[2], -q[3])
    return _quat_normalize(q)


@kernel(variants={"outdoor": "(V3, V3, V3, V3)"})
def _triad(f_b, m_b, f_w, m_w):
    """The rotation (body -> world) taking f_b, m_b to f_w, m_w: the first pair exactly, the
    second as nearly as their angle allows (TRIAD), as a quaternion."""
    b1 = v3.scale(1.0 / v3.norm(f_b), f_b)
    c = v3.cross(f_b, m_b)
    b2 = v3.scale(1.0 / v3.norm(c), c)
    b3 = v3.cross(b1, b2)
    w1 = v3.scale(1.0 / v3.norm(f_w), f_w)
    c = v3.cross(f_w, m_w)
    w2 = v3.scale(1.0 / v3.norm(c), c)
    w3 = v3.cross(w1, w2)
    # R = [w1 w2 w3] [b1 b2 b3]^T
    R = ((w1[0] * b1[0] + w2[0] * b2[0] + w3[0] * b3[0], w1[0] * b1[1] + w2[0] * b2[1] + w3[0] * b3[1],
          w1[0] * b1[2] + w2[0] * b2[2] + w3[0] * b3[2]),
         (w1[1] * b1[0] + w2[1] * b2[0] + w3[1] * b3[0], w1[1] * b1[1] + w2[1] * b2[1] + w3[1] * b3[1],
          w1[1] * b1[2] + w2[1] * b2[2] + w3[1] * b3[2]),
         (w1[2] * b1[0] + w2[2] * b2[0] + w3[2] * b3[0], w1[2] * b1[1] + w2[2] * b2[1] + w3[2] * b3[1],
          w1[2] * b1[2] + w2[2] * b2[2] + w3[2] * b3[2]))
    return _rot_to_quat(R)


@kernel(variants={"outdoor": f"(f8[::1], {_M}, f8[::1], f8[::1], f8[::1], f8[::1], E, b1)"}, types=_E)
def _init_from_gnss(x, P, zx, zv, accel, mag, E, keep):
    """Outdoors, in the air or on the ground: the attitude from the accelerometer (gravity, the
    vehicle taken as not accelerating) and the magnetometer (TRIAD), position and velocity from
    the fix, the GNSS error 0 in its stationary spread (the position's error correlated with it),
    the barometer's offset 0 with a wide variance (its first sample sets it). keep: a reset of
    the position and velocity alone (the attitude, the biases and their variances kept)."""
    if not keep:
        q = _triad((accel[0], accel[1], accel[2]), (mag[0], mag[1], mag[2]), (0.0, 0.0, 1.0), E.mag_w)
        for i in range(4):
            x[X_Q + i] = q[i]
    q = (x[X_Q], x[X_Q + 1], x[X_Q + 2], x[X_Q + 3])
    Rr = v3.mv(v3.quat_to_rot(q), E.r_imu)
    for i in range(3):
        x[X_P + i] = zx[i] + Rr[i]
        x[X_V + i] = zv[i]
        x[X_GB + i] = 0.0
    if keep:  # the position's and velocity's rows and columns, and the GNSS error's, start again
        for i in range(E_SIZE):
            for j in range(3):
                for o in (E_P, E_V, E_GB):
                    P[i, o + j] = 0.0
                    P[o + j, i] = 0.0
    else:
        P[:, :] = 0.0
        x[X_BB] = 0.0
        for i in range(3):
            x[X_BG + i] = 0.0
            x[X_BA + i] = 0.0
            x[X_SA + i] = 0.0
            x[X_SG + i] = 0.0
            P[E_TH + i, E_TH + i] = E.p0_att_outdoor
            P[E_SG + i, E_SG + i] = E.p0_sg
            P[E_BG + i, E_BG + i] = E.p0_bg
            P[E_BA + i, E_BA + i] = E.p0_ba
            P[E_SA + i, E_SA + i] = E.p0_sa
        P[E_BB, E_BB] = E.p0_bb
    for i in range(3):
        gm = E.p0_gb_v if i == 2 else E.p0_gb_h
        P[E_P + i, E_P + i] = gm + (E.r_gnss_v if i == 2 else E.r_gnss_h)
        P[E_GB + i, E_GB + i] = gm
        P[E_P + i, E_GB + i] = -gm  # e_p = b + n, e_b = -b
        P[E_GB + i, E_P + i] = -gm
        P[E_V + i, E_V + i] = E.r_gnss_vel


@kernel(variants={"outdoor": f"(f8[::1], {_M}, f8, f8, {_M})"})
def _baro_offset_from(x, P, res, r, H):
    """The barometer's offset from its first sample: x_bb + res, its error -(H_z e) + n where
    H_z is the height's row of H (row 0 without its offset column)."""
    x[X_BB] += res
    # e_bb = n - h e (h: H's row 0 without E_BB): cov(e_bb, e) = -h P, var = h P h^T + r
    hp = np.zeros(E_SIZE)
    for j in range(E_SIZE):
        s = 0.0
        for a in range(E_SIZE):
            if a != E_BB:
                s += H[0, a] * P[a, j]
        hp[j] = s
    v = r
    for a in range(E_SIZE):
        if a != E_BB:
            v += hp[a] * H[0, a]
    for j in range(E_SIZE):
        P[E_BB, j] = -hp[j]
        P[j, E_BB] = -hp[j]
    P[E_BB, E_BB] = v


@kernel(f"(f8[::1], f8[::1], i8, i8, E, f8[::1], {_M}, f8[::1], f8[::1], f8[::1], "
        f"{_M}, {_M}, {_M}, {_M}, f8[::1], f8[::1], none)", types=_E,
        variants={"outdoor": f"(f8[::1], f8[::1], i8, i8, E, f8[::1], {_M}, f8[::1], f8[::1], f8[::1], "
                             f"{_M}, {_M}, {_M}, {_M}, f8[::1], f8[::1], b1)"})
# C901: a compiled kernel, kept whole: its branches are the method, and splitting it would add only calls
def _fuse_due(rd, ext, j, k, E, x, P, himu_j, cnt, kc, H, PHt, S, K, res, rvar, outdoor):  # noqa: C901
    """The measurements captured in period j (kc[src] == j) into the filter at j (its state
    there); k: now. Counts them; returns the aiding source to start again from (-1: none), one
    that has been rejected for RESET_AFTER_S. outdoor: None compiles no GNSS, barometer or
    magnetometer code (the indoor variant), True all of it."""
    restart = -1
    dx = np.zeros(E_SIZE)  # the update's correction (autopilot/kalman.py)
    for src in range(N_SRC):
        if kc[src] != j:
            continue
        if src == SRC_VISION:
            r_pos, r_att = E.r_pos, E.r_att
            if not E.delayed:
                # on arrival, as a filter without the history would: the sample is taken as of
                # now, its noise widened by how far the vehicle moves over its age
                age = (k - int(round(rd[S_VIS_T] / E.dt))) * E.dt
                r_pos += (x[X_V] ** 2 + x[X_V + 1] ** 2 + x[X_V + 2] ** 2) * age * age
                wn = _rate(rd[S_GYRO:S_GYRO + 3], x)
                w2 = wn[0] ** 2 + wn[1] ** 2 + wn[2] ** 2
                r_att += w2 * age * age
            m = pose_rows(x, rd[S_VIS_X:S_VIS_X + 3], rd[S_VIS_Q:S_VIS_Q + 4], E, r_pos, r_att, H, res, rvar)
            gate = GATE_CHI2
        elif src == SRC_EXT:
            m = pose_rows(x, ext[EXT_X:EXT_X + 3], ext[EXT_Q:EXT_Q + 4], E, ext[EXT_RPOS], ext[EXT_RATT], H, res,
                          rvar)
            gate = GATE_CHI2
        elif outdoor is not None and src == SRC_GNSS:
            m = gnss_rows(x, rd[S_GNSS_X:S_GNSS_X + 3], rd[S_GNSS_V:S_GNSS_V + 3], himu_j, E, H, res, rvar)
            gate = GATE_CHI2
        elif outdoor is not None and src == SRC_BARO:
            m = baro_rows(x, rd[S_BARO_H], E, H, res, rvar)
            gate = GATE_CHI2_1
            if cnt[C_SRC + C_STRIDE * SRC_BARO + S_FUSED] == 0.0:
                # the first sample sets the offset, b = z - z^ (e_b = n - e_z): through the gate, a
                # prior of the offset's 1 sigma would refuse one start in 1000 for good
                _baro_offset_from(x, P, res[0], rvar[0], H)
                cnt[C_SRC + C_STRIDE * SRC_BARO + S_FUSED] = 1.0
                continue
        elif outdoor is not None and src == SRC_MAG:
            m = mag_rows(x, rd[S_MAG:S_MAG + 3], E, H, res, rvar)
            gate = GATE_CHI2_3
        else:  # (an outdoor source in the indoor variant: there is none)
            continue
        chi2 = kalman.update(P, H, res, rvar, m, gate, PHt, S, K, dx)
        o = C_SRC + C_STRIDE * src
        cnt[o + S_LAST_CHI2] = chi2
        fused = chi2 <= gate
        if fused:  # the correction into the nominal state (the attitude's multiplicatively)
            for i in range(3):
                x[X_P + i] += dx[E_P + i]
                x[X_V + i] += dx[E_V + i]
                x[X_BG + i] += dx[E_BG + i]
                x[X_BA + i] += dx[E_BA + i]
                x[X_SA + i] += dx[E_SA + i]
                x[X_GB + i] += dx[E_GB + i]
                x[X_SG + i] += dx[E_SG + i]
            x[X_BB] += dx[E_BB]
            q = (x[X_Q], x[X_Q + 1], x[X_Q + 2], x[X_Q + 3])
            qn = _quat_normalize(v3.quat_mul(q, _exp_quat((dx[E_TH], dx[E_TH + 1], dx[E_TH + 2]))))
            for i in range(4):
                x[X_Q + i] = qn[i]
            cnt[o + S_FUSED] += 1.0
            cnt[o + S_IN_A_ROW] = 0.0
        else:
            cnt[o + S_REJECTED] += 1.0
            cnt[o + S_IN_A_ROW] += 1.0
            if cnt[o + S_IN_A_ROW] == 1.0:
                cnt[o + S_FIRST_REJ_K] = j
        if src >= SRC_BARO:
            continue
        # a position source: the counters all add up, and a long rejection starts again from it
        cnt[C_LAST_CHI2] = chi2
        cnt[C_RES_POS] = math.sqrt(res[0] ** 2 + res[1] ** 2 + res[2] ** 2)  # the last innovation's sizes
        cnt[C_RES_ATT] = 0.0 if src == SRC_GNSS else math.sqrt(res[3] ** 2 + res[4] ** 2 + res[5] ** 2)
        if fused:
            cnt[C_FUSED] += 1.0
            cnt[C_IN_A_ROW] = 0.0
            cnt[C_AIDED_K] = j
            continue
        cnt[C_REJECTED] += 1.0
        cnt[C_IN_A_ROW] += 1.0
        # Rejected again and again: the estimate, not the source, has gone wrong (else the gate
        # locks it out for good): start the pose again from it, keep the biases.
        if (j - cnt[o + S_FIRST_REJ_K]) * E.dt >= RESET_AFTER_S[src] - 0.5 * E.dt and cnt[o + S_IN_A_ROW] >= 3.0:
            restart = src
            cnt[C_RESETS] += 1.0
            cnt[C_IN_A_ROW] = 0.0
            cnt[o + S_IN_A_ROW] = 0.0
    return restart


@kernel(f"(f8[::1], {_M}, i8, b1, f8[::1], f8[::1], f8[::1], f8[::1], E, none)", types=_E,
        variants={"outdoor": f"(f8[::1], {_M}, i8, b1, f8[::1], f8[::1], f8[::1], f8[::1], E, b1)"})
def _start(x, P, src, keep, rd, ext, accel, va_mem, E, outdoor):
    """The filter (keep: its pose alone, the biases kept) from a sample of aiding source src:
    vision, external vision, or (outdoor) GNSS with the magnetometer's last sample and the
    accelerometer's."""
    if outdoor is not None and src == SRC_GNSS:
        _init_from_gnss(x, P, rd[S_GNSS_X:S_GNSS_X + 3], rd[S_GNSS_V:S_GNSS_V + 3], accel, va_mem[VA_MAG:VA_MAG + 3],
                        E, keep)
    elif src == SRC_VISION:
        _init_from_vision(x, P, rd[S_VIS_X:S_VIS_X + 3], rd[S_VIS_Q:S_VIS_Q + 4], E, keep)
    else:
        _init_from_vision(x, P, ext[EXT_X:EXT_X + 3], ext[EXT_Q:EXT_Q + 4], E, keep)


@kernel(f"(f8[::1], {_M}, {_M}, f8[:, :, ::1], i8, b1)")
def _history(x, P, hx, hP, slot, save):
    """The filter into its history at slot (save), or back from it (loops: numba's slice
    assignment of a 3-D array costs seconds of compile)."""
    for i in range(X_SIZE):
        if save:
            hx[slot, i] = x[i]
        else:
            x[i] = hx[slot, i]
    for i in range(E_SIZE):
        for j in range(E_SIZE):
            if save:
                hP[slot, i, j] = P[i, j]
            else:
                P[i, j] = hP[slot, i, j]


@kernel("(f8[::1], f8[::1], f8[::1], E, f8[::1], f8[::1])", types=_E)
def _va_states(rd, u_prev, x, E, va_mem, y_hat):
    """The VAs' attitudes and angular velocities into y_hat, from the encoders, the ESC and the
    gyro (docs/model.md 2.8, docs/estimator.md)."""
    w = _rate(rd[S_GYRO:S_GYRO + 3], x)
    q_base = _exp_quat(v3.scale(E.dt, w))  # the base's rotation over the last period, R_{k-1}^T R_k
    for i in range(3):
        th1, th2 = rd[S_ENC + 2 * i], rd[S_ENC + 2 * i + 1]
        # G = M R_x(t1) R_y(t2) as a quaternion
        qg = v3.quat_mul(v3.quat_mul(v3.GIMBAL_MOUNT_Q, (math.cos(0.5 * th1), math.sin(0.5 * th1), 0.0, 0.0)),
                         (math.cos(0.5 * th2), 0.0, math.sin(0.5 * th2), 0.0))
        if va_mem[VA_SET] == 0.0:
            wg = v3.add(v3.mtv(v3.quat_to_rot(qg), w), (0.0, 0.0, rd[S_ESC + i]))
        else:
            # The VA's rotation over the period, in its gimbal frame at its end:
            # R_z(dphi) G_{k-1}^T (R_{k-1}^T R_k) G_k, with dphi the ESC's spin over the period;
            # its rotation vector / dt is the mean angular velocity (the VA's body rate, averaged
            # over the period, in G_k), exact for any angle turned: dphi is the spin phase's turn
            # over the period, the ESC's mean rate times dt (plant/sensor_models.py).
            o_prev = VA_G + 4 * i
            qgp = (va_mem[o_prev], -va_mem[o_prev + 1], -va_mem[o_prev + 2], -va_mem[o_prev + 3])
            half = 0.5 * rd[S_ESC + i] * E.dt
            qrel = v3.quat_mul((math.cos(half), 0.0, 0.0, math.sin(half)), v3.quat_mul(v3.quat_mul(qgp, q_base), qg))
            wg = v3.scale(1.0 / E.dt, _log_quat(qrel))
            # The mean lies mid-period; the controller wants the rate at the period's end, half a
            # period of Euler's equations later, in the body frame (then in G_k: J commutes with
            # R_z): J_p^-1 (u - w x J_p w). The torque is the one the motors applied (the command
            # limited as the plant limits it), given about the gimbal axes at the period's start
            # and held in the spinning frame, so in G_k it has turned by dphi. The gyroscopic
            # term takes J_p's ratios alone (the model's J_p errs by a common factor, +33 % in
            # Section V). Without it and the turn, and with the ESC's rate at the period's end
            # taken for its mean, the rate was off by 35 % (median) in Section V's recovery and 6
            # of 8 sensor seeds fed the VA loop into the gimbal lock (docs/estimator.md).
            h = 0.5 * E.dt
            ux = min(max(u_prev[3 * i], -E.tau_gimbal), E.tau_gimbal)
            uy = min(max(u_prev[3 * i + 1], -E.tau_gimbal), E.tau_gimbal)
            cd, sd = math.cos(2.0 * half), math.sin(2.0 * half)
            tx, ty = cd * ux - sd * uy, sd * ux + cd * uy
            jt, js = 1.0 / E.jp_inv[0], 1.0 / E.jp_inv[2]
            gx = -(js - jt) / jt * wg[1] * wg[2]
            gy = (js - jt) / jt * wg[0] * wg[2]
            wg = (wg[0] + h * (E.jp_inv[0] * tx + gx), wg[1] + h * (E.jp_inv[1] * ty + gy), wg[2])
        for a in range(4):
            va_mem[VA_G + 4 * i + a] = qg[a]
        o = Y_VA0 + Y_VA_STRIDE * i
        for a in range(4):
            y_hat[o + a] = qg[a]
        for a in range(3):
            y_hat[o + Y_VA_W + a] = wg[a]
    va_mem[VA_SET] = 1.0


@kernel(f"(f8[::1], f8[::1], f8[::1], i8, E, f8[::1], {_M}, f8[:, ::1], f8[:, :, ::1], {_M}, i8[::1], f8[::1], "
        f"f8[::1], {_M}, {_M}, {_M}, {_M}, {_M}, {_M}, f8[::1], none)", types=_E, entry=True,
        variants={"outdoor": f"(f8[::1], f8[::1], f8[::1], i8, E, f8[::1], {_M}, f8[:, ::1], f8[:, :, ::1], {_M}, "
                             f"i8[::1], f8[::1], f8[::1], {_M}, {_M}, {_M}, {_M}, {_M}, {_M}, f8[::1], b1)"})
# C901: a compiled kernel, kept whole: its branches are the method, and splitting it would add only calls
def estimate(rd, ext, u_prev, k, E, x, P, hx, hP, himu, hk, cnt, va_mem, F, tmp, H, PHt, K, S, y_hat, outdoor):  # noqa: C901
    """Period k's readings rd (and ext, an external pose, EXT_*) in, the state estimate y_hat
    (N_STATE, the plant's layout with the VAs in their gimbal frames, docs/model.md 2.8) out;
    returns whether it is valid (False until the filter has started: vision indoors, GNSS and the
    magnetometer outdoors). u_prev: the VA torques applied over the last period (gimbal frames).
    x, P: the filter; hx, hP, himu, hk: its history ring (HIST); cnt: counters (C_*); va_mem: the
    VAs' last gimbal frames and the last magnetometer sample (VA_*); F, tmp, H, PHt, K, S: scratch.
    outdoor: None for the indoor variant (no GNSS, barometer or magnetometer code compiled, jit's
    "autopilot.estimator"), True for the outdoor one ("autopilot.estimator:outdoor").

    Each measurement is fused at its capture period: the filter goes back to the earliest one
    due, then forward through the periods since with their IMU samples, fusing each measurement
    in its own period (docs/estimator.md)."""
    slot = k % HIST
    for a in range(6):
        himu[slot, a] = rd[S_GYRO + a]
    hk[slot] = k
    if rd[S_MAG_NEW] != 0.0:
        for a in range(3):
            va_mem[VA_MAG + a] = rd[S_MAG + a]
        va_mem[VA_MAG_SET] = 1.0
    started = cnt[C_INIT] != 0.0
    # each source's capture period (-1: nothing new), in the history or counted late
    kc = np.empty(N_SRC)
    for src in range(N_SRC):
        kc[src] = -1.0
    if rd[S_VIS_NEW] != 0.0:
        kc[SRC_VISION] = k if (not E.delayed and started) else round(rd[S_VIS_T] / E.dt)
    if ext[EXT_NEW] != 0.0:
        kc[SRC_EXT] = round(ext[EXT_T] / E.dt)
    if rd[S_GNSS_NEW] != 0.0:
        kc[SRC_GNSS] = round(rd[S_GNSS_T] / E.dt)
    if rd[S_BARO_NEW] != 0.0:
        kc[SRC_BARO] = k
    if rd[S_MAG_NEW] != 0.0:
        kc[SRC_MAG] = k
    k0 = k
    for src in range(N_SRC):
        if kc[src] >= 0.0:
            c = int(kc[src])
            if k - c < 0 or k - c >= HIST or hk[c % HIST] != c:
                cnt[C_LATE] += 1.0
                kc[src] = -1.0
            else:
                k0 = min(k0, c)
    start = -1
    if not started:
        # the start: from vision (the simulated, else an external sample), or outdoors from GNSS
        # and the magnetometer, at that sample's capture period (older samples dropped)
        for src in (SRC_VISION, SRC_EXT, SRC_GNSS):
            if kc[src] >= 0.0 and (src != SRC_GNSS or (E.outdoor and va_mem[VA_MAG_SET] != 0.0)):
                start = src
                k0 = int(kc[src])
                kc[src] = -1.0  # it is the start, not a measurement
                break
        for src in range(N_SRC):
            if kc[src] < k0:
                kc[src] = -1.0
    elif k0 < k:  # back to the earliest capture period due
        _history(x, P, hx, hP, k0 % HIST, False)
    if started or start >= 0:
        res, rvar = np.empty(M_MAX), np.empty(M_MAX)
        prop_first = started and k0 == k  # the filter is at k - 1: this period's propagation first
        # forward through the periods since, with their IMU samples (just this period's if
        # nothing is older), fusing each measurement in its own period
        for j in range(k0, k + 1):
            sj = j % HIST
            if j > k0 or prop_first:
                propagate(x, P, himu[sj, 0:3], himu[sj, 3:6], E, F, tmp)
            for rep in range(2):  # (one call site each: see pose_rows)
                if start >= 0:  # the start, or a restart from a source rejected too long
                    _start(x, P, start, started, rd, ext, himu[sj, 3:6], va_mem, E, outdoor)
                    cnt[C_INIT] = 1.0
                    cnt[C_AIDED_K] = j
                    started = True
                    start = -1
                if rep == 0:
                    start = _fuse_due(rd, ext, j, k, E, x, P, himu[sj], cnt, kc, H, PHt, S, K, res, rvar,
                                      outdoor)
            _history(x, P, hx, hP, sj, True)
    _va_states(rd, u_prev, x, E, va_mem, y_hat)
    if cnt[C_INIT] == 0.0:
        return False
    w = _rate(rd[S_GYRO:S_GYRO + 3], x)
    q = (x[X_Q], x[X_Q + 1], x[X_Q + 2], x[X_Q + 3])
    R = v3.quat_to_rot(q)
    Rr = v3.mv(R, E.r_imu)
    vr = v3.mv(R, v3.cross(w, E.r_imu))
    for a in range(3):
        y_hat[Y_X + a] = x[X_P + a] - Rr[a]
        y_hat[Y_V + a] = x[X_V + a] - vr[a]
        y_hat[Y_W + a] = w[a]
    for a in range(4):
        y_hat[Y_Q + a] = q[a]
    return True


class Estimator:
    """The estimator of one vehicle: ``update(readings, k, u_prev) -> y_hat or None`` (None until
    the filter has started)."""

    def __init__(self, suite: SensorSuite, rate_hz: float, g: float, J_p, delayed: bool = True,
                 torque_limit_nm: float = math.inf) -> None:
        from autopilot.kernels import estimator_kernels
        from tricopter_common import jit

        jit.load(estimator_kernels(suite.has_gnss))  # a no-op once loaded
        self.suite = suite
        self.outdoor = True if suite.has_gnss else None  # estimate()'s variant argument
        self.E = pack_estimator(suite, rate_hz, g, J_p, delayed, torque_limit_nm)
        self.x = np.zeros(X_SIZE)
        self.x[X_Q] = 1.0
        self.P = np.zeros((E_SIZE, E_SIZE))
        self.hx = np.zeros((HIST, X_SIZE))
        self.hP = np.zeros((HIST, E_SIZE, E_SIZE))
        self.himu = np.zeros((HIST, 6))
        self.hk = np.full(HIST, -1, dtype=np.int64)
        self.cnt = np.zeros(C_SIZE)
        self.va_mem = np.zeros(VA_MEM_SIZE)
        self._F, self._tmp = np.zeros((E_SIZE, E_SIZE)), np.zeros((E_SIZE, E_SIZE))
        self._H, self._PHt = np.zeros((M_MAX, E_SIZE)), np.zeros((E_SIZE, M_MAX))
        self._K, self._S = np.zeros((E_SIZE, M_MAX)), np.zeros((M_MAX, M_MAX))
        self.y_hat = np.zeros(N_STATE)
        self._ext = np.zeros(EXT_SIZE)
        self._ext_queue: collections.deque[np.ndarray] = collections.deque(maxlen=EXT_QUEUE)
        # no numba dispatch per call: the buffers are this object's
        self._estimate = jit.entry(estimate, "outdoor" if suite.has_gnss else None)

    def update(self, readings: NDArray[np.float64], k: int, u_prev: NDArray[np.float64]) -> NDArray[np.float64] | None:
        """The estimate of period k from its readings and the torques applied over the last period
        (and the oldest external pose queued, fused at its capture time)."""
        rd = np.ascontiguousarray(readings, dtype=np.float64)  # the entry point checks no types: these do
        u = np.ascontiguousarray(u_prev, dtype=np.float64)
        if self._ext_queue:
            self._ext[:] = self._ext_queue.popleft()
        else:
            self._ext[EXT_NEW] = 0.0
        ok = self._estimate(rd, self._ext, u, int(k), self.E, self.x, self.P, self.hx, self.hP, self.himu, self.hk,
                            self.cnt, self.va_mem, self._F, self._tmp, self._H, self._PHt, self._K, self._S,
                            self.y_hat, self.outdoor)
        return self.y_hat if ok else None

    def shift_gyro_bias(self, delta: NDArray[np.float64]) -> None:
        """From now on the gyro samples given are ``delta`` lower (a calibration's offsets taken off):
        the bias estimate, and the history's states and samples that a delayed fusion propagates
        again, become what they would have been had the samples always been given so."""
        self.remap_imu(np.eye(3), -np.asarray(delta, dtype=np.float64).reshape(3), np.zeros(3))

    def remap_imu(self, D: NDArray[np.float64], c_gyro: NDArray[np.float64], f_now: NDArray[np.float64]) -> None:
        """From now on the IMU samples given are D s + (c_gyro, 0) for the s they would have been (the
        calibrations' corrections changed: CAL_GYRO0_* offsets and the SENS_BOARD_* rotation D, near
        the identity). The filter's beliefs about the vehicle stay; what they are expressed in moves:
        the gyro bias (a constant in the old samples' axes) becomes D b_g + c_gyro; the accelerometer
        bias takes up what the rotation changes of the specific force it holds, b_a + (D - I) f_now
        (f_now: the current sample as it was given; at rest or in a hover the bias holds the part of
        gravity's reaction a misaligned board put on the other axes); the history's states and samples,
        which a delayed fusion propagates again, move alike."""
        D = np.asarray(D, dtype=np.float64).reshape(3, 3)
        c = np.asarray(c_gyro, dtype=np.float64).reshape(3)
        da = (D - np.eye(3)) @ np.asarray(f_now, dtype=np.float64).reshape(3)
        for x in (self.x[None, :], self.hx):  # the filter's state, then its history's
            x[:, X_BG:X_BG + 3] = x[:, X_BG:X_BG + 3] @ D.T + c
            x[:, X_BA:X_BA + 3] += da
        self.himu[:, 0:3] = self.himu[:, 0:3] @ D.T + c
        self.himu[:, 3:6] = self.himu[:, 3:6] @ D.T

    def add_external_pose(self, t_capture_s: float, pos_w, q_wb, pos_sigma_m: float | None = None,
                          att_sigma_rad: float | None = None) -> bool:
        """An external vision sample (a user's motion capture, over MAVLink): the CM's position
        (world, z up) and the base's attitude (w, x, y, z) captured at simulated time t_capture_s,
        with their 1-sigma (None or NaN: the vision parameters' noise). Queued; the next update()
        fuses it at its capture time (older than the history: counted late). False, and nothing
        queued, if it is not finite or its quaternion is not of unit norm (1e-3)."""
        try:
            x = np.asarray(pos_w, dtype=np.float64).reshape(3)
            q = np.asarray(q_wb, dtype=np.float64).reshape(4)
            t = float(t_capture_s)
        except (TypeError, ValueError):
            return False
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(q)) and math.isfinite(t)) or t < 0.0 or \
                abs(float(np.linalg.norm(q)) - 1.0) > 1e-3:
            return False
        vis = self.suite.vision
        sp = vis.pos_noise_m if pos_sigma_m is None or not math.isfinite(pos_sigma_m) else float(pos_sigma_m)
        sa = vis.att_noise_rad if att_sigma_rad is None or not math.isfinite(att_sigma_rad) else float(att_sigma_rad)
        if sp <= 0.0 or sa <= 0.0:
            return False
        e = np.zeros(EXT_SIZE)
        e[EXT_NEW], e[EXT_T] = 1.0, t
        e[EXT_X:EXT_X + 3] = x
        e[EXT_Q:EXT_Q + 4] = q / np.linalg.norm(q)
        e[EXT_RPOS], e[EXT_RATT] = sp * sp, sa * sa
        self._ext_queue.append(e)
        return True

    def source(self, src: Source) -> tuple[int, int, int, float]:
        """(fused, rejected, rejected in a row, last chi-square) of one source."""
        o = C_SRC + C_STRIDE * int(src)
        c = self.cnt
        return int(c[o + S_FUSED]), int(c[o + S_REJECTED]), int(c[o + S_IN_A_ROW]), float(c[o + S_LAST_CHI2])

    @property
    def fused(self) -> int:
        """Position aiding samples fused (vision, external vision, GNSS)."""
        return int(self.cnt[C_FUSED])

    @property
    def rejected(self) -> int:
        return int(self.cnt[C_REJECTED])

    @property
    def resets(self) -> int:
        """Resets to an aiding source after it was rejected for RESET_AFTER_S."""
        return int(self.cnt[C_RESETS])

    @property
    def aided_t_s(self) -> float | None:
        """The capture time of the last position sample fused (or of the start); None before it."""
        return None if self.cnt[C_INIT] == 0.0 else float(self.cnt[C_AIDED_K]) * self.E.dt
