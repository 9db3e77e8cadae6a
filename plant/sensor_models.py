"""The vehicle's sensors, modelled from the plant's true state once per control period.

The readings (layout ``READING`` of tricopter_common/layout.py), from the parameters of
tricopter_common/sensor_params.py (docs/sensors.md):

- IMU on the base at ``lever_arm_b_m`` from the CM. The gyroscope gives the base's mean rate over
  the last period (its delta angle over dt), the accelerometer the mean specific force at the
  IMU's own point (its delta velocity over dt), both in the board's axes: I_b rotated by the
  mounting misalignment (``board_roll_deg``, ``board_pitch_deg``; none by default). Both: turn-on
  bias, bias random walk, scale error, white noise (noise density / sqrt(dt)), 16-bit quantization
  and saturation, per board axis.
- Joint encoders: (theta_1, theta_2) of each gimbal (docs/model.md 2.8), white noise, then
  quantized to 2 pi / 2^bits.
- ESC: each rotor's spin rate relative to its gimbal (phi') as an ESC counts it, the phase's
  turn over the last period / dt (its mean; the first period: the rate itself), white noise.
  The estimator needs the turn (docs/estimator.md "The VAs"); in Section V's recovery phi'
  changes by hundreds of rad/s within a period, so its value at the period's end is not it.
- Vision (indoor): the base CM's position and attitude captured every 1/rate_hz, with white
  noise, delivered latency_s later (a queue in the sensors' memory).
- GNSS (outdoor): the CM's position and velocity every 1/rate_hz, delivered latency_s later; the
  position's error a Gauss-Markov walk plus white noise, the velocity's white.
- Barometer (outdoor): the CM's height plus an offset (turn-on, then a random walk) and noise.
- Magnetometer (outdoor): the Earth's field at home (WMM) in I_b, with white noise.

Pure and seeded: :func:`sense` is a kernel on its inputs (state, its time, the packed
parameters, the sensors' memory, one row of standard normal draws); :class:`SensorModels` draws
the normals from its own generator, so a vehicle's readings depend on its seed alone.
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
    N_READING,
    S_ACCEL,
    S_BARO_H,
    S_BARO_NEW,
    S_ENC,
    S_ESC,
    S_GNSS_NEW,
    S_GNSS_T,
    S_GNSS_X,
    S_GYRO,
    S_MAG,
    S_MAG_NEW,
    S_VIS_NEW,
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

# standard normals per period: gyro 3, its bias 3, accel 3, its bias 3, encoders 6, ESC 3, vision 6;
# GNSS position walk 3, its white noise 3, velocity 3; baro offset walk 1, noise 1; magnetometer 3
N_NOISE = 41
Z_VIS, Z_GNSS_GM, Z_GNSS_W, Z_GNSS_V, Z_BARO_RW, Z_BARO, Z_MAG = 21, 27, 30, 33, 36, 37, 38
VIS_SLOTS = 8  # samples in flight per queue (latency up to 8 capture periods)
VIS_REC = 10  # a queued sample: valid, capture time, delivery step, 7 values (vision x, q; GNSS x, v, -)
M_BG, M_BA, M_SG, M_SA, M_QPREV, M_VPREV, M_INIT, M_VIS = 0, 3, 6, 9, 12, 16, 19, 20
M_GNSS = M_VIS + VIS_SLOTS * VIS_REC  # the GNSS queue
M_GNSS_ERR = M_GNSS + VIS_SLOTS * VIS_REC  # the GNSS position's Gauss-Markov error (3)
M_BARO_OFF = M_GNSS_ERR + 3  # the barometer's offset
M_PHI = M_BARO_OFF + 1  # each VA's spin phase at the last period (the ESC's mean rate)
MEM_SIZE = M_PHI + 3


class SensorKernel(NamedTuple):
    """The sensors' parameters per period, for the kernel (sigmas of one sample)."""

    dt: float
    g: float
    r_imu: tuple  # lever arm, I_b
    board_tilted: bool  # the IMU's board is misaligned from the body (r_board is not the identity)
    r_board: tuple  # its rotation from the body (M3, v_body = R v_board): ImuParams.board_rotation
    gyro_sigma: float
    gyro_bias_step: float
    gyro_lsb: float
    gyro_range: float
    accel_sigma: float
    accel_bias_step: float
    accel_lsb: float
    accel_range: float
    enc_sigma: float
    enc_lsb: float
    esc_sigma: float
    vis_every: int  # periods between captures
    vis_delay: int  # periods from capture to delivery
    vis_pos_sigma: float
    vis_att_sigma: float
    has_vision: bool
    has_gnss: bool  # GNSS, barometer, magnetometer
    gnss_every: int
    gnss_delay: int
    gnss_gm_a: float  # the walk's factor per period, exp(-dt / tau)
    gnss_gm_h: float  # its driving noise per period, horizontal and vertical: sigma sqrt(1 - a^2)
    gnss_gm_v: float
    gnss_white_h: float
    gnss_white_v: float
    gnss_vel_sigma: float
    baro_every: int
    baro_sigma: float
    baro_rw_step: float
    mag_every: int
    mag_sigma: float
    mag_w: tuple  # the Earth's field, world (ENU) [gauss]


