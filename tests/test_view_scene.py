"""The view's pure core (sitl/view/scene.py) against a real Foxglove SDK server and MCAP writer (issue 26).

A server of the SDK on 127.0.0.1 at a free port (port 0), the frames of a known state published on
it, and the test client (tests/foxglove_ws_client.py) subscribed: the base's transform is the state's
position and quaternion, each VA frame's z axis the rotor axis R_wb R_bi e3 computed here from y,
the thrust arrows f_i * scale long, the time frames the broadcast simulated time. The same messages
written with the SDK's MCAP writer read back with the ``mcap`` package. Everything the tests check
is recomputed here from y with scipy, not with the module's own helpers.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import threading
from pathlib import Path

# the [test] extra installs the SDK, the MCAP reader and the client's libraries: a missing one fails here
import foxglove
import mcap.reader as mcap_reader
import numpy as np
import pytest
from foxglove.channels import FrameTransformsChannel, SceneUpdateChannel
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation as Rot

from sitl.view import kinematics, scene
from sitl.view import plot as vplot
from tests.foxglove_ws_client import FoxgloveClient, protobuf_class
from tricopter_common import gimbal, so3
from tricopter_common.gimbal_mount import OUTER_AXIS
from tricopter_common.layout import REF, STATE, va_q, va_w
from tricopter_common.params import sitl_vehicle

VEHICLE = 1
GEOM = scene.VehicleGeometry.from_params(sitl_vehicle())
B_F = sitl_vehicle().b_F
E3 = np.array([0.0, 0.0, 1.0])
# (theta_1, theta_2, spin phase) per VA: tilted every way, away from the lock
VA_ANGLES = ((0.3, -0.5, 1.0), (-0.7, 0.2, 2.0), (1.1, 0.9, -0.4))
SPIN_RAD_S = (-100.0, -110.0, -120.0)  # the SITL vehicle's dissipative sign


def wxyz(r: Rot) -> np.ndarray:
    x, y, z, w = r.as_quat()
    return np.array([w, x, y, z])


def rot(q_wxyz) -> Rot:
    w, x, y, z = q_wxyz
    return Rot.from_quat([x, y, z, w])


def make_y(attitude: Rot, x=(1.0, -2.0, 3.0)) -> np.ndarray:
    y = np.zeros(STATE.SIZE)
    y[STATE.X] = x
    y[STATE.Q] = wxyz(attitude)
    y[STATE.V] = (0.1, 0.2, -0.3)
    for i, (t1, t2, phi) in enumerate(VA_ANGLES):
        R_bi = gimbal.gimbal_frame(t1, t2) @ Rot.from_euler("z", phi).as_matrix()
        y[va_q(i)] = wxyz(Rot.from_matrix(R_bi))
        y[va_w(i)] = (0.2, -0.1, SPIN_RAD_S[i])
    return y


ATTITUDES = {
    "rolled_90": Rot.from_euler("zx", [30.0, 90.0], degrees=True),  # yawed 30 deg, then rolled 90
    "upside_down": Rot.from_euler("y", -179.0, degrees=True),  # Section V's start, Q(0) = R_y(-179 deg)
}


def make_ref() -> np.ndarray:
    r = np.zeros(REF.SIZE)
    r[REF.X] = (0.0, 0.0, 2.0)
    r[REF.Q] = wxyz(Rot.from_euler("x", 20.0, degrees=True))
    return r


def y_est_of(y: np.ndarray) -> np.ndarray:
    e = y.copy()
    e[STATE.X] += (0.05, -0.03, 0.02)
    e[STATE.Q] = wxyz(Rot.from_euler("z", 2.0, degrees=True) * rot(y[STATE.Q]))
    return e


def publish_frame(ch: dict, t_s: float, y: np.ndarray, r: np.ndarray, y_est: np.ndarray,
                  trail: scene.Trail, prev_rotvec=None) -> dict:
    """One frame of every channel, logged at the simulated time (as the wiring will)."""
    ns = scene.sim_ns(t_s)
    trail.update(t_s, y[STATE.X])
    ch["tf"].log(scene.frame_transforms(scene.vehicle_transforms(VEHICLE, t_s, y, GEOM, r=r)), log_time=ns)
    ch["tf_est"].log(scene.frame_transforms(scene.vehicle_transforms(VEHICLE, t_s, y_est, GEOM, est=True)),
                     log_time=ns)
    ch["scene"].log(scene.scene_update(scene.vehicle_entities(VEHICLE, t_s, y, GEOM, r=r, trail=trail)), log_time=ns)
    values = vplot.plot_values(VEHICLE, t_s, y, GEOM, r=r, rotvec_prev_rad=prev_rotvec, mode=2, margin=0.4)
    ch["plot"].log(values, log_time=ns)
    return values


def make_channels(ctx) -> dict:
    return {"tf": FrameTransformsChannel(scene.TOPIC_TF, context=ctx),
            "tf_est": FrameTransformsChannel(scene.TOPIC_TF_EST, context=ctx),
            "scene": SceneUpdateChannel(scene.TOPIC_SCENE, context=ctx),
            "plot": foxglove.Channel(vplot.plot_topic(VEHICLE), schema=vplot.PLOT_SCHEMA, context=ctx)}


class Subscriptions:
    """The server listener: which channels a client has subscribed to (the SDK calls it from its thread)."""

    def __init__(self) -> None:
        self.ids: set[int] = set()
        self.cond = threading.Condition()

    def on_subscribe(self, client, channel) -> None:  # noqa: ARG002
        with self.cond:
            self.ids.add(channel.id)
            self.cond.notify_all()

    def on_unsubscribe(self, client, channel) -> None:  # noqa: ARG002
        with self.cond:
            self.ids.discard(channel.id)

    def wait_for(self, ids, timeout_s: float = 5.0) -> bool:
        with self.cond:
            return self.cond.wait_for(lambda: set(ids) <= self.ids, timeout=timeout_s)


@pytest.fixture
def server():
    """A server of the SDK on a free port of 127.0.0.1, with the Time capability; stopped at the end."""
    ctx = foxglove.Context()
    listener = Subscriptions()
    srv = foxglove.start_server(name="tricopter-sitl test", host="127.0.0.1", port=0, context=ctx,
                                capabilities=[foxglove.Capability.Time], server_listener=listener)
    try:
        yield srv, ctx, listener
    finally:
        srv.stop()


def close_q(a, b, tol=1e-9) -> bool:
    """Same rotation (q or -q)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    return min(np.abs(a - b).max(), np.abs(a + b).max()) < tol


