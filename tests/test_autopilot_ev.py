"""The node's estimator side without processes (autopilot/node.py): EKF_EV_SRC (which vision reaches
the estimator), external vision from MAVLink (EXT_VISION), the estimator's status (EST_STATUS) and
the estimator failsafe's input. The estimator is a stand-in that records what it is given and
answers the plant's true state, so the vehicle flies as on a perfect estimate."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from autopilot.estimator import (
    C_FUSED,
    C_IN_A_ROW,
    C_LAST_CHI2,
    C_REJECTED,
    C_RESETS,
    C_SIZE,
    E_P,
    E_TH,
    E_V,
    GATE_CHI2,
)
from autopilot.failsafe import Failsafe
from autopilot.fleet import FleetExchange, deliver_events
from autopilot.params import EvSrc
from tests.test_autopilot_node import VID, Rig, _Log
from tricopter_common import messages as msg
from tricopter_common import topics
from tricopter_common.layout import N_READING, READING
from tricopter_common.messages import EstFlags, EvSource, FlightMode
from tricopter_common.sensor_params import GnssParams, SensorSuite

pytestmark = pytest.mark.usefixtures("kernels")  # tests/conftest.py
N_P = 24  # more error states than the base's 18: the node must index P only through the E_* names


class FakeEstimator:
    """Records update() and add_external_pose() calls; the estimate is the plant's true state."""

    def __init__(self, truth) -> None:
        self.truth = truth  # () -> the plant's state
        self.E = SimpleNamespace(dt=0.001)
        self.cnt = np.zeros(C_SIZE)
        self.P = np.diag(np.arange(1.0, N_P + 1.0) ** 2 * 1e-6)
        self.vis_new: list[float] = []  # READING.VIS_NEW of each update
        self.poses: list[tuple] = []
        self.accept = True
        self.fusing = True  # each update with vision counts one fused sample
        self.suite = SensorSuite(profile="outdoor", gnss=GnssParams.rtk())  # the receiver EST_STATUS reports

    def update(self, r, k, _u_prev):
        self.vis_new.append(float(r[READING.VIS_NEW]))
        if self.fusing and k % 10 == 0:
            self.cnt[C_FUSED] += 1
        return np.array(self.truth())

    def add_external_pose(self, t_capture_s, pos_w, q_wb, pos_sigma_m=None, att_sigma_rad=None) -> bool:
        self.poses.append((t_capture_s, np.array(pos_w), np.array(q_wb), pos_sigma_m, att_sigma_rad))
        return self.accept

    @property
    def rejected(self) -> int:
        return int(self.cnt[C_REJECTED])

    @property
    def fused(self) -> int:
        return int(self.cnt[C_FUSED])

    @property
    def resets(self) -> int:
        return int(self.cnt[C_RESETS])


class SensedRig(Rig):
    """Rig flying on sensors: the plant's readings in (a READINGS message, simulated vision in every
    10th), the stand-in estimator's estimate to the controller, EST_STATUS recorded."""

    def __init__(self) -> None:
        super().__init__()
        self.sent["est_status"] = []
        self.sent["estimate"] = []
        self.node.out.est_status = self.sent["est_status"].append
        self.node.out.estimate = self.sent["estimate"].append
        self.fake = FakeEstimator(lambda: self.sim.y)
        self.node.estimator = self.fake
        self.fleet = FleetExchange(VID, [self.node], self.sent["actuator"].append, _Log(), readings=True)
        self.renc = msg.BatchEncoder(msg.Kind.READINGS, VID, 1)
        self.r = np.zeros(N_READING)
        self.r[READING.GYRO] = (0.01, 0.02, 0.03)
        self.r[READING.ACCEL] = (0.1, 0.2, 9.8)

    def state(self) -> bytes:
        self.r[READING.VIS_NEW] = 1.0 if self.sim.k % 10 == 0 else 0.0
        self.renc.rec["r"] = self.r
        return self.renc.pack(self.sim.k, self.sim.t_ns)

    def ext_vision(self, t_s: float, pos_sigma: float = math.nan) -> None:
        b = msg.encode(msg.Kind.EXT_VISION, {"pos_w": (1.0, 2.0, 3.0), "q_wb": (1.0, 0.0, 0.0, 0.0),
                                             "pos_sigma_m": pos_sigma, "att_sigma_rad": math.nan,
                                             "source": int(EvSource.ODOMETRY)},
                       seq=0, t_ns=int(round(t_s * 1e9)), vehicle=VID)
        deliver_events([self.node], [(0, "ext_vision", b)])

    def est_statuses(self) -> list[tuple[msg.Header, np.ndarray]]:
        return [msg.decode(b, msg.Kind.EST_STATUS) for b in self.sent["est_status"]]


