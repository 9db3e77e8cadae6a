"""The sensor models (plant/sensor_models.py) and their parameters (tricopter_common/sensor_params.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from plant.sensor_models import N_NOISE, SensorModels, pack_sensors
from plant.state import make_state
from tricopter_common import gimbal, so3
from tricopter_common.layout import READING, STATE, va_q, va_w
from tricopter_common.params import ParameterError
from tricopter_common.sensor_params import (
    BaroParams,
    EncoderParams,
    EscParams,
    GnssParams,
    ImuParams,
    MagParams,
    SensorSuite,
    VisionParams,
)

G = 9.81
Z0 = np.zeros(N_NOISE)  # no noise draws


def _still(R_wb=None) -> np.ndarray:
    """At rest in the air (a hover: the rotors hold it up), VAs rotated and spinning."""
    R_bi = [gimbal.gimbal_frame(0.3, -0.2) @ so3.rot_z(1.0), gimbal.gimbal_frame(-0.5, 0.1), np.eye(3)]
    return make_state(x=(1.0, 2.0, 3.0), R_wb=R_wb, R_bi=R_bi,
                      omega_m=[(0.0, 0.0, 100.0), (0.0, 0.0, -90.0), (0.0, 0.0, 110.0)])


def test_a_still_imu_reads_gravity_and_its_biases():
    s = SensorModels(SensorSuite(), 1000.0, G)
    R = so3.rot_x(0.4) @ so3.rot_y(-0.2)
    y = _still(R)
    for k in range(3):  # after the first period: the mean rate and specific force of a still base
        rd = s.read(y, k, Z0)
    lsb_g, lsb_a = s.suite.imu.gyro_lsb, s.suite.imu.accel_lsb
    assert np.allclose(rd[READING.GYRO], s.gyro_bias, atol=lsb_g)
    f = R.T @ (0.0, 0.0, G)  # specific force of a body held still
    scale = s.mem[9:12]
    assert np.allclose(rd[READING.ACCEL], scale * f + s.accel_bias, atol=lsb_a)
    assert np.all(np.abs(rd[READING.ACCEL] / lsb_a - np.round(rd[READING.ACCEL] / lsb_a)) < 1e-6)  # quantized


def test_the_accelerometer_measures_at_its_lever_arm():
    """A base turning at a constant rate: the IMU's point circles the CM, a centripetal specific force."""
    imu = ImuParams(lever_arm_b_m=(0.1, 0.0, 0.0), gyro_turn_on_bias=0.0, accel_turn_on_bias=0.0,
                    gyro_scale_error=0.0, accel_scale_error=0.0, bits=32)
    s = SensorModels(SensorSuite(imu=imu), 1000.0, G)
    w = 5.0
    for k in range(4):
        R = so3.rot_z(w * k * 1e-3)
        rd = s.read(make_state(R_wb=R, omega_b=(0.0, 0.0, w)), k, Z0)
    assert rd[READING.GYRO][2] == pytest.approx(w, rel=1e-6)
    assert rd[READING.ACCEL] == pytest.approx((-w * w * 0.1, 0.0, G), abs=2e-3)  # -w^2 r, and gravity


def test_saturation():
    imu = ImuParams(accel_range=2.0 * G)
    s = SensorModels(SensorSuite(imu=imu), 1000.0, G)
    y = make_state(v=(0.0, 0.0, 0.0))
    s.read(y, 0, Z0)
    y2 = y.copy()
    y2[STATE.V] = (0.0, 0.0, 1.0)  # +1 m/s in 1 ms: 1000 m/s^2
    rd = s.read(y2, 1, Z0)
    assert rd[READING.ACCEL][2] == pytest.approx(2.0 * G)


