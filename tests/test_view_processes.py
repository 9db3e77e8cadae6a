"""The live view as a viewer meets it (vehicle 66: the plant at half real time, the autopilot on the
indoor sensors, the view process sitl/view/process.py; a Foxglove WebSocket client,
tests/foxglove_ws_client.py, with foxglove.sdk.v1): the channels advertised, the frame tree's base
pose equal to the plant's truth at the same simulated time, each VA frame's z axis the rotor axis
of that truth, the scene's entities, the plots, and the server's time on simulated time. Rolled
60 deg in an offboard pose, so the view is checked away from level."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from sitl.client import VehicleClient
from tests.foxglove_ws_client import FoxgloveClient
from tests.procs import Proc
from tricopter_common import so3
from tricopter_common.layout import va_q
from tricopter_common.messages import FlightMode, Kernels, Result

VID = 66
PORT = 18766
SENSORS = ["--sensors", "indoor"]


@pytest.fixture
def vehicle(tmp_path):
    ps = [Proc("ap", "autopilot.process", ["--vehicle-id", str(VID), *SENSORS], tmp_path),
          Proc("pl", "plant.process", ["--vehicle-id", str(VID), "--speed", "0.5", *SENSORS], tmp_path),
          Proc("view", "sitl.view.process", ["--vehicle-id", str(VID), "--view-port", str(PORT)], tmp_path)]
    vc = VehicleClient(VID)
    try:
        # ready (sitl/readiness.py): the autopilot's kernels in and a fresh plant state (on its estimate)
        assert vc.wait_for(lambda _v: vc.status is not None and vc.y is not None and Kernels.FLIGHT in
                           Kernels(int(vc.status["kernels"])) and vc.status["state_age_s"] < 0.5, 180), \
            "\n".join(p.log()[-1500:] for p in ps)
        yield vc, ps
    finally:
        vc.close()
        for p in ps:
            p.stop()
            assert not p.alive()


def test_the_view_shows_the_truth_at_its_simulated_time(vehicle):
    vc, ps = vehicle
    assert vc.arm().result == Result.ACCEPTED
    assert vc.takeoff(1.5).result == Result.ACCEPTED
    assert vc.wait_for(lambda _v: vc.status["mode"] == FlightMode.HOLD, 120), vc.texts[-5:]
    R = so3.rot_x(math.radians(60.0))
    x = np.array([0.0, 0.0, vc.y[2]])
    deadline = time.monotonic() + 120
    for _ in range(6000):  # offboard at (here, rolled 60 deg), 20 Hz of wall time, until it holds it
        vc.setpoint(x_w=x, R_wb=R)
        if vc.status["mode"] != FlightMode.OFFBOARD:
            vc.set_mode(FlightMode.OFFBOARD)
        Rb = so3.quat_to_rot(vc.y[3:7])
        roll = math.degrees(math.atan2(Rb[2, 1], Rb[2, 2]))
        if abs(roll - 60.0) < 2.0 or time.monotonic() > deadline:
            break
        time.sleep(0.05)
    assert abs(roll - 60.0) < 2.0, (roll, vc.texts[-5:])

    with FoxgloveClient(f"ws://127.0.0.1:{PORT}") as c:
        plot = f"/vehicle_{VID}/plot"
        chans = c.wait_for_topics(["/tf", "/tf_est", "/scene", plot], 10)
        assert chans["/tf"].schema_name == "foxglove.FrameTransforms" and chans[plot].encoding == "json"
        c.subscribe(ch.id for ch in chans.values())
        for _ in range(200):  # a few seconds of messages, the setpoint kept fresh (bounded)
            vc.setpoint(x_w=x, R_wb=R)
            c.wait_until(lambda: False, 0.05)
            if len(c.messages_on("/tf")) > 40 and c.messages_on("/scene") and c.messages_on(plot):
                break
        assert "time" in [s.lower() for s in c.received.server_info["capabilities"]]
        tfs = c.decoded("/tf")
        tfs_est = c.decoded("/tf_est")
        scenes = c.decoded("/scene")
        plots = c.decoded(plot)
        times = list(c.received.times_ns)

    # the frame tree: the base and each VA's axis equal the truth of the same simulated time
    checked = 0
    for t_ns, m in tfs:
        truth = vc.state_at(t_ns)
        base = [tr for tr in m.transforms if tr.child_frame_id == f"base_{VID}"]
        if not base or truth is None or truth[0] != t_ns:
            continue
        y = truth[1]
        tr = base[0]
        assert tr.timestamp.seconds * 10**9 + tr.timestamp.nanos == t_ns
        assert np.allclose([tr.translation.x, tr.translation.y, tr.translation.z], y[0:3], atol=1e-9)
        q = np.array([tr.rotation.w, tr.rotation.x, tr.rotation.y, tr.rotation.z])
        assert np.allclose(q, y[3:7], atol=1e-9) or np.allclose(q, -y[3:7], atol=1e-9)
        for i in range(3):
            va = next(t for t in m.transforms if t.child_frame_id == f"va_{VID}_{i}")
            qg = np.array([va.rotation.w, va.rotation.x, va.rotation.y, va.rotation.z])
            axis_view = so3.quat_to_rot(qg)[:, 2]
            axis_truth = so3.quat_to_rot(y[va_q(i)])[:, 2]  # q_i = Q_i e3 in I_b
            assert np.allclose(axis_view, axis_truth, atol=1e-9), (i, axis_view, axis_truth)
        checked += 1
    assert checked >= 10, (checked, len(tfs))
    # the estimate's tree too (the autopilot flies on it)
    assert any(tr.child_frame_id == f"base_{VID}_est" for _, m in tfs_est for tr in m.transforms)
    # the scene: the base, its three VAs with their rings and a thrust arrow each, the reference ghost, the trail
    ids = {e.id for _, s in scenes for e in s.entities}
    assert {f"base_{VID}", f"ref_{VID}", f"trail_{VID}",
            *(f"{k}_{VID}_{i}" for k in ("va", "outer", "thrust") for i in range(3))} <= ids, ids
    # the first scene the viewer gets has every entity (it subscribed); then the thrust arrows come in
    # each, the trail in one of SLOW_EVERY and the bodies in one of STATIC_EVERY (the viewer keeps them)
    with_trail = [any(e.id == f"trail_{VID}" for e in s.entities) for _, s in scenes]
    with_base = [any(e.id == f"base_{VID}" for e in s.entities) for _, s in scenes]
    assert with_base[0] and with_trail[0]
    assert all(any(e.id == f"thrust_{VID}_0" for e in s.entities) for _, s in scenes)
    assert len(scenes) < 3 or 0 < sum(with_trail) < len(scenes), with_trail
    assert len(scenes) < 3 or sum(with_base) <= sum(with_trail), (with_base, with_trail)
    th0 = next(e for _, s in scenes for e in s.entities if e.id == f"thrust_{VID}_0")
    assert len(th0.arrows) == 1 and th0.arrows[0].shaft_length > 0.0
    # the plots: rolled 60 deg, the continuous rotation vector's angle and a reference
    t_p, p = plots[-1]
    assert math.degrees(np.linalg.norm(p["rotvec_rad"])) == pytest.approx(60.0, abs=3.0) and p["psi"] is not None
    assert p["mode"] == "OFFBOARD" and t_p == round(p["t_s"] * 1e9)
    # the server's time: simulated, non-decreasing, and at half real time slower than the wall clock
    assert times and all(b >= a for a, b in zip(times, times[1:], strict=False))
    assert times[-1] <= vc.t_ns + 10**9
    assert all(p.alive() for p in ps)