@pytest.mark.parametrize("src, sim_vision_reaches, mavlink_reaches", [
    (EvSrc.SIMULATED, True, False), (EvSrc.MAVLINK, False, True), (EvSrc.BOTH, True, True)])
def test_ekf_ev_src_selects_which_vision_reaches_the_estimator(src, sim_vision_reaches, mavlink_reaches):
    rig = SensedRig()
    rig.params.set("EKF_EV_SRC", int(src))
    rig.step(40)
    with_vision = rig.fake.vis_new[::10]  # the periods whose readings carry a simulated vision sample
    assert with_vision == [1.0 if sim_vision_reaches else 0.0] * 4
    assert set(rig.fake.vis_new[1::10]) == {0.0}
    rig.ext_vision(0.035, pos_sigma=0.02)
    if mavlink_reaches:
        (t, pos, q, ps, pa), = rig.fake.poses
        assert t == pytest.approx(0.035) and pos.tolist() == [1.0, 2.0, 3.0] and q.tolist() == [1, 0, 0, 0]
        assert ps == pytest.approx(0.02) and pa is None  # NaN: the estimator's default
        assert rig.node.ev_ignored == 0
    else:
        assert rig.fake.poses == [] and rig.node.ev_ignored == 1


def test_the_readings_are_copied_not_changed_when_simulated_vision_is_masked():
    rig = SensedRig()
    rig.params.set("EKF_EV_SRC", int(EvSrc.MAVLINK))
    b = rig.state()  # period 0: a vision sample
    rig.fleet.on_states([(rig.wall, b)])
    assert rig.fake.vis_new == [0.0]
    assert rig.fleet.dec.rec["r"][0][READING.VIS_NEW] == 1.0  # the decoder's buffer (the message) untouched


def test_an_external_pose_the_estimator_refuses_is_counted_and_a_bad_message_dropped():
    rig = SensedRig()
    rig.params.set("EKF_EV_SRC", int(EvSrc.BOTH))
    rig.step(20)
    rig.fake.accept = False
    rig.ext_vision(0.015)
    assert len(rig.fake.poses) == 1 and rig.node.drops.counts == {"ext_vision:refused_by_estimator": 1}
    rig.node.on_ext_vision(b"garbage")
    assert rig.node.drops.counts["ext_vision:truncated"] == 1 and len(rig.fake.poses) == 1
    rig.node.publish_status()
    assert rig.last_status()["dropped"] == 2


def test_on_the_truth_external_vision_is_ignored():
    rig = Rig()  # no estimator
    b = msg.encode(msg.Kind.EXT_VISION, {"pos_w": (0, 0, 1), "q_wb": (1, 0, 0, 0), "pos_sigma_m": math.nan,
                                         "att_sigma_rad": math.nan, "source": 1}, seq=0, t_ns=0, vehicle=VID)
    rig.params.set("EKF_EV_SRC", int(EvSrc.MAVLINK))
    rig.node.on_ext_vision(b)
    assert rig.node.ev_ignored == 1 and rig.ap.aid_age_s is None


def test_the_estimator_status_goes_with_each_estimate_with_sigmas_counters_and_flags():
    rig = SensedRig()
    rig.params.set("EKF_EV_SRC", int(EvSrc.BOTH))
    rig.fake.cnt[C_REJECTED], rig.fake.cnt[C_IN_A_ROW], rig.fake.cnt[C_RESETS] = 7, 2, 1
    rig.fake.cnt[C_LAST_CHI2] = 11.23
    rig.step(100)
    sts = rig.est_statuses()
    assert len(sts) == len(rig.sent["estimate"]) == 5  # every 20th period, as the estimate
    h, st = sts[-1]
    h_est, _ = msg.decode(rig.sent["estimate"][-1], msg.Kind.STATE)
    assert h.t_ns == h_est.t_ns and h.seq == h_est.seq == 80
    d = np.sqrt(np.diag(rig.fake.P))
    assert st["pos_sigma_w"].tolist() == pytest.approx(d[E_P:E_P + 3].tolist())
    assert st["vel_sigma_w"].tolist() == pytest.approx(d[E_V:E_V + 3].tolist())
    assert st["att_sigma_b"].tolist() == pytest.approx(d[E_TH:E_TH + 3].tolist())
    assert st["gyro_b"].tolist() == [0.01, 0.02, 0.03] and st["accel_b"].tolist() == [0.1, 0.2, 9.8]
    assert (st["fused"], st["rejected"], st["in_a_row"], st["resets"]) == (9, 7, 2, 1)
    assert st["last_chi2"] == pytest.approx(11.23) and st["test_ratio"] == pytest.approx(11.23 / GATE_CHI2)
    assert st["aid_age_s"] == pytest.approx(0.0)  # fused in period 80
    assert EstFlags(int(st["flags"])) == (EstFlags.INITIALISED | EstFlags.AIDED | EstFlags.REJECTING
                                          | EstFlags.SIM_VISION | EstFlags.MAVLINK_VISION)
    assert topics.EST_STATUS.kind == msg.Kind.EST_STATUS


