"""The still picture of a recording (sitl/view/render.py): an MCAP of a known pose written here with
sitl/view/scene.py and the SDK's writer, rendered to a PNG of the size asked for; the frame composition
against the pose recomputed with scipy; the scene nearest the time asked for; a file without /scene
refused naming the channel."""

from __future__ import annotations

import struct
from pathlib import Path

import foxglove
import numpy as np
import pytest
from foxglove.channels import FrameTransformsChannel, SceneUpdateChannel
from scipy.spatial.transform import Rotation as Rot

from sitl.view import render, scene
from tricopter_common import gimbal
from tricopter_common.layout import REF, STATE, va_q, va_w
from tricopter_common.params import sitl_vehicle

GEOM = scene.VehicleGeometry.from_params(sitl_vehicle())
VEHICLE = 2
ATTITUDE = Rot.from_euler("zx", [30.0, 90.0], degrees=True)  # yawed 30 deg, then rolled 90
VA_ANGLES = ((0.3, -0.5, 1.0), (-0.7, 0.2, 2.0), (1.1, 0.9, -0.4))  # theta_1, theta_2, spin phase
E3 = np.array([0.0, 0.0, 1.0])


def wxyz(r: Rot) -> np.ndarray:
    x, y, z, w = r.as_quat()
    return np.array([w, x, y, z])


def make_y(x_w=(1.0, -2.0, 3.0), attitude: Rot = ATTITUDE) -> np.ndarray:
    y = np.zeros(STATE.SIZE)
    y[STATE.X], y[STATE.Q] = x_w, wxyz(attitude)
    for i, (t1, t2, phi) in enumerate(VA_ANGLES):
        y[va_q(i)] = wxyz(Rot.from_matrix(gimbal.gimbal_frame(t1, t2) @ Rot.from_euler("z", phi).as_matrix()))
        y[va_w(i)] = (0.0, 0.0, -110.0)
    return y


def write_mcap(path: Path, frames: list[tuple[float, np.ndarray]], with_scene: bool = True) -> None:
    """/tf (truth and reference) and /scene (with a trail) of vehicle VEHICLE at each (t, y)."""
    ctx = foxglove.Context()
    writer = foxglove.open_mcap(path, context=ctx)
    tf = FrameTransformsChannel(scene.TOPIC_TF, context=ctx)
    sc = SceneUpdateChannel(scene.TOPIC_SCENE, context=ctx) if with_scene else None
    r = np.zeros(REF.SIZE)
    r[REF.X], r[REF.Q] = (1.0, -2.0, 3.2), wxyz(Rot.from_euler("x", 80.0, degrees=True))
    trail = scene.Trail()
    try:
        for t, y in frames:
            trail.update(t, y[STATE.X])
            tf.log(scene.frame_transforms(scene.vehicle_transforms(VEHICLE, t, y, GEOM, r=r)), log_time=scene.sim_ns(t))
            if sc is not None:
                sc.log(scene.scene_update(scene.vehicle_entities(VEHICLE, t, y, GEOM, r=r, trail=trail)),
                       log_time=scene.sim_ns(t))
    finally:
        writer.close()


def png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR", data[:16]
    return struct.unpack(">II", data[16:24])


def test_a_known_pose_renders_to_a_png_of_the_size_asked_for(tmp_path: Path) -> None:
    path, out = tmp_path / "pose.mcap", tmp_path / "pose.png"
    write_mcap(path, [(5.0 + 0.1 * k, make_y((1.0 + 0.05 * k, -2.0, 3.0))) for k in range(5)])
    assert render.main([str(path), str(out), "--size", "640x480", "--elev", "30", "--azim", "-45"]) == 0
    assert png_size(out) == (640, 480) and out.stat().st_size > 5000