def _whole_periods(name: str, rate: float, rate_hz: float) -> int:
    from tricopter_common.params import ParameterError

    every = rate_hz / rate
    if abs(every - round(every)) > 1e-9 or round(every) < 1:
        raise ParameterError(f"{name}: {rate:g} Hz must divide the control rate {rate_hz:g} Hz")
    return int(round(every))


def _delay_periods(name: str, latency_s: float, every: int, rate_hz: float) -> int:
    from tricopter_common.params import ParameterError

    dt = 1.0 / rate_hz
    delay = latency_s * rate_hz
    if abs(delay - round(delay)) > 1e-6:
        raise ParameterError(f"{name}: {latency_s:g} s must be a whole number of control periods ({dt:g} s)")
    if round(delay) >= VIS_SLOTS * every:
        raise ParameterError(f"{name}: {latency_s:g} s, at most {(VIS_SLOTS * every - 1) * dt:g} s at this rate")
    return int(round(delay))


def pack_sensors(s: SensorSuite, rate_hz: float, g: float) -> SensorKernel:
    """The kernel's parameters for control rate ``rate_hz``; vision's rate and latency must be
    whole numbers of periods (ParameterError otherwise)."""
    dt = 1.0 / rate_hz
    every = _whole_periods("VisionParams.rate_hz", s.vision.rate_hz, rate_hz)
    delay = _delay_periods("VisionParams.latency_s", s.vision.latency_s, every, rate_hz)
    gn = s.gnss
    g_every = _whole_periods("GnssParams.rate_hz", gn.rate_hz, rate_hz)
    g_delay = _delay_periods("GnssParams.latency_s", gn.latency_s, g_every, rate_hz)
    a = math.exp(-dt / gn.pos_gm_tau_s)
    im, en = s.imu, s.encoders
    return SensorKernel(
        dt=dt, g=float(g), r_imu=tuple(float(a) for a in im.lever_arm_b_m),
        board_tilted=bool(im.board_roll_deg or im.board_pitch_deg), r_board=im.board_rotation,
        gyro_sigma=im.gyro_noise_density / math.sqrt(dt), gyro_bias_step=im.gyro_bias_rw * math.sqrt(dt),
        gyro_lsb=im.gyro_lsb, gyro_range=im.gyro_range,
        accel_sigma=im.accel_noise_density / math.sqrt(dt), accel_bias_step=im.accel_bias_rw * math.sqrt(dt),
        accel_lsb=im.accel_lsb, accel_range=im.accel_range,
        enc_sigma=en.noise_rad, enc_lsb=en.lsb_rad, esc_sigma=s.esc.noise_rad_s,
        vis_every=every, vis_delay=delay,
        vis_pos_sigma=s.vision.pos_noise_m, vis_att_sigma=s.vision.att_noise_rad,
        has_vision=s.has_vision, has_gnss=s.has_gnss, gnss_every=g_every, gnss_delay=g_delay, gnss_gm_a=a,
        gnss_gm_h=gn.pos_gm_h_m * math.sqrt(1.0 - a * a), gnss_gm_v=gn.pos_gm_v_m * math.sqrt(1.0 - a * a),
        gnss_white_h=gn.pos_white_h_m, gnss_white_v=gn.pos_white_v_m, gnss_vel_sigma=gn.vel_noise_m_s,
        baro_every=_whole_periods("BaroParams.rate_hz", s.baro.rate_hz, rate_hz), baro_sigma=s.baro.noise_m,
        baro_rw_step=s.baro.offset_rw * math.sqrt(dt),
        mag_every=_whole_periods("MagParams.rate_hz", s.mag.rate_hz, rate_hz), mag_sigma=s.mag.noise_gauss,
        mag_w=tuple(float(c) for c in s.field_enu_gauss()))