def test_the_estimator_failsafe_lands_after_com_ekf_to_unaided_and_clears_when_fused_again():
    rig = SensedRig()
    rig.params.set("COM_EKF_TO", 0.3)
    rig.take_off()
    assert rig.ap.fm.mode == FlightMode.HOLD and not rig.ap.failsafes.active
    rig.fake.fusing = False  # vision rejected from now on
    t_stop = rig.sim.t
    for _ in range(1000):
        rig.step(1)
        if rig.ap.fm.mode != FlightMode.HOLD:
            break
    assert rig.ap.fm.mode == FlightMode.LAND  # COM_EKF_ACT default 1
    assert rig.sim.t - t_stop == pytest.approx(0.3, abs=0.02)  # on simulated time
    assert rig.last_status()["failsafe"] & Failsafe.ESTIMATOR
    said = [r for r in (msg.decode(b, msg.Kind.STATUS)[1] for b in rig.sent["status"])
            if b"failsafe: estimate unaided" in r["text"]]
    assert said and said[0]["severity"] == msg.Severity.CRITICAL
    rig.step(20)  # the next estimator status
    _, st = rig.est_statuses()[-1]
    assert not EstFlags(int(st["flags"])) & EstFlags.AIDED and st["aid_age_s"] > 0.3
    rig.fake.cnt[C_RESETS] += 1  # the estimator reset to vision: fresh; the landing is not undone
    rig.step(2)
    assert not rig.ap.failsafes.active and rig.ap.fm.mode == FlightMode.LAND


def test_no_estimator_failsafe_on_the_ground():
    rig = SensedRig()
    rig.params.set("COM_EKF_TO", 0.1)
    rig.fake.fusing = False
    rig.step(200)
    assert rig.ap.aid_age_s == pytest.approx(0.199, abs=2e-3)
    rig.command(msg.Command.ARM, 0.0)
    rig.step(300)
    assert rig.ap.fm.armed and not rig.ap.failsafes.active


def test_the_outdoor_sensors_last_readings_go_out_with_the_estimator_status():
    """GPS_RAW_INT and HIGHRES_IMU's magnetometer and height come from these (the bridge)."""
    rig = SensedRig()
    rig.step(40)
    _, st = rig.est_statuses()[-1]
    assert not EstFlags(int(st["flags"])) & (EstFlags.GNSS | EstFlags.MAG | EstFlags.BARO)
    rig.r[READING.GNSS_NEW], rig.r[READING.GNSS_T] = 1.0, 0.037
    rig.r[READING.GNSS_X], rig.r[READING.GNSS_V] = (1.0, 2.0, 3.0), (0.1, 0.2, 0.3)
    rig.r[READING.MAG_NEW], rig.r[READING.MAG] = 1.0, (0.2, 0.0, -0.4)
    rig.r[READING.BARO_NEW], rig.r[READING.BARO_H] = 1.0, 7.5
    rig.step(1)
    rig.r[READING.GNSS_NEW] = rig.r[READING.MAG_NEW] = rig.r[READING.BARO_NEW] = 0.0
    rig.r[READING.GNSS_X] = (9.0, 9.0, 9.0)  # not new: not taken
    rig.step(39)
    _, st = rig.est_statuses()[-1]
    assert EstFlags(int(st["flags"])) & (EstFlags.GNSS | EstFlags.RTK | EstFlags.MAG | EstFlags.BARO) == (
        EstFlags.GNSS | EstFlags.RTK | EstFlags.MAG | EstFlags.BARO)
    assert st["gnss_pos_w"].tolist() == [1.0, 2.0, 3.0] and st["gnss_vel_w"].tolist() == [0.1, 0.2, 0.3]
    assert st["gnss_t_s"] == 0.037 and st["gnss_h_sigma_m"] == pytest.approx(rig.fake.suite.gnss.sigma_h_m)
    assert st["mag_b_gauss"].tolist() == [0.2, 0.0, -0.4] and st["baro_h_m"] == 7.5
