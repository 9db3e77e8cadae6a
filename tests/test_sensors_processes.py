"""Flying on sensors across the real processes (--sensors indoor): the autopilot reads the plant's
sensor readings, never its truth, and flies on its estimate."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from sitl.client import VehicleClient
from tests.procs import Vehicle, wait
from tricopter_common import messages as msg
from tricopter_common import topics
from tricopter_common.layout import N_STATE, STATE
from tricopter_common.messages import FlightMode, Result
from tricopter_common.transport import ZenohOptions, default_endpoint, open_session

VID = 120
INDOOR = ["--sensors", "indoor"]


@pytest.fixture
def indoor(tmp_path):
    v = Vehicle(VID, tmp_path, INDOOR, INDOOR)
    try:
        yield v
    finally:
        v.stop()
        assert not v.plant.alive() and not v.ap.alive()


def test_the_autopilot_reads_the_readings_never_the_truth_and_flies_on_its_estimate(indoor):
    # At the Zenoh level, with only the plant and the autopilot on the network: publishers of this
    # test on the exchange keys see who subscribes. The readings have a subscriber (the autopilot,
    # once its ground kernels and estimator are in); the true states and the truth's telemetry none.
    s = open_session(ZenohOptions(connect=[default_endpoint(VID)]))
    try:
        probes = {t.name: s.declare_publisher(t.key(VID)) for t in (topics.SENSORS, topics.STATES, topics.TELEMETRY)}
        assert wait(lambda: probes["sensors"].matching_status.matching, 90), indoor.logs()
        time.sleep(1.0)  # the autopilot has declared all its subscribers by now (they come before the readings')
        assert not probes["states"].matching_status.matching
        assert not probes["telemetry"].matching_status.matching
    finally:
        s.close()

    estimates: list[tuple[int, np.ndarray]] = []
    lock = threading.Lock()
    with VehicleClient(VID) as c:
        def on_estimate(sample) -> None:
            b = sample.payload.to_bytes()
            h = msg.decode_header(b, msg.Kind.STATE)
            with lock:
                estimates.append((h.t_ns, np.array(msg.floats(b, msg.Kind.STATE)[:N_STATE])))

        sub = c.session.declare_subscriber(topics.ESTIMATE.key(VID), on_estimate)
        ready = c.wait_for(lambda c: c.status is not None and c.status["state_age_s"] < 0.3 and c.y is not None, 60)
        assert ready, indoor.logs()
        assert c.arm().result == Result.ACCEPTED
        assert c.takeoff(1.5).result == Result.ACCEPTED
        assert c.wait_for(lambda c: c.status["mode"] == FlightMode.HOLD, 60), (c.texts, indoor.logs())
        t_hold = c.t_ns
        assert c.wait_for(lambda c: c.t_ns - t_hold > 2e9, 30)  # 2 s of hover
        # the truth (TELEMETRY, which this test reads and the autopilot does not): at the hold
        assert abs(c.y[STATE.X][2] - 1.65) < 0.02 and np.linalg.norm(c.y[STATE.X][:2]) < 0.02
        with lock:
            est = list(estimates)
        assert est, "no estimate arrived"
        t_est, y_est = est[-1]
        assert abs(t_est - c.t_ns) < 0.5e9  # a current one
        assert np.linalg.norm(y_est[STATE.X] - c.y[STATE.X]) < 0.01  # the estimate is close to the truth
        assert c.land().result == Result.ACCEPTED
        assert c.wait_for(lambda c: not c.status["armed"], 120), c.texts
        sub.undeclare()
    assert indoor.plant.alive() and indoor.ap.alive()


def test_outdoors_it_starts_on_the_ground_from_gnss_and_flies_on_its_estimate(tmp_path):
    """--sensors outdoor --gnss rtk across the processes: the filter starts on the ground (the
    first fix, TRIAD of the accelerometer and the magnetometer), the vehicle takes off and holds
    within the receiver's accuracy of the truth (vehicle 124)."""
    vid, outdoor = 124, ["--sensors", "outdoor", "--gnss", "rtk"]
    v = Vehicle(vid, tmp_path, outdoor, outdoor)
    try:
        with VehicleClient(vid) as c:
            ready = c.wait_for(lambda c: c.status is not None and c.status["state_age_s"] < 0.3 and c.y is not None,
                               90)
            assert ready, v.logs()
            t_ready = c.t_ns
            # 3 s of simulated time on the ground first, as a pilot waits for the estimator: a takeoff
            # within ~1 s of the filter's start held 4-7.6 cm low (CI twice; locally at --speed 1.3),
            # with the wait 0.1 cm at any speed. The autopilot has no arming check on the estimate's
            # convergence yet (PX4's EKF pre-arm checks): docs/estimator.md "Open".
            assert c.wait_for(lambda c: c.t_ns - t_ready > 3e9, 60)
            assert c.arm().result == Result.ACCEPTED
            assert c.takeoff(1.5).result == Result.ACCEPTED
            assert c.wait_for(lambda c: c.status["mode"] == FlightMode.HOLD, 60), (c.texts, v.logs())
            t_hold = c.t_ns
            assert c.wait_for(lambda c: c.t_ns - t_hold > 2e9, 30)
            # the truth: at the hold, within the RTK fix's 95 % (2.3 cm) plus the hover's own error
            assert abs(c.y[STATE.X][2] - 1.65) < 0.06 and np.linalg.norm(c.y[STATE.X][:2]) < 0.06, \
                (c.y[STATE.X], c.texts, c.plant_status, v.logs())
            assert c.land().result == Result.ACCEPTED
            assert c.wait_for(lambda c: not c.status["armed"], 120), c.texts
        assert v.plant.alive() and v.ap.alive()
    finally:
        v.stop()
        assert not v.plant.alive() and not v.ap.alive()
