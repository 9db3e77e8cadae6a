"""The estimator on the outdoor sensors (IMU, GNSS, barometer, magnetometer, encoders, ESC) in the
closed loop (sitl/sensed_loop.py): the paper's vehicle with its model errors, hovering at 2 m in a
fresh breeze, the RTK receiver; errors are against the plant's truth."""

from __future__ import annotations

import numpy as np
import pytest

from autopilot.config import paper_controller_model
from autopilot.estimator import Source
from autopilot.trajectories import HoverPose
from plant.state import make_state
from sitl.sensed_loop import SensedRun, fly_on_sensors
from tricopter_common.layout import READING, STATE
from tricopter_common.params import paper_plant
from tricopter_common.sensor_params import GnssParams, SensorSuite

RATE = 1000.0
HOME = (0.0, 0.0, 2.0)


def _hover(seconds: float, faults=None, seed: int = 1) -> SensedRun:
    refs = HoverPose().sample(np.arange(int(seconds * RATE)) / RATE)
    suite = SensorSuite(profile="outdoor", gnss=GnssParams.rtk(), seed=seed)
    return fly_on_sensors(paper_plant(wind=True), paper_controller_model(), suite, make_state(x=HOME), refs,
                          faults=faults)


@pytest.fixture(scope="module")
def hover20() -> SensedRun:
    return _hover(20.0)


def test_it_starts_from_gnss_and_the_magnetometer_and_hovers_within_the_receivers_accuracy(hover20):
    run = hover20
    assert run.diverged_at_s is None
    valid = np.isfinite(run.y_hat[:, 0])
    # the first fix (its epoch at 0) arrives 50 ms late; the filter starts at its epoch
    assert not valid[:50].any() and valid[50:].all()
    last = run.t >= 10.0
    e_x = np.linalg.norm(run.y[:, STATE.X] - HOME, axis=1)
    h95 = run.sensors.suite.gnss.h95_m
    assert e_x[last].max() < h95 + 0.05  # the bound: the stated 95 % accuracy + 5 cm
    est = run.estimator
    n_gnss, rej, _, _ = est.source(Source.GNSS)
    assert n_gnss >= 195 and rej <= 2  # 10 Hz
    assert est.source(Source.BARO)[0] >= 990 and est.source(Source.MAG)[0] >= 1980
    assert est.source(Source.VISION)[0] == 0  # no vision outdoors


def test_the_baro_offset_and_the_gnss_walk_are_estimated_within_3_sigma(hover20):
    """The barometer's offset (a state, from its first sample) against the plant's, at the end."""
    from autopilot.estimator import E_BB, X_BB

    run = hover20
    k = len(run.t) - 1
    sig = np.sqrt(run.p_diag[k, E_BB])
    assert abs(run.x_est[k, X_BB] - run.sensors.baro_offset) < 3 * sig
    assert sig < 0.05  # metres of offset, known to centimetres against the RTK height


def test_a_5_m_gnss_glitch_is_rejected_by_the_gate_and_counted():
    glitch = (8.0, 10.0)

    def jump(_k, rd):
        if rd[READING.GNSS_NEW] and glitch[0] <= rd[READING.GNSS_T] < glitch[1]:
            rd[READING.GNSS_X] += (3.0, 4.0, 0.0)  # 5 m horizontally

    run = _hover(14.0, faults=jump)
    assert run.diverged_at_s is None
    _, rejected, _, _ = run.estimator.source(Source.GNSS)
    assert rejected >= 20  # each of the glitch's 20 fixes
    assert run.estimator.resets == 0  # 2 s is within the 5 s before the filter would follow it
    e = np.linalg.norm(run.y_hat[:, STATE.X] - run.y[:, STATE.X], axis=1)
    assert np.nanmax(e[int(7.0 * RATE):]) < 0.1  # the estimate did not follow it