@functools.cache
def sensor_kernel_type():
    """The numba type of a SensorKernel (the kernels' signatures)."""
    import numba

    return numba.typeof(pack_sensors(SensorSuite(), 1000.0, 9.81))


@kernel("(f8, f8, f8)")
def _quantize(x, lsb, rng):
    return min(max(lsb * math.floor(x / lsb + 0.5), -rng), rng)


@kernel("(M3,)")
def _log_so3(R):
    """The rotation vector of R (|angle| < pi)."""
    c = min(1.0, max(-1.0, 0.5 * (R[0][0] + R[1][1] + R[2][2] - 1.0)))
    th = math.acos(c)
    v = (R[2][1] - R[1][2], R[0][2] - R[2][0], R[1][0] - R[0][1])
    k = 0.5 if th < 1e-7 else 0.5 * th / math.sin(th)
    return (k * v[0], k * v[1], k * v[2])


@kernel("(f8[::1], i8)")
def joint_readings(y, i):
    """(theta_1, theta_2, phi') of VA i in state y (docs/model.md 2.8): the truth the encoders and
    the ESC measure."""
    o = Y_VA0 + Y_VA_STRIDE * i
    Ri = v3.quat_to_rot(v3.at4(y, o))
    M = v3.quat_to_rot(v3.GIMBAL_MOUNT_Q)
    qm = v3.mtv(M, (Ri[0][2], Ri[1][2], Ri[2][2]))  # M^T q
    th2 = math.asin(min(1.0, max(-1.0, qm[0])))
    th1 = math.atan2(-qm[1], qm[2]) if qm[1] * qm[1] + qm[2] * qm[2] > 1e-24 else 0.0
    c, s = v3.spin_phase(Ri)
    # the VA's rate relative to the base in G_i: (cos t2 t1', t2', sin t2 t1' + phi')
    w_g = v3.to_gimbal(c, s, v3.at3(y, o + Y_VA_W))
    # G_i^T omega_b: G_i = M R_x(t1) R_y(t2)
    wm = v3.mtv(M, v3.at3(y, Y_W))  # M^T omega_b
    c1, s1, c2, s2 = math.cos(th1), math.sin(th1), math.cos(th2), math.sin(th2)
    wx = (wm[0], c1 * wm[1] + s1 * wm[2], -s1 * wm[1] + c1 * wm[2])  # R_x(t1)^T
    wg_b = (c2 * wx[0] - s2 * wx[2], wx[1], s2 * wx[0] + c2 * wx[2])  # R_y(t2)^T
    rel = v3.sub(w_g, wg_b)
    th1_dot = rel[0] / c2 if abs(c2) > 1e-6 else 0.0
    return th1, th2, rel[2] - th1_dot * s2