def test_encoders_and_esc_read_the_gimbal():
    s = SensorModels(SensorSuite(encoders=EncoderParams(noise_rad=0.0)), 1000.0, G)
    y = _still()
    rd = s.read(y, 0, Z0)
    lsb = s.suite.encoders.lsb_rad
    for i in range(3):
        th1, th2, _ = gimbal.joint_angles(so3.quat_to_rot(y[va_q(i)]))
        assert rd[READING.ENC][2 * i:2 * i + 2] == pytest.approx((th1, th2), abs=lsb / 2 + 1e-12)
        spin = gimbal.joint_rates(so3.quat_to_rot(y[va_q(i)]), y[va_w(i)], y[STATE.W])[2]
        assert rd[READING.ESC][i] == pytest.approx(spin, abs=1e-9)


def test_vision_arrives_its_latency_after_capture():
    vis = VisionParams(rate_hz=100.0, latency_s=0.005)
    s = SensorModels(SensorSuite(vision=vis), 1000.0, G)
    y = _still()
    got = []
    for k in range(40):
        rd = s.read(y, k, Z0)
        if rd[READING.VIS_NEW]:
            got.append((k, rd[READING.VIS_T]))
            assert rd[READING.VIS_X] == pytest.approx(y[STATE.X])
    assert got == [(5, 0.0), (15, 0.01), (25, 0.02), (35, 0.03)]


def test_noise_has_its_datasheet_size():
    """Gyro noise per sample: density / sqrt(dt) (2.8 mdps/sqrt(Hz) at 1 kHz: 1.5 mrad/s)."""
    s = SensorModels(SensorSuite(imu=ImuParams(gyro_bias_rw=0.0)), 1000.0, G)
    y = _still()
    g = np.array([s.read(y, k)[READING.GYRO].copy() for k in range(4000)])[1:]
    want = math.radians(2.8e-3) * math.sqrt(1000.0)
    assert np.std(g, axis=0) == pytest.approx([want] * 3, rel=0.1)


def test_parameters_are_validated():
    with pytest.raises(ParameterError, match="lever_arm_b_m"):
        ImuParams(lever_arm_b_m=(0.0, 0.0, 2.0))
    with pytest.raises(ParameterError, match="gyro_noise_density"):
        ImuParams(gyro_noise_density=float("nan"))
    with pytest.raises(ParameterError, match="profile"):
        SensorSuite(profile="sonar")
    with pytest.raises(ParameterError, match="GnssParams.latency_s"):
        GnssParams(latency_s=0.5)
    with pytest.raises(ParameterError, match="BaroParams.noise_m"):
        BaroParams(noise_m=0.0)
    with pytest.raises(ParameterError, match="MagParams.noise_gauss"):
        MagParams(noise_gauss=float("inf"))
    with pytest.raises(ParameterError, match="SensorSuite.gnss"):
        SensorSuite(gnss=BaroParams())
    with pytest.raises(ParameterError, match="GnssParams.rate_hz"):
        pack_sensors(SensorSuite(gnss=GnssParams(rate_hz=3.0)), 1000.0, G)
    with pytest.raises(ParameterError, match="rate_hz"):
        pack_sensors(SensorSuite(vision=VisionParams(rate_hz=300.0)), 1000.0, G)
    with pytest.raises(ParameterError, match="latency_s"):
        pack_sensors(SensorSuite(vision=VisionParams(latency_s=0.0005)), 1000.0, G)


def test_the_same_seed_gives_the_same_readings():
    y = _still()
    a = SensorModels(SensorSuite(seed=3), 1000.0, G)
    b = SensorModels(SensorSuite(seed=3), 1000.0, G)
    c = SensorModels(SensorSuite(seed=4), 1000.0, G)
    ra = [a.read(y, k).copy() for k in range(20)]
    assert all(np.array_equal(r, b.read(y, k)) for k, r in enumerate(ra))
    assert not all(np.array_equal(r, c.read(y, k)) for k, r in enumerate(ra))