def test_the_frames_compose_to_the_pivots_moved_by_the_base_pose() -> None:
    """world_poses directly, of the tree written here: base_N at (x, R_wb), va_N_i at x + R_wb b_p_i
    turned R_wb G_i, a frame under an unknown parent and a loop left out."""
    y = make_y()
    base = f"base_{VEHICLE}"
    tf = {base: ("world", (y[STATE.X], ATTITUDE.as_matrix()))}
    for i, (t1, t2, _) in enumerate(VA_ANGLES):
        tf[f"va_{VEHICLE}_{i}"] = (base, (GEOM.pivots_b_m[i], gimbal.gimbal_frame(t1, t2)))
    tf["lost"] = ("nowhere", (np.ones(3), np.eye(3)))
    tf["a"], tf["b"] = ("b", (np.zeros(3), np.eye(3))), ("a", (np.zeros(3), np.eye(3)))
    poses = render.world_poses(tf)
    assert set(poses) == {"world", f"base_{VEHICLE}", *(f"va_{VEHICLE}_{i}" for i in range(3))}
    R_wb = ATTITUDE.as_matrix()
    p_b, R_b = poses[f"base_{VEHICLE}"]
    assert np.allclose(p_b, y[STATE.X], atol=1e-12) and np.allclose(R_b, R_wb, atol=1e-12)
    for i in range(3):
        p, R = poses[f"va_{VEHICLE}_{i}"]
        assert np.allclose(p, y[STATE.X] + R_wb @ GEOM.pivots_b_m[i], atol=1e-12)
        w, x, yy, z = y[va_q(i)]
        axis_w = R_wb @ Rot.from_quat([x, yy, z, w]).apply(E3)  # the rotor axis of y
        assert np.allclose(R @ E3, axis_w, atol=1e-9)
        assert np.allclose(R, R_wb @ gimbal.gimbal_frame(*VA_ANGLES[i][:2]), atol=1e-9)  # the gimbal frame G_i


def test_the_scene_nearest_the_time_and_its_transforms_are_drawn(tmp_path: Path) -> None:
    path = tmp_path / "two.mcap"
    write_mcap(path, [(1.0, make_y((0.0, 0.0, 1.0))), (2.0, make_y((5.0, 0.0, 1.0)))])
    t, update, tf = render.read_scene(path, 1.2)
    assert t == 1.0 and np.allclose(render.world_poses(tf)[f"base_{VEHICLE}"][0], (0.0, 0.0, 1.0))
    assert render.read_scene(path)[0] == 2.0  # default: the last
    poses = render.world_poses(tf)
    R_wb = ATTITUDE.as_matrix()
    for i in range(3):  # the file's tree (scene.vehicle_transforms) composes to the pivots moved by the base
        assert np.allclose(poses[f"va_{VEHICLE}_{i}"][0], (0.0, 0.0, 1.0) + R_wb @ GEOM.pivots_b_m[i], atol=1e-9)
    for i in range(3):  # the thrust arrow, from the rotor's centre d along the VA's z, f * scale long
        e = next(e for e in update.entities if e.id == f"thrust_{VEHICLE}_{i}")
        pts = np.vstack([p for kind, p, _, _ in render.entity_segments(e, poses[e.frame_id]) if kind == "line"])
        p, R = poses[e.frame_id]
        length = GEOM.b_F * 110.0 ** 2 * GEOM.thrust_scale_m_per_n
        tip = p + R @ (0.0, 0.0, GEOM.va_cm_m + length)
        assert np.min(np.linalg.norm(pts - tip, axis=1)) < 1e-9


def test_a_file_without_scene_is_refused_naming_the_channel(tmp_path: Path, capsys) -> None:
    path = tmp_path / "tf_only.mcap"
    write_mcap(path, [(1.0, make_y())], with_scene=False)
    with pytest.raises(render.RenderError, match=r"no /scene channel .*channels: \['/tf'\]"):
        render.render(path, tmp_path / "x.png")
    assert render.main([str(path), str(tmp_path / "x.png")]) == 2
    assert "no /scene channel" in capsys.readouterr().err and not (tmp_path / "x.png").exists()