@kernel("(f8[::1], i8, f8, f8, UniTuple(f8, 7))")
def _enqueue(mem, base, t, deliver, vals):
    """A sample captured at t into the queue at mem[base:] (VIS_SLOTS records), due at step deliver."""
    for j in range(VIS_SLOTS):
        o = base + VIS_REC * j
        if mem[o] == 0.0:
            mem[o] = 1.0
            mem[o + 1] = t
            mem[o + 2] = deliver
            for a in range(7):
                mem[o + 3 + a] = vals[a]
            return


@kernel("(f8[::1], i8, i8, f8[::1], i8, i8, i8, i8)")
def _deliver(mem, base, k, out, o_new, o_t, o_vals, n):
    """The oldest sample of the queue at mem[base:] that is due at step k into out (its first n
    values at o_vals), flagged at o_new; none: the flag stays 0."""
    best = -1
    for j in range(VIS_SLOTS):
        o = base + VIS_REC * j
        if mem[o] != 0.0 and mem[o + 2] <= k and (best < 0 or mem[o + 1] < mem[base + VIS_REC * best + 1]):
            best = j
    if best >= 0:
        o = base + VIS_REC * best
        out[o_new] = 1.0
        out[o_t] = mem[o + 1]
        for a in range(n):
            out[o_vals + a] = mem[o + 3 + a]
        mem[o] = 0.0


@kernel("(f8[::1], i8, S, f8[::1], f8[::1], f8[::1], none)", types={"S": lambda: sensor_kernel_type()}, entry=True,
        variants={"outdoor": "(f8[::1], i8, S, f8[::1], f8[::1], f8[::1], b1)"})