def tf_q(t) -> np.ndarray:
    return np.array([t.rotation.w, t.rotation.x, t.rotation.y, t.rotation.z])


def tf_p(t) -> np.ndarray:
    return np.array([t.translation.x, t.translation.y, t.translation.z])


def pose_q(p) -> np.ndarray:
    return np.array([p.orientation.w, p.orientation.x, p.orientation.y, p.orientation.z])


# --- the live server ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("case,subprotocol", [("rolled_90", "foxglove.sdk.v1"), ("upside_down", "foxglove.sdk.v1"),
                                              ("upside_down", "foxglove.sdk.v1.1")])
def test_live_view_matches_the_state(server, case, subprotocol) -> None:
    srv, ctx, listener = server
    ch = make_channels(ctx)
    y, r = make_y(ATTITUDES[case]), make_ref()
    y_est = y_est_of(y)
    topics = {c.topic(): c for c in ch.values()}
    times = [12.0, 12.02, 12.04]
    with FoxgloveClient(f"ws://127.0.0.1:{srv.port}", subprotocol=subprotocol) as client:
        assert client.subprotocol == subprotocol
        adv = client.wait_for_topics(topics, timeout_s=5.0)
        assert "time" in client.received.server_info["capabilities"]
        for topic, c in topics.items():  # the channels as advertised: encodings and schemas
            assert adv[topic].encoding == c.message_encoding
            assert adv[topic].schema_name == c.schema_name()
        assert adv[scene.TOPIC_TF].schema_name == "foxglove.FrameTransforms"
        assert adv[scene.TOPIC_TF].schema_encoding == "protobuf" and adv[scene.TOPIC_TF].schema
        assert adv[scene.TOPIC_SCENE].schema_name == "foxglove.SceneUpdate"
        assert adv[vplot.plot_topic(VEHICLE)].encoding == "json"
        assert adv[vplot.plot_topic(VEHICLE)].schema_encoding == "jsonschema"
        client.subscribe(c.id for c in adv.values())
        assert listener.wait_for({c.id for c in adv.values()}), "the server did not see the subscriptions"
        trail = scene.Trail()
        for t in times:
            publish_frame(ch, t, y, r, y_est, trail)
            srv.broadcast_time(scene.sim_ns(t))
        n_want = len(times) * len(topics)
        assert client.wait_until(lambda: len(client.received.messages) >= n_want
                                 and len(client.received.times_ns) >= len(times), timeout_s=5.0), \
            (len(client.received.messages), client.received.times_ns)
    # the time frames carry the broadcast simulated time; every message its frame's log time
    assert client.received.times_ns == [scene.sim_ns(t) for t in times]
    for topic in topics:
        assert [m.log_time_ns for m in client.messages_on(topic)] == [scene.sim_ns(t) for t in times], topic

    R_wb = rot(y[STATE.Q])
    sec, nsec = divmod(scene.sim_ns(times[-1]), 1_000_000_000)
    tfs = {t.child_frame_id: t for t in client.decoded(scene.TOPIC_TF)[-1][1].transforms}
    assert set(tfs) == {"base_1", "ref_1", *(f"{k}_1_{i}" for k in ("va", "outer") for i in range(3))}
    base = tfs["base_1"]
    assert base.parent_frame_id == "world"
    assert (base.timestamp.seconds, base.timestamp.nanos) == (sec, nsec)
    assert np.allclose(tf_p(base), y[STATE.X], atol=1e-12) and close_q(tf_q(base), y[STATE.Q])
    for i in range(3):
        va = tfs[f"va_1_{i}"]
        assert va.parent_frame_id == "base_1"
        R_bi = rot(y[va_q(i)])
        axis_w = (R_wb * R_bi).apply(E3)  # the rotor axis of y: R_wb R_bi e3
        R_wva = rot(tf_q(base)) * rot(tf_q(va))  # the VA frame as a viewer composes it
        assert np.allclose(R_wva.apply(E3), axis_w, atol=1e-9)
        assert np.allclose(tf_p(base) + rot(tf_q(base)).apply(tf_p(va)), y[STATE.X] + R_wb.apply(GEOM.pivots_b_m[i]),
                           atol=1e-12)
        # the gimbal frame: Q_i without its spin phase, i.e. Q_i R_z(-phi)
        rel = (rot(tf_q(va)).inv() * R_bi).as_matrix()
        assert abs(rel[2, 2] - 1.0) < 1e-9
        assert math.isclose(math.atan2(rel[1, 0], rel[0, 0]), VA_ANGLES[i][2], abs_tol=1e-9)
    assert np.allclose(tf_p(tfs["ref_1"]), r[REF.X]) and close_q(tf_q(tfs["ref_1"]), r[REF.Q])

    est = {t.child_frame_id: t for t in client.decoded(scene.TOPIC_TF_EST)[-1][1].transforms}
    assert set(est) == {"base_1_est", "va_1_0_est", "va_1_1_est", "va_1_2_est"}
    assert est["va_1_0_est"].parent_frame_id == "base_1_est"
    assert np.allclose(tf_p(est["base_1_est"]), y_est[STATE.X]) and close_q(tf_q(est["base_1_est"]), y_est[STATE.Q])

    ents = {e.id: e for e in client.decoded(scene.TOPIC_SCENE)[-1][1].entities}
    assert set(ents) == {"base_1", "ref_1", "trail_1",
                         *(f"{k}_1_{i}" for k in ("va", "outer", "thrust") for i in range(3))}
    assert ents["base_1"].frame_id == "base_1" and ents["ref_1"].frame_id == "ref_1"
    assert len(ents["base_1"].cubes) == 4  # the three arms and the nose
    for i in range(3):
        e, th, o = ents[f"va_1_{i}"], ents[f"thrust_1_{i}"], ents[f"outer_1_{i}"]
        assert e.frame_id == th.frame_id == f"va_1_{i}" and e.frame_locked and th.frame_locked
        assert o.frame_id == f"outer_1_{i}" and o.frame_locked
        (arrow,) = th.arrows
        f_i = B_F * SPIN_RAD_S[i] ** 2  # eq. (2)
        assert math.isclose(arrow.shaft_length + arrow.head_length, f_i * scene.THRUST_SCALE_M_PER_N, rel_tol=1e-12)
        assert np.allclose(rot(pose_q(arrow.pose)).apply([1.0, 0.0, 0.0]), E3, atol=1e-12)  # along the VA's z
        disc = e.cylinders[0]
        assert math.isclose(disc.size.x, 2 * scene.ROTOR_RADIUS_M) and disc.size.z < 0.01
        assert close_q(pose_q(disc.pose), (1, 0, 0, 0))  # its axis is the VA frame's z, the rotor's
        # the outer ring turns about the outer joint's axis a (its x axis in the base frame is a) by
        # theta_1: its frame O_i = M R_x(theta_1) is the VA's G_i R_y(-theta_2), at the same pivot
        outer = o.lines[0]
        R_bo = rot(tf_q(tfs[f"outer_1_{i}"])) * rot(pose_q(outer.pose))
        assert tfs[f"outer_1_{i}"].parent_frame_id == "base_1"
        assert np.allclose(tf_p(tfs[f"outer_1_{i}"]), GEOM.pivots_b_m[i], atol=1e-12)
        assert np.allclose(R_bo.apply([1.0, 0.0, 0.0]), OUTER_AXIS, atol=1e-9)
        t1, t2, _ = VA_ANGLES[i]
        assert np.allclose(R_bo.as_matrix(), gimbal.gimbal_frame(t1, t2) @ so3.rot_y(-t2), atol=1e-9)
        assert len(outer.points) == GEOM.ring_segments
        assert len(e.lines[0].points) == GEOM.ring_segments  # the inner ring, in the VA frame
    (trail_line,) = ents["trail_1"].lines
    assert len(trail_line.points) == 1  # the state did not move: one point

    _, values = client.decoded(vplot.plot_topic(VEHICLE))[-1]
    assert values["x_m"] == pytest.approx(list(y[STATE.X]))
    Qd, Q = rot(r[REF.Q]).as_matrix(), R_wb.as_matrix()
    assert values["psi"] == pytest.approx(2.0 - math.sqrt(1.0 + np.trace(Qd.T @ Q)), abs=1e-12)  # (A1)
    assert values["thrust_n"] == pytest.approx([B_F * w * w for w in SPIN_RAD_S])
    assert values["mode"] == "HOLD" and values["margin"] == 0.4 and values["battery_v"] is None


