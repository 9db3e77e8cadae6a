"""State estimation from the sensors (READING layout): an error-state EKF for the base and the
VA states from the joint encoders, the ESC and the gyro (docs/estimator.md).

The base filter is a multiplicative (error-state) EKF at the IMU rate (one IMU sample per control
period), as in PX4's EKF2 and the ESKF literature (Sola, "Quaternion kinematics for the
error-state Kalman filter", 2017):

- nominal state: position and velocity of the IMU's own point (world), attitude R_wb, gyro bias,
  accelerometer bias. Filtering the IMU's point makes its specific force exact kinematics
  (a_imu = R f + g), with no lever-arm terms and no angular acceleration to differentiate; the
  CM's position and velocity follow from it and the gyro (x = p - R r, v = v_p - R (w x r));
- error state (18): dp, dv, dtheta (right perturbation, R = R^ Exp(dtheta)), db_g, db_a, and
  the accelerometer's scale errors ds_a (f = (1 + s_a) f_true + b_a, per axis);
- vision (position of the CM, attitude) fused at its capture time: the filter keeps the last
  HIST periods of its state, covariance and IMU samples, and a delayed sample is fused into the
  state of its capture period, after which the periods since are propagated again with their
  IMU samples (buffer and re-propagation; docs/estimator.md says why, against EKF2's delayed
  horizon). ``delayed=False`` fuses on arrival instead (for the comparison test);
- innovations are gated (chi-square, 6 dof) and counted.

Pure kernels with their memory in arrays (no clock, no transport); :class:`Estimator` is the
object around them.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from tricopter_common import vec3 as v3
from tricopter_common.jit import kernel
from tricopter_common.layout import (
    N_STATE,
    S_ACCEL,
    S_ENC,
    S_ESC,
    S_GYRO,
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
X_P, X_V, X_Q, X_BG, X_BA, X_SA, X_SIZE = 0, 3, 6, 10, 13, 16, 19
# error state (covariance P) offsets
E_P, E_V, E_TH, E_BG, E_BA, E_SA, E_SIZE = 0, 3, 6, 9, 12, 15, 18
HIST = 64  # periods of history for delayed fusion (64 ms at 1 kHz)
GATE_CHI2 = 22.46  # chi-square, 6 dof, p = 0.999
# va_mem: each VA's last gimbal frame (quaternion), and whether they are set
VA_G, VA_SET, VA_MEM_SIZE = 0, 12, 13
# counters
C_INIT, C_FUSED, C_REJECTED, C_LATE, C_LAST_CHI2, C_IN_A_ROW, C_RESETS, C_RES_POS, C_RES_ATT, C_SIZE = range(10)
RESET_AFTER = 100  # vision samples rejected in a row (1 s at 100 Hz): reset to vision, as EKF2 does after a timeout


class EstimatorKernel(NamedTuple):
    dt: float
    g: float
    r_imu: tuple
    q_theta: float  # gyro white noise variance per step of the attitude error [rad^2]
    q_theta_scale: float  # gyro scale error (1 sigma): the effective gyro bias walks by it times the rate's change
    var_gyro: float  # one sample's noise variance, per axis [(rad/s)^2]
    q_vel: float  # accel white noise variance per step of the velocity error [(m/s)^2]
    q_bg: float  # gyro bias random walk variance per step
    q_ba: float
    p0_pos: float  # initial variances
    p0_vel: float
    p0_att: float
    p0_bg: float
    p0_ba: float
    p0_sa: float
    r_pos: float  # vision noise variances
    r_att: float
    delayed: bool
    accel_range: float  # a reading at the range is clipped: its error is unknown
    clip_var: float  # velocity variance added per step and clipped axis [(m/s)^2]
    gyro_range: float
    gyro_clip_var: float  # attitude variance added per step with a clipped gyro axis [rad^2]
    jp_inv: tuple  # the model's 1 / J_p (transverse, transverse, spin) [1/(kg m^2)]
    tau_gimbal: float  # the gimbal motors' torque limit (inf: none): what the last command applied


def pack_estimator(s: SensorSuite, rate_hz: float, g: float, J_p, delayed: bool = True,
                   torque_limit_nm: float = math.inf) -> EstimatorKernel:
    """The filter's model from the sensors' parameters (the same numbers the plant's models use),
    the autopilot's rotor inertia J_p (3x3, diagonal) and the gimbal motors' torque limit."""
    dt = 1.0 / rate_hz
    im = s.imu
    # white noise of one sample (density^2 / dt) and its quantization (lsb^2 / 12), over dt
    var_g = im.gyro_noise_density ** 2 / dt + im.gyro_lsb ** 2 / 12.0
    var_a = im.accel_noise_density ** 2 / dt + im.accel_lsb ** 2 / 12.0
    return EstimatorKernel(
        dt=dt, g=float(g), r_imu=tuple(float(a) for a in im.lever_arm_b_m),
        q_theta=var_g * dt * dt, q_theta_scale=im.gyro_scale_error,
        q_vel=var_a * dt * dt, var_gyro=var_g,
        q_bg=im.gyro_bias_rw ** 2 * dt, q_ba=im.accel_bias_rw ** 2 * dt,
        p0_pos=(3 * s.vision.pos_noise_m) ** 2, p0_vel=1.0, p0_att=(3 * s.vision.att_noise_rad) ** 2,
        p0_bg=(3 * im.gyro_turn_on_bias) ** 2, p0_ba=(3 * im.accel_turn_on_bias) ** 2,
        p0_sa=(3 * im.accel_scale_error) ** 2,
        r_pos=s.vision.pos_noise_m ** 2, r_att=s.vision.att_noise_rad ** 2, delayed=bool(delayed),
        accel_range=im.accel_range * (1.0 - 1e-9), clip_var=(im.accel_range * dt) ** 2,
        gyro_range=im.gyro_range * (1.0 - 1e-9), gyro_clip_var=(im.gyro_range * dt) ** 2,
        jp_inv=tuple(1.0 / float(np.asarray(J_p)[i, i]) for i in range(3)), tau_gimbal=float(torque_limit_nm))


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


@kernel(f"(f8[::1], {_M}, f8[::1], f8[::1], f8[::1], E, {_M}, {_M})", types=_E)
def propagate(x, P, gyro, accel, prev, E, F, tmp):
    """One IMU period: the nominal state through the IMU's mean rate and specific force, the
    covariance through the error dynamics (F, tmp: E_SIZE x E_SIZE scratch); prev: the last period's
    (gyro, accel) sample, for the scale errors."""
    dt = E.dt
    q = (x[X_Q], x[X_Q + 1], x[X_Q + 2], x[X_Q + 3])
    R = v3.quat_to_rot(q)
    w = (gyro[0] - x[X_BG], gyro[1] - x[X_BG + 1], gyro[2] - x[X_BG + 2])
    f = ((accel[0] - x[X_BA]) / (1.0 + x[X_SA]), (accel[1] - x[X_BA + 1]) / (1.0 + x[X_SA + 1]),
         (accel[2] - x[X_BA + 2]) / (1.0 + x[X_SA + 2]))
    qn = _quat_normalize(v3.quat_mul(q, _exp_quat(v3.scale(dt, w))))
    Rn = v3.quat_to_rot(qn)
    a = v3.add(v3.scale(0.5, v3.add(v3.mv(R, f), v3.mv(Rn, f))), (0.0, 0.0, -E.g))
    for i in range(3):
        x[X_P + i] += x[X_V + i] * dt + 0.5 * a[i] * dt * dt
        x[X_V + i] += a[i] * dt
    for i in range(4):
        x[X_Q + i] = qn[i]
    # F = I + A dt: dp' = dv; dv' = -R [f]x dth - R dba; dth' = -[w]x dth - dbg
    for i in range(E_SIZE):
        for j in range(E_SIZE):
            F[i, j] = 1.0 if i == j else 0.0
    Sf = v3.hat(f)
    RSf = v3.mm(R, Sf)
    Sw = v3.hat(w)
    for i in range(3):
        F[E_P + i, E_V + i] = dt
        for j in range(3):
            F[E_V + i, E_TH + j] = -RSf[i][j] * dt
            F[E_V + i, E_BA + j] = -R[i][j] * dt
            F[E_V + i, E_SA + j] = -R[i][j] * f[j] * dt  # df = -ds f (per axis)
            F[E_TH + i, E_TH + j] -= Sw[i][j] * dt
        F[E_TH + i, E_BG + i] = -dt
    # P = F P F^T + Q
    for i in range(E_SIZE):
        for j in range(E_SIZE):
            s = 0.0
            for m in range(E_SIZE):
                s += F[i, m] * P[m, j]
            tmp[i, j] = s
    for i in range(E_SIZE):
        for j in range(E_SIZE):
            s = 0.0
            for m in range(E_SIZE):
                s += tmp[i, m] * F[j, m]
            P[i, j] = s
    # The gyro's scale errors S_g are not states: its bias is the effective one, b_g + S_g w, which
    # a steady rate cannot tell from a bias; it moves when w moves, by S_g (w_k - w_{k-1}), a random
    # walk of that size per step (docs/estimator.md). The accelerometer's are states (ds_a): gravity
    # turns with the vehicle, and as a bias walk a 90 deg roll left a 0.06 m/s^2 bias error the
    # filter was sure of, and the gate locked vision out.
    dg2 = (gyro[0] - prev[0]) ** 2 + (gyro[1] - prev[1]) ** 2 + (gyro[2] - prev[2]) ** 2
    # (less what the samples' own noise adds to the difference, 2 var per axis: that is no change)
    qbg = E.q_bg + E.q_theta_scale ** 2 * max(0.0, dg2 - 6.0 * E.var_gyro)
    qba = E.q_ba
    qth = E.q_theta
    clipped = abs(accel[0]) >= E.accel_range or abs(accel[1]) >= E.accel_range or abs(accel[2]) >= E.accel_range
    g_clipped = abs(gyro[0]) >= E.gyro_range or abs(gyro[1]) >= E.gyro_range or abs(gyro[2]) >= E.gyro_range
    for i in range(3):
        P[E_V + i, E_V + i] += E.q_vel + (E.clip_var if clipped else 0.0)
        P[E_TH + i, E_TH + i] += qth + (E.gyro_clip_var if g_clipped else 0.0)
        P[E_BG + i, E_BG + i] += qbg
        P[E_BA + i, E_BA + i] += qba


@kernel(f"(f8[::1], {_M}, f8[::1], f8[::1], E, f8, f8, {_M}, {_M}, {_M}, {_M}, f8, f8[::1])", types=_E)
def fuse_pose(x, P, zx, zq, E, r_pos, r_att, H, K, S, tmp, gate, cnt):
    """Vision: the CM's position zx (world) and attitude zq, with noise variances r_pos, r_att;
    returns the innovation's chi-square (the update is skipped when it exceeds ``gate``).
    H (6, E_SIZE), K (E_SIZE, 6), S (6, 6), tmp (E_SIZE, E_SIZE)."""
    q = (x[X_Q], x[X_Q + 1], x[X_Q + 2], x[X_Q + 3])
    R = v3.quat_to_rot(q)
    r = E.r_imu
    Rr = v3.mv(R, r)
    res = np.empty(6)
    for i in range(3):
        res[i] = zx[i] - (x[X_P + i] - Rr[i])
    qe = v3.quat_mul((q[0], -q[1], -q[2], -q[3]), (zq[0], zq[1], zq[2], zq[3]))
    rth = _log_quat(qe)
    for i in range(3):
        res[3 + i] = rth[i]
    cnt[C_RES_POS] = math.sqrt(res[0] * res[0] + res[1] * res[1] + res[2] * res[2])  # the last innovation's sizes
    cnt[C_RES_ATT] = v3.norm(rth)
    # H: position rows [I, 0, R [r]x, 0, 0], attitude rows [0, 0, I, 0, 0]
    for i in range(6):
        for j in range(E_SIZE):
            H[i, j] = 0.0
    RSr = v3.mm(R, v3.hat(r))
    for i in range(3):
        H[i, E_P + i] = 1.0
        H[3 + i, E_TH + i] = 1.0
        for j in range(3):
            H[i, E_TH + j] = RSr[i][j]
    # S = H P H^T + R_m;  PHt = P H^T (E_SIZE x 6) kept in K
    for i in range(E_SIZE):
        for j in range(6):
            s = 0.0
            for m in range(E_SIZE):
                s += P[i, m] * H[j, m]
            K[i, j] = s
    for i in range(6):
        for j in range(6):
            s = 0.0
            for m in range(E_SIZE):
                s += H[i, m] * K[m, j]
            S[i, j] = s
        S[i, i] += r_pos if i < 3 else r_att
    Si = np.linalg.inv(S)
    chi2 = 0.0
    for i in range(6):
        for j in range(6):
            chi2 += res[i] * Si[i, j] * res[j]
    if chi2 > gate:
        return chi2
    Kg = K @ Si  # E_SIZE x 6
    dx = Kg @ res
    # Joseph form: P = (I - K H) P (I - K H)^T + K R K^T
    IKH = np.eye(E_SIZE) - Kg @ H
    Pn = IKH @ P @ IKH.T
    for i in range(E_SIZE):
        for j in range(E_SIZE):
            s = 0.0
            for m in range(6):
                s += Kg[i, m] * Kg[j, m] * (r_pos if m < 3 else r_att)
            P[i, j] = 0.5 * (Pn[i, j] + Pn[j, i]) + s
    for i in range(3):
        x[X_P + i] += dx[E_P + i]
        x[X_V + i] += dx[E_V + i]
        x[X_BG + i] += dx[E_BG + i]
        x[X_BA + i] += dx[E_BA + i]
        x[X_SA + i] += dx[E_SA + i]
    qn = _quat_normalize(v3.quat_mul(q, _exp_quat((dx[E_TH], dx[E_TH + 1], dx[E_TH + 2]))))
    for i in range(4):
        x[X_Q + i] = qn[i]
    return chi2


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
    for i in range(4):
        x[X_Q + i] = zq[i]
    for i in range(E_SIZE):
        for j in range(E_SIZE):
            P[i, j] = 0.0
    for i in range(3):
        P[E_P + i, E_P + i] = E.p0_pos
        P[E_V + i, E_V + i] = E.p0_vel
        P[E_TH + i, E_TH + i] = E.p0_att
        P[E_BG + i, E_BG + i] = E.p0_bg
        P[E_BA + i, E_BA + i] = E.p0_ba
        P[E_SA + i, E_SA + i] = E.p0_sa


@kernel(f"(f8[::1], f8[::1], i8, E, f8[::1], {_M}, {_M}, f8[:, :, ::1], {_M}, i8[::1], f8[::1], f8[::1], "
        f"{_M}, {_M}, {_M}, {_M}, {_M}, f8[::1])", types=_E, entry=True)
def estimate(rd, u_prev, k, E, x, P, hx, hP, himu, hk, cnt, va_mem, F, tmp, H, K, S, y_hat):
    """Period k's readings rd in, the state estimate y_hat (N_STATE, the plant's layout with the
    VAs in their gimbal frames, docs/model.md 2.8) out; returns whether it is valid (False until
    the first vision sample). u_prev: the VA torques applied over the last period (gimbal frames).
    x, P: the filter; hx, hP, himu, hk: its history ring (HIST); cnt: counters (C_*); va_mem: the
    VAs' last gimbal frames (VA_*)."""
    slot = k % HIST
    for a in range(6):
        himu[slot, a] = rd[S_GYRO + a]
    hk[slot] = k
    if cnt[C_INIT] != 0.0:
        propagate(x, P, rd[S_GYRO:S_GYRO + 3], rd[S_ACCEL:S_ACCEL + 3], himu[(k - 1) % HIST], E, F, tmp)
    hx[slot, :] = x
    hP[slot, :, :] = P
    if rd[S_VIS_NEW] != 0.0:
        kc = int(round(rd[S_VIS_T] / E.dt))
        r_pos, r_att = E.r_pos, E.r_att
        if not E.delayed and cnt[C_INIT] != 0.0:
            # on arrival, as a filter without the history would: the sample is taken as of now,
            # its noise widened by how far the vehicle moves over its age
            age = (k - kc) * E.dt
            vx, vy, vz = x[X_V], x[X_V + 1], x[X_V + 2]
            r_pos += (vx * vx + vy * vy + vz * vz) * age * age
            wx, wy, wz = rd[S_GYRO] - x[X_BG], rd[S_GYRO + 1] - x[X_BG + 1], rd[S_GYRO + 2] - x[X_BG + 2]
            r_att += (wx * wx + wy * wy + wz * wz) * age * age
            kc = k
        d = k - kc
        if d < 0 or d >= HIST or hk[kc % HIST] != kc:
            cnt[C_LATE] += 1.0
        else:
            cs = kc % HIST
            x[:] = hx[cs]
            P[:, :] = hP[cs]
            if cnt[C_INIT] == 0.0:
                _init_from_vision(x, P, rd[S_VIS_X:S_VIS_X + 3], rd[S_VIS_Q:S_VIS_Q + 4], E, False)
                cnt[C_INIT] = 1.0
            else:
                chi2 = fuse_pose(x, P, rd[S_VIS_X:S_VIS_X + 3], rd[S_VIS_Q:S_VIS_Q + 4], E, r_pos, r_att, H, K, S,
                                 tmp, GATE_CHI2, cnt)
                cnt[C_LAST_CHI2] = chi2
                if chi2 > GATE_CHI2:
                    cnt[C_REJECTED] += 1.0
                    cnt[C_IN_A_ROW] += 1.0
                    # Rejected again and again: the estimate, not vision, has gone wrong (else
                    # the gate locks it out for good). Reset the pose to vision, keep the biases.
                    if cnt[C_IN_A_ROW] >= RESET_AFTER:
                        _init_from_vision(x, P, rd[S_VIS_X:S_VIS_X + 3], rd[S_VIS_Q:S_VIS_Q + 4], E, True)
                        cnt[C_RESETS] += 1.0
                        cnt[C_IN_A_ROW] = 0.0
                else:
                    cnt[C_FUSED] += 1.0
                    cnt[C_IN_A_ROW] = 0.0
            hx[cs, :] = x
            hP[cs, :, :] = P
            for j in range(kc + 1, k + 1):  # again through the periods since, with their IMU samples
                sj = j % HIST
                propagate(x, P, himu[sj, 0:3], himu[sj, 3:6], himu[(j - 1) % HIST], E, F, tmp)
                hx[sj, :] = x
                hP[sj, :, :] = P
    # the VAs, from the encoders, the ESC and the gyro (docs/model.md 2.8, docs/estimator.md)
    w = (rd[S_GYRO] - x[X_BG], rd[S_GYRO + 1] - x[X_BG + 1], rd[S_GYRO + 2] - x[X_BG + 2])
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
            # its rotation vector / dt is the mean angular velocity, exact for any angle turned.
            o_prev = VA_G + 4 * i
            qgp = (va_mem[o_prev], -va_mem[o_prev + 1], -va_mem[o_prev + 2], -va_mem[o_prev + 3])
            half = 0.5 * rd[S_ESC + i] * E.dt
            qrel = v3.quat_mul((math.cos(half), 0.0, 0.0, math.sin(half)), v3.quat_mul(v3.quat_mul(qgp, q_base), qg))
            wg = v3.scale(1.0 / E.dt, _log_quat(qrel))
            # the mean lies mid-period: the torque applied over it adds J_p^-1 u dt/2 by its end
            # (the torque the motors applied: the command limited as the plant limits it, about the
            # gimbal axes; an unlimited one here drove the VA loop unstable in a 90 deg roll)
            h = 0.5 * E.dt
            ux = min(max(u_prev[3 * i], -E.tau_gimbal), E.tau_gimbal)
            uy = min(max(u_prev[3 * i + 1], -E.tau_gimbal), E.tau_gimbal)
            wg = (wg[0] + h * E.jp_inv[0] * ux, wg[1] + h * E.jp_inv[1] * uy, wg[2])
        for a in range(4):
            va_mem[VA_G + 4 * i + a] = qg[a]
        o = Y_VA0 + Y_VA_STRIDE * i
        for a in range(4):
            y_hat[o + a] = qg[a]
        for a in range(3):
            y_hat[o + Y_VA_W + a] = wg[a]
    va_mem[VA_SET] = 1.0
    if cnt[C_INIT] == 0.0:
        return False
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
    """The estimator of one vehicle: ``update(readings, k) -> y_hat or None`` (None until the
    first vision sample has initialised the filter)."""

    def __init__(self, suite: SensorSuite, rate_hz: float, g: float, J_p, delayed: bool = True,
                 torque_limit_nm: float = math.inf) -> None:
        from autopilot.kernels import ESTIMATOR
        from tricopter_common import jit

        jit.load(ESTIMATOR)  # a no-op once loaded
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
        self._H, self._K, self._S = np.zeros((6, E_SIZE)), np.zeros((E_SIZE, 6)), np.zeros((6, 6))
        self.y_hat = np.zeros(N_STATE)
        self._estimate = jit.entry(estimate)  # no numba dispatch per call: the buffers are this object's

    def update(self, readings: NDArray[np.float64], k: int, u_prev: NDArray[np.float64]) -> NDArray[np.float64] | None:
        """The estimate of period k from its readings and the torques applied over the last period."""
        rd = np.ascontiguousarray(readings, dtype=np.float64)  # the entry point checks no types: these do
        u = np.ascontiguousarray(u_prev, dtype=np.float64)
        ok = self._estimate(rd, u, int(k), self.E, self.x, self.P, self.hx, self.hP, self.himu, self.hk, self.cnt,
                            self.va_mem, self._F, self._tmp, self._H, self._K, self._S, self.y_hat)
        return self.y_hat if ok else None

    @property
    def fused(self) -> int:
        return int(self.cnt[C_FUSED])

    @property
    def rejected(self) -> int:
        return int(self.cnt[C_REJECTED])

    @property
    def resets(self) -> int:
        """Resets to vision after RESET_AFTER samples rejected in a row."""
        return int(self.cnt[C_RESETS])