# C901: a compiled kernel, kept whole: its branches are the method, and splitting it would add only calls
def sense(y, k, S, mem, z, out, outdoor):  # noqa: C901
    """The readings of period k (time k dt) from the true state y into out (N_READING); mem:
    the sensors' memory (biases, scale factors, the last period's attitude and IMU velocity,
    vision in flight); z: N_NOISE standard normals for this period. outdoor: None compiles no
    GNSS, barometer or magnetometer (the indoor variant, "plant.sensor_models"), True all of it
    ("plant.sensor_models:outdoor"; S.has_gnss then says whether they read)."""
    R = v3.quat_to_rot(v3.at4(y, Y_Q))
    w_b = v3.at3(y, Y_W)
    v_imu = v3.add(v3.at3(y, Y_V), v3.mv(R, v3.cross(w_b, S.r_imu)))
    gvec = (0.0, 0.0, -S.g)
    if mem[M_INIT] == 0.0:  # the first period: at rest as far as the IMU knows
        gyro_t = w_b
        a_mean = (0.0, 0.0, 0.0)
        f_t = v3.mtv(R, v3.sub(a_mean, gvec))
        mem[M_INIT] = 1.0
    else:
        Rp = v3.quat_to_rot(v3.at4(mem, M_QPREV))
        gyro_t = v3.scale(1.0 / S.dt, _log_so3(v3.mtm(Rp, R)))
        a_mean = v3.scale(1.0 / S.dt, v3.sub(v_imu, v3.at3(mem, M_VPREV)))
        sf = v3.sub(a_mean, gvec)
        f_t = v3.scale(0.5, v3.add(v3.mtv(Rp, sf), v3.mtv(R, sf)))
    if S.board_tilted:  # into the board's axes, which the IMU measures in
        gyro_t = v3.mtv(S.r_board, gyro_t)
        f_t = v3.mtv(S.r_board, f_t)
    for a in range(4):
        mem[M_QPREV + a] = y[Y_Q + a]
    for a in range(3):
        mem[M_VPREV + a] = v_imu[a]
    for a in range(3):
        g_m = mem[M_SG + a] * gyro_t[a] + mem[M_BG + a] + S.gyro_sigma * z[a]
        out[S_GYRO + a] = _quantize(g_m, S.gyro_lsb, S.gyro_range)
        mem[M_BG + a] += S.gyro_bias_step * z[3 + a]
        a_m = mem[M_SA + a] * f_t[a] + mem[M_BA + a] + S.accel_sigma * z[6 + a]
        out[S_ACCEL + a] = _quantize(a_m, S.accel_lsb, S.accel_range)
        mem[M_BA + a] += S.accel_bias_step * z[9 + a]
    for i in range(3):
        th1, th2, spin = joint_readings(y, i)
        for j, th in ((0, th1), (1, th2)):
            m = th + S.enc_sigma * z[12 + 2 * i + j]
            m = S.enc_lsb * math.floor(m / S.enc_lsb + 0.5)
            out[S_ENC + 2 * i + j] = math.atan2(math.sin(m), math.cos(m))  # wrapped to (-pi, pi]
        c, sn = v3.spin_phase(v3.quat_to_rot(v3.at4(y, Y_VA0 + Y_VA_STRIDE * i)))
        phi = math.atan2(sn, c)
        if mem[M_INIT] == 2.0:
            d = phi - mem[M_PHI + i]
            spin = math.atan2(math.sin(d), math.cos(d)) / S.dt  # the mean (|phi'| < pi / dt: 3142 rad/s at 1 kHz)
        mem[M_PHI + i] = phi
        out[S_ESC + i] = spin + S.esc_sigma * z[18 + i]
    mem[M_INIT] = 2.0  # (the ESC's phases are set)
    out[S_VIS_NEW] = 0.0
    out[S_GNSS_NEW] = 0.0
    out[S_BARO_NEW] = 0.0
    out[S_MAG_NEW] = 0.0
    if S.has_vision:  # capture on its grid, deliver the oldest sample that is due
        if k % S.vis_every == 0:
            e = (S.vis_att_sigma * z[Z_VIS + 3], S.vis_att_sigma * z[Z_VIS + 4], S.vis_att_sigma * z[Z_VIS + 5])
            th = v3.norm(e)
            sh = 0.5 if th < 1e-12 else math.sin(0.5 * th) / th
            qe = (math.cos(0.5 * th), sh * e[0], sh * e[1], sh * e[2])
            qm = v3.quat_mul(v3.at4(y, Y_Q), qe)  # noise on the right: about the body's axes
            _enqueue(mem, M_VIS, k * S.dt, k + S.vis_delay,
                     (y[Y_X] + S.vis_pos_sigma * z[Z_VIS], y[Y_X + 1] + S.vis_pos_sigma * z[Z_VIS + 1],
                      y[Y_X + 2] + S.vis_pos_sigma * z[Z_VIS + 2], qm[0], qm[1], qm[2], qm[3]))
        _deliver(mem, M_VIS, k, out, S_VIS_NEW, S_VIS_T, S_VIS_X, 7)
    if outdoor is not None and S.has_gnss:
        # the position error walks every period (a Gauss-Markov process); a fix samples it
        for a in range(3):
            drive = S.gnss_gm_v if a == 2 else S.gnss_gm_h
            mem[M_GNSS_ERR + a] = S.gnss_gm_a * mem[M_GNSS_ERR + a] + drive * z[Z_GNSS_GM + a]
        mem[M_BARO_OFF] += S.baro_rw_step * z[Z_BARO_RW]
        if k % S.gnss_every == 0:
            wh, wv, sv, e = S.gnss_white_h, S.gnss_white_v, S.gnss_vel_sigma, M_GNSS_ERR
            _enqueue(mem, M_GNSS, k * S.dt, k + S.gnss_delay,
                     (y[Y_X] + mem[e] + wh * z[Z_GNSS_W], y[Y_X + 1] + mem[e + 1] + wh * z[Z_GNSS_W + 1],
                      y[Y_X + 2] + mem[e + 2] + wv * z[Z_GNSS_W + 2], y[Y_V] + sv * z[Z_GNSS_V],
                      y[Y_V + 1] + sv * z[Z_GNSS_V + 1], y[Y_V + 2] + sv * z[Z_GNSS_V + 2], 0.0))
        _deliver(mem, M_GNSS, k, out, S_GNSS_NEW, S_GNSS_T, S_GNSS_X, 6)
        if k % S.baro_every == 0:
            out[S_BARO_NEW] = 1.0
            out[S_BARO_H] = y[Y_X + 2] + mem[M_BARO_OFF] + S.baro_sigma * z[Z_BARO]
        if k % S.mag_every == 0:
            m_b = v3.mtv(R, S.mag_w)
            out[S_MAG_NEW] = 1.0
            for a in range(3):
                out[S_MAG + a] = m_b[a] + S.mag_sigma * z[Z_MAG + a]