# --- the continuous attitude ---------------------------------------------------------------------------------


def geodesic(a: Rot, b: Rot) -> float:
    return float(np.linalg.norm((a.inv() * b).as_rotvec()))


@settings(max_examples=60)
@given(axis=st.tuples(*[st.floats(-1.0, 1.0)] * 3).filter(lambda a: np.linalg.norm(a) > 0.2),
       start=st.floats(math.pi - 1.5, math.pi - 0.1), end=st.floats(math.pi + 0.1, math.pi + 1.0),
       wobble=st.floats(0.0, 0.2), freq=st.floats(0.5, 3.0), n=st.integers(60, 300))
def test_continuous_attitude_does_not_jump_through_180_deg(axis, start, end, wobble, freq, n) -> None:
    """A path through 180 deg about a (random) axis, with a wobble: the unwrapped rotation vector is
    the same rotation at every sample, and moves no more than the rotation does (times the exp map's
    bounded stretch there, < 3 below 4.4 rad)."""
    a = np.asarray(axis) / np.linalg.norm(axis)
    s = np.linspace(0.0, 1.0, n)
    path = [Rot.from_rotvec((start + (end - start) * u) * a) * Rot.from_euler("xy", [wobble * math.sin(freq * 6 * u),
                                                                              wobble * math.cos(freq * 4 * u)])
            for u in s]
    unwrap = kinematics.AttitudeUnwrapper()
    w = [unwrap.update(k * 0.02, wxyz(R)) for k, R in enumerate(path)]
    for k, (R, v) in enumerate(zip(path, w, strict=True)):
        assert geodesic(Rot.from_rotvec(v), R) < 1e-9
        if k:
            assert np.linalg.norm(v - w[k - 1]) <= 3.0 * geodesic(path[k - 1], R) + 1e-9