def test_outdoor_gnss_baro_and_mag_read_the_truth_with_their_errors():
    """No noise draws: the fix is the truth plus the walk's error, due its latency after the
    epoch; the barometer the height plus its offset; the magnetometer the home's field in I_b.
    Indoors none of them flies, and outdoors no vision."""
    R = so3.rot_x(math.pi) @ so3.rot_z(0.4)  # upside down, turned
    y = _still(R)
    y[STATE.V] = (0.3, -0.2, 0.1)
    suite = SensorSuite(profile="outdoor", gnss=GnssParams(latency_s=0.05))
    s = SensorModels(suite, 1000.0, G)
    err0, off0 = s.gnss_error, s.baro_offset
    assert np.linalg.norm(err0) > 0.0 and off0 != 0.0
    fixes = []
    for k in range(0, 251):
        r = s.read(y, k, Z0).copy()
        assert r[READING.VIS_NEW] == 0.0
        if r[READING.GNSS_NEW]:
            fixes.append((k, r[READING.GNSS_T], r[READING.GNSS_X].copy(), r[READING.GNSS_V].copy()))
        assert r[READING.BARO_NEW] == (1.0 if k % 20 == 0 else 0.0)
        assert r[READING.MAG_NEW] == (1.0 if k % 10 == 0 else 0.0)
        if k == 0:
            np.testing.assert_allclose(r[READING.MAG], R.T @ np.array(suite.field_enu_gauss()), atol=1e-12)
            assert r[READING.BARO_H] == pytest.approx(y[2] + off0)
    assert [f[0] for f in fixes] == [50, 150, 250]  # 10 Hz, 50 ms late
    a = math.exp(-1e-3 / suite.gnss.pos_gm_tau_s)
    for k, t, x, v in fixes:
        kc = round(t * 1000)
        assert kc == k - 50
        np.testing.assert_allclose(x, y[STATE.X] + err0 * a ** (kc + 1), atol=1e-12)  # the walk, undriven
        np.testing.assert_allclose(v, y[STATE.V], atol=1e-12)
    indoor = SensorModels(SensorSuite(), 1000.0, G).read(y, 0, Z0)
    assert indoor[READING.GNSS_NEW] == indoor[READING.BARO_NEW] == indoor[READING.MAG_NEW] == 0.0


def test_the_gnss_error_has_its_stated_accuracy():
    """Over many independent receivers, the horizontal error's 95th percentile is the stated
    h95 (the walk starts in its stationary spread), for both presets."""
    y = _still()
    for gn in (GnssParams.standard(), GnssParams.rtk()):
        d = []
        for seed in range(400):
            s = SensorModels(SensorSuite(profile="outdoor", gnss=gn, seed=seed), 1000.0, G)
            r = None
            for k in range(51):
                r = s.read(y, k)
            assert r[READING.GNSS_NEW] == 1.0
            d.append(np.hypot(*(r[READING.GNSS_X][:2] - y[STATE.X][:2])))
        assert np.percentile(d, 95) == pytest.approx(gn.h95_m, rel=0.15)
    assert GnssParams.standard().cep_m == pytest.approx(1.5, rel=0.01)  # NEO-M9N: 1.5 m CEP
    assert GnssParams.rtk().cep_m == pytest.approx(0.011, rel=0.05)  # ZED-F9P: 0.01 m + 1 ppm at 1 km


def test_the_esc_gives_the_spins_mean_rate_over_the_period():
    """As an ESC counts commutations: the spin phase's turn since the last period / dt, whatever
    the rate at the period's end (the first period: the rate itself)."""
    s = SensorModels(SensorSuite(esc=EscParams(noise_rad_s=0.0)), 1000.0, G)
    y0 = _still()
    r0 = s.read(y0, 0, Z0).copy()
    y1 = y0.copy()
    for i, turn in enumerate((0.05, -0.2, 1.0)):
        y1[va_q(i)] = so3.rot_to_quat(so3.quat_to_rot(y0[va_q(i)]) @ so3.rot_z(turn))
    r1 = s.read(y1, 1, Z0)
    np.testing.assert_allclose(r1[READING.ESC], (50.0, -200.0, 1000.0), atol=1e-6)
    for i in range(3):
        inst = gimbal.joint_rates(so3.quat_to_rot(y0[va_q(i)]), y0[va_w(i)], y0[STATE.W])[2]
        assert r0[READING.ESC][i] == pytest.approx(inst, abs=1e-9)