class SensorModels:
    """One vehicle's sensors: packed parameters, memory and its own noise generator."""

    def __init__(self, suite: SensorSuite, rate_hz: float, g: float) -> None:
        from plant.kernels import sensor_kernels
        from tricopter_common import jit

        jit.load(sensor_kernels(suite.has_gnss))  # a no-op once loaded
        self.suite = suite
        self.outdoor = True if suite.has_gnss else None  # sense()'s variant argument
        self.S = pack_sensors(suite, rate_hz, g)
        self.rng = np.random.default_rng(suite.seed)
        self.mem = np.zeros(MEM_SIZE)
        im = suite.imu
        self.mem[M_BG:M_BG + 3] = self.rng.normal(0.0, im.gyro_turn_on_bias, 3)
        self.mem[M_BA:M_BA + 3] = self.rng.normal(0.0, im.accel_turn_on_bias, 3)
        self.mem[M_SG:M_SG + 3] = 1.0 + self.rng.normal(0.0, im.gyro_scale_error, 3)
        self.mem[M_SA:M_SA + 3] = 1.0 + self.rng.normal(0.0, im.accel_scale_error, 3)
        gn = suite.gnss  # the walk and the offset start in their stationary spread
        self.mem[M_GNSS_ERR:M_GNSS_ERR + 3] = self.rng.normal(0.0, 1.0, 3) * (gn.pos_gm_h_m, gn.pos_gm_h_m,
                                                                              gn.pos_gm_v_m)
        self.mem[M_BARO_OFF] = self.rng.normal(0.0, suite.baro.turn_on_offset_m)
        self.out = np.zeros(N_READING)
        self._sense = jit.entry(sense, "outdoor" if suite.has_gnss else None)  # no numba dispatch per call
        self._block = np.zeros((0, N_NOISE))  # pre-drawn normals for read() without z
        self._next = 0

    def normals(self, n: int) -> NDArray[np.float64]:
        """The next n periods' standard normal draws (n, N_NOISE)."""
        return self.rng.standard_normal((n, N_NOISE))

    def read(self, y: NDArray[np.float64], k: int, z: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
        """Period k's readings from true state y (an internal buffer)."""
        if z is None:  # from a block drawn 1000 periods at a time (one draw costs more than the models)
            if self._next >= self._block.shape[0]:
                self._block, self._next = self.normals(1000), 0
            z = self._block[self._next]
            self._next += 1
        else:
            z = np.ascontiguousarray(z, dtype=float)
        self._sense(np.ascontiguousarray(y, dtype=np.float64), int(k), self.S, self.mem, z, self.out, self.outdoor)
        return self.out

    @property
    def gyro_bias(self) -> NDArray[np.float64]:
        return self.mem[M_BG:M_BG + 3].copy()

    @property
    def accel_bias(self) -> NDArray[np.float64]:
        return self.mem[M_BA:M_BA + 3].copy()

    @property
    def gnss_error(self) -> NDArray[np.float64]:
        """The GNSS position's slow error now (world) [m]."""
        return self.mem[M_GNSS_ERR:M_GNSS_ERR + 3].copy()

    @property
    def baro_offset(self) -> float:
        return float(self.mem[M_BARO_OFF])