def test_continuous_attitude_wraps_only_at_full_turns() -> None:
    """Two full rolls: the plain log map jumps by ~2 pi at 180 deg (and 540), the continuous one is the
    roll angle modulo 360 deg, jumping only where a turn completes; a replay's restart starts afresh."""
    angles = np.linspace(0.013, 4 * math.pi - 0.013, 361)
    unwrap = kinematics.AttitudeUnwrapper()
    w = np.array([unwrap.update(k * 0.02, wxyz(Rot.from_euler("x", g))) for k, g in enumerate(angles)])
    plain = np.array([kinematics.rotvec(wxyz(Rot.from_euler("x", g))) for g in angles])
    steps_plain = np.linalg.norm(np.diff(plain, axis=0), axis=1)
    assert np.count_nonzero(steps_plain > 6.0) == 2  # at 180 and 540 deg
    assert np.allclose(w[:, 0], np.mod(angles, 2 * math.pi), atol=1e-9) and np.allclose(w[:, 1:], 0.0, atol=1e-9)
    jumps = np.flatnonzero(np.linalg.norm(np.diff(w, axis=0), axis=1) > 1.0)
    assert [int(np.floor(angles[j + 1] / (2 * math.pi))) for j in jumps] == [1]  # once, completing the first turn
    assert np.allclose(unwrap.update(0.0, wxyz(Rot.from_euler("x", 0.1))), [0.1, 0.0, 0.0])
    # hovering near a full turn, with the sideways noise of a tracking error: it wraps once, then stays
    rng = np.random.default_rng(2)
    unwrap = kinematics.AttitudeUnwrapper()
    lead = [Rot.from_euler("x", g) for g in np.linspace(0.0, 2 * math.pi - 0.03, 200)]
    near = [Rot.from_euler("x", 2 * math.pi - 0.02 + 0.0005 * k) * Rot.from_rotvec(rng.normal(0.0, 3e-3, 3))
            for k in range(80)]
    w = np.array([unwrap.update(k * 0.02, wxyz(R)) for k, R in enumerate(lead + near)])
    big = np.linalg.norm(w[len(lead) - 1:], axis=1) > math.pi
    assert big[0] and not big[-1] and np.count_nonzero(big[1:] != big[:-1]) == 1


def test_va_gimbal_is_the_gimbal_modules() -> None:
    rng = np.random.default_rng(5)
    q = np.array([wxyz(r) for r in Rot.random(20, random_state=rng)])
    t1, t2, phi, q_G = kinematics.va_gimbal(q)
    for k in range(len(q)):
        R = rot(q[k]).as_matrix()
        assert np.allclose((t1[k], t2[k], phi[k]), gimbal.joint_angles(R), atol=1e-9)
        assert np.allclose(rot(q_G[k]).as_matrix(), gimbal.gimbal_frame(t1[k], t2[k]), atol=1e-9)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(*[st.floats(-1.0, 1.0)] * 4).filter(lambda q: sum(c * c for c in q) > 1e-3),
                min_size=1, max_size=12))
def test_va_poses_batch_equals_va_pose(qs) -> None:
    """The fleet's batch (numpy over every VA) is the per-VA pure-float va_pose, and its outer ring frame
    O_i is M R_x(theta_1) (tricopter_common.gimbal), whatever the quaternions (unnormalised ones too)."""
    batch = kinematics.va_poses(np.array(qs))
    assert len(batch) == len(qs)
    for q, b in zip(qs, batch, strict=True):
        a = kinematics.va_pose(q)
        got = np.array([b.theta_1, b.theta_2, *b.q_G, *b.axis_b, *b.q_O])
        assert np.allclose(got, [a.theta_1, a.theta_2, *a.q_G, *a.axis_b, *a.q_O], atol=1e-9)
        assert math.isclose(math.cos(b.phi), math.cos(a.phi), abs_tol=1e-9)  # +-pi are one phase
        assert math.isclose(math.sin(b.phi), math.sin(a.phi), abs_tol=1e-9)
        assert np.allclose(rot(a.q_O).as_matrix(), gimbal.MOUNT @ so3.rot_x(a.theta_1), atol=1e-9)


def test_prime_kinematics_is_the_per_state_kinematics() -> None:
    """A fleet's frame primes the kinematics of all its states in one batch: what the transforms then
    read equals what one state alone gives."""
    ys = [make_y(att, x=(0.1 * k, 0.0, 1.0)) for k, att in enumerate([*ATTITUDES.values()] * 2)]
    kinematics._KIN_MEMO.clear()
    alone = [kinematics._kinematics(y) for y in ys]
    kinematics._KIN_MEMO.clear()
    kinematics.prime_kinematics(ys)
    assert len(kinematics._KIN_MEMO) == len(ys)
    for y, a in zip(ys, alone, strict=True):
        b = kinematics._kinematics(y)
        assert b.x_w == a.x_w and np.allclose(b.q_wb, a.q_wb)
        for va_a, va_b in zip(a.vas, b.vas, strict=True):
            assert np.allclose(va_a.q_G, va_b.q_G, atol=1e-12) and np.allclose(va_a.q_O, va_b.q_O, atol=1e-12)


# --- the recording -------------------------------------------------------------------------------------------


def test_mcap_round_trip(tmp_path: Path) -> None:
    """One simulated second at the view's rates (tf and plots 50 Hz, the scene 30 Hz) written with the
    SDK's MCAP writer, read back with the mcap package: channels, schemas, counts, log times, poses."""
    path = tmp_path / "view.mcap"
    ctx = foxglove.Context()
    writer = foxglove.open_mcap(path, context=ctx)
    ch = make_channels(ctx)
    t0 = 100.0
    tf_times = [t0 + k * 0.02 for k in range(50)]
    scene_times = [t0 + k / 30.0 for k in range(30)]
    events = sorted([(t, "tf") for t in tf_times] + [(t, "scene") for t in scene_times])
    trail = scene.Trail()
    r = make_ref()
    states = {}
    try:
        prev = None
        for t, what in events:  # rolling about x at 1 rad/s through 180 deg, climbing
            y = make_y(Rot.from_euler("x", math.pi - 0.5 + (t - t0)), x=(0.0, 0.5 * (t - t0), 2.0 + (t - t0)))
            ns = scene.sim_ns(t)
            if what == "tf":
                states[ns] = y
                ch["tf"].log(scene.frame_transforms(scene.vehicle_transforms(VEHICLE, t, y, GEOM, r=r)), log_time=ns)
                ch["tf_est"].log(scene.frame_transforms(scene.vehicle_transforms(VEHICLE, t, y_est_of(y), GEOM,
                                                                                 est=True)), log_time=ns)
                prev = vplot.plot_values(VEHICLE, t, y, GEOM, r=r, rotvec_prev_rad=prev and prev["rotvec_rad"])
                ch["plot"].log(prev, log_time=ns)
            else:
                trail.update(t, y[STATE.X])
                ch["scene"].log(scene.scene_update(scene.vehicle_entities(VEHICLE, t, y, GEOM, r=r, trail=trail)),
                                log_time=ns)
    finally:
        writer.close()

    want = {scene.TOPIC_TF: ("foxglove.FrameTransforms", "protobuf", tf_times),
            scene.TOPIC_TF_EST: ("foxglove.FrameTransforms", "protobuf", tf_times),
            scene.TOPIC_SCENE: ("foxglove.SceneUpdate", "protobuf", scene_times),
            vplot.plot_topic(VEHICLE): ("tricopter.Plot", "jsonschema", tf_times)}
    with open(path, "rb") as fh:
        reader = mcap_reader.make_reader(fh)
        summary = reader.get_summary()
        by_topic = {c.topic: c for c in summary.channels.values()}
        assert set(by_topic) == set(want)
        for topic, (schema_name, schema_encoding, times) in want.items():
            c = by_topic[topic]
            schema = summary.schemas[c.schema_id]
            assert (schema.name, schema.encoding) == (schema_name, schema_encoding), topic
            assert summary.statistics.channel_message_counts[c.id] == len(times), topic
        log: dict[str, list[int]] = {t: [] for t in want}
        written = []
        tf_msgs, plots = [], []
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            log[channel.topic].append(message.log_time)
            written.append(message.log_time)
            assert message.publish_time == message.log_time
            if channel.topic == scene.TOPIC_TF:
                tf_msgs.append((message.log_time, protobuf_class(schema.name, schema.data).FromString(message.data)))
            elif channel.topic == vplot.plot_topic(VEHICLE):
                plots.append(json.loads(message.data))
    assert written == sorted(written)  # monotonic, in the order written
    for topic, (_, _, times) in want.items():
        assert log[topic] == [scene.sim_ns(t) for t in times], topic
    for ns, msg in tf_msgs:  # the same poses
        y = states[ns]
        base = next(t for t in msg.transforms if t.child_frame_id == "base_1")
        assert np.allclose(tf_p(base), y[STATE.X]) and close_q(tf_q(base), y[STATE.Q])
        assert (base.timestamp.seconds * 1_000_000_000 + base.timestamp.nanos) == ns
    w = np.array([p["rotvec_rad"] for p in plots])  # through 180 deg of roll: no jump
    assert np.max(np.linalg.norm(np.diff(w, axis=0), axis=1)) < 0.05
    assert w[-1][0] > math.pi


# --- the pure parts ---------------------------------------------------------------------------------------------


def decode(msg):
    """An SDK message object through its own schema (protobuf)."""
    s = type(msg).get_schema()
    return protobuf_class(s.name, s.data).FromString(msg.encode())


def test_trail_is_bounded_and_restarts() -> None:
    trail = scene.Trail(max_points=50, min_step_m=0.1)
    for k in range(400):
        trail.update(k * 0.01, (0.06 * k, 0.0, 1.0))  # 0.06 m a step: every other one kept
        if k % 37 == 0:
            trail.sdk_points()
    pts = trail.points_w()
    assert len(trail) == 50 and pts[-1] == (0.06 * 398, 0.0, 1.0)
    assert all(b[0] - a[0] >= 0.1 - 1e-12 for a, b in zip(pts, pts[1:], strict=False))
    line = decode(scene.trail_entity(VEHICLE, 4.0, trail)).lines[0]
    assert [(p.x, p.y, p.z) for p in line.points] == pts
    trail.update(1.0, (0.0, 0.0, 0.0))  # the time went back: a new run
    assert trail.points_w() == [(0.0, 0.0, 0.0)]


def test_fence_and_mission_entities() -> None:
    from autopilot.geofence import Box, Circle, Fence, Polygon

    fence = Fence(areas=(Polygon(((0, 0), (5, 0), (5, 5), (0, 4)), True), Circle((1, 1), 2.0, False)),
                  max_ver_dist_m=8.0, box=Box(-3, 3, -3, 3, 0.5, 4.0))
    e = decode(scene.fence_entity(1.0, fence))
    assert e.id == "fence" and e.frame_id == "world"
    loops = [ln for ln in e.lines if ln.type == 1]  # LineLoop
    heights = sorted({round(ln.points[0].z, 9) for ln in loops})
    assert heights == [0.0, 0.5, 4.0, 8.0]  # the areas' floor and ceiling (home + GF_MAX_VER_DIST), the box's
    polygon_floor = next(ln for ln in loops if len(ln.points) == 4 and ln.points[0].z == 0.0)
    assert [(p.x, p.y) for p in polygon_floor.points] == [(0, 0), (5, 0), (5, 5), (0, 4)]
    assert scene.fence_entity(1.0, Fence()) is None
    m = decode(scene.mission_entity(VEHICLE, 1.0, [(0, 0, 1), (1, 1, math.nan), (2, 2, 2)], current=2))
    assert len(m.spheres) == 2 and [(p.x, p.y, p.z) for p in m.lines[0].points] == [(0, 0, 1), (2, 2, 2)]
    assert m.spheres[1].size.x > m.spheres[0].size.x  # the current waypoint


def test_plot_values_are_strict_json() -> None:
    y = make_y(ATTITUDES["upside_down"])
    v = vplot.plot_values(VEHICLE, 3.0, y, GEOM, va_axis_ref_b=np.eye(3), battery_v=math.nan, mode=99)
    assert vplot.json_safe(v) and v["psi"] is None and v["mode"] == "99"
    axes = [rot(y[va_q(i)]).apply(E3) for i in range(3)]
    assert v["va_psi"] == pytest.approx([1.0 - axes[i][i] for i in range(3)])  # (13) against e_i
    assert v["gimbal_theta1_rad"] == pytest.approx([a[0] for a in VA_ANGLES])
    assert v["gimbal_theta2_rad"] == pytest.approx([a[1] for a in VA_ANGLES])


def test_scene_module_does_not_import_the_sdk() -> None:
    """Importing sitl.view.scene (and computing the plots) leaves the SDK unimported: other code may
    import it without the [view] extra."""
    code = ("import sys, numpy as np; import sitl.view, sitl.view.scene as s, sitl.view.plot as p; "
            "import sitl.view.kinematics as k; from tricopter_common.params import sitl_vehicle; "
            "g = s.VehicleGeometry.from_params(sitl_vehicle()); y = np.zeros(34); y[3] = y[13] = y[20] = y[27] = 1; "
            "p.plot_values(1, 0.0, y, g); s.Trail().update(0.0, (0, 0, 0)); k.prime_kinematics([y]); "
            "assert 'foxglove' not in sys.modules, 'imported the SDK'")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60, cwd=Path(__file__).parent.parent)
