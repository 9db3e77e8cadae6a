"""A still picture of the view's scene from an .mcap recording: ``python -m sitl.view.render FILE OUT.png``.

Reads ``/tf`` (foxglove.FrameTransforms) and ``/scene`` (foxglove.SceneUpdate), decoding each with the
protobuf schema the file carries (no generated classes), takes the scene message nearest the simulated
time ``--time`` (default the last; the view's scene messages are complete, not deltas) and, per frame,
the transform nearest it, composes the frame tree ``world -> base_N -> va_N_i, outer_N_i``, ``world -> ref_N``
into world poses (:func:`world_poses`) and draws every entity in its frame with matplotlib's 3D axes
(Agg, no display): lines as lines, cylinders as their circle and four spokes, arrows as a shaft and a
wire cone, cubes as their edges, spheres as markers, texts as text. Every entity is drawn in its
frame_id at that time (frame-locked or not: for one still, the same). The axes are equal, centred on
``base_N`` (``--vehicle``, default the lowest N in /tf). Needs ``mcap`` and ``protobuf`` (the [view]
extra; the SDK does not bring them) and ``matplotlib`` ([plots]), imported when used.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from mpl_toolkits.mplot3d import Axes3D

Array = NDArray[np.float64]
Pose = tuple[Array, Array]  # (p, R): x_parent = R x_child + p
TOPIC_TF, TOPIC_SCENE = "/tf", "/scene"  # = sitl.view.scene.TOPIC_TF, TOPIC_SCENE
WORLD = "world"


class RenderError(ValueError):
    """The file cannot be rendered (a missing channel, no frame to centre on)."""


def quat_matrix(w: float, x: float, y: float, z: float) -> Array:
    """The rotation matrix of a quaternion (normalised here)."""
    n = math.sqrt(w * w + x * x + y * y + z * z) or 1.0
    w, x, y, z = w / n, x / n, y / n, z / n
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def pose_of(position: Any, orientation: Any) -> Pose:
    """(p, R) of a protobuf Vector3 and Quaternion (a Pose's, or a FrameTransform's translation, rotation)."""
    o = orientation
    return np.array([position.x, position.y, position.z]), quat_matrix(o.w, o.x, o.y, o.z)


def world_poses(transforms: Mapping[str, tuple[str, Pose]]) -> dict[str, Pose]:
    """Each frame's pose in the world of ``{child: (parent, (p, R) of child in parent)}``; frames whose
    chain does not reach ``world`` (or loops) are left out."""
    out: dict[str, Pose] = {WORLD: (np.zeros(3), np.eye(3))}

    def resolve(frame: str, seen: frozenset[str]) -> Pose | None:
        if frame in out:
            return out[frame]
        if frame not in transforms or frame in seen:
            return None
        parent, (p, R) = transforms[frame]
        up = resolve(parent, seen | {frame})
        if up is None:
            return None
        out[frame] = (up[0] + up[1] @ p, up[1] @ R)
        return out[frame]

    for f in transforms:
        resolve(f, frozenset())
    return out


def _decoder(schema: Any, cache: dict[int, type]) -> type:
    """The message class of a channel's protobuf schema (a FileDescriptorSet), built once per schema."""
    if schema.id not in cache:
        from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

        pool = descriptor_pool.DescriptorPool()
        pending = list(descriptor_pb2.FileDescriptorSet.FromString(schema.data).file)
        for _ in range(len(pending) + 1):  # dependencies first, whatever the set's order
            left = []
            for f in pending:
                try:
                    pool.Add(f)
                except (TypeError, KeyError):
                    left.append(f)
            pending = left
        cache[schema.id] = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))
    return cache[schema.id]


def read_scene(path: str | Path, t_s: float | None = None) -> tuple[float, Any, dict[str, tuple[str, Pose]]]:
    """(its simulated time, the SceneUpdate nearest ``t_s`` (None: the last), the /tf transform of each
    frame nearest that time as {child: (parent, pose)})."""
    from mcap.reader import make_reader

    tf_raw: list[tuple[int, Any, bytes]] = []
    best: tuple[float, int, Any, bytes] | None = None
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        topics = {c.topic for c in summary.channels.values()} if summary is not None else set()
        for schema, channel, message in reader.iter_messages(topics=[TOPIC_TF, TOPIC_SCENE], log_time_order=False):
            if channel.topic == TOPIC_TF:
                tf_raw.append((message.log_time, schema, message.data))
            elif channel.topic == TOPIC_SCENE:
                d = -message.log_time if t_s is None else abs(message.log_time * 1e-9 - t_s)
                if best is None or d <= best[0]:
                    best = (d, message.log_time, schema, message.data)
    for topic, found in ((TOPIC_SCENE, best is not None), (TOPIC_TF, bool(tf_raw))):
        if not found:
            raise RenderError(f"{path}: no {topic} channel (or no message on it); channels: {sorted(topics) or 'none'}")
    assert best is not None
    cache: dict[int, type] = {}
    ns = best[1]
    nearest: dict[str, tuple[int, str, Pose]] = {}
    for log_time, schema, data in tf_raw:
        for t in _decoder(schema, cache).FromString(data).transforms:
            d = abs(log_time - ns)
            if t.child_frame_id not in nearest or d < nearest[t.child_frame_id][0]:
                nearest[t.child_frame_id] = (d, t.parent_frame_id, pose_of(t.translation, t.rotation))
    return ns * 1e-9, _decoder(best[2], cache).FromString(best[3]), {c: (p, x) for c, (_, p, x) in nearest.items()}


def _rgba(c: Any) -> tuple[float, float, float, float]:
    return (c.r, c.g, c.b, c.a)


def _ring(radius_x: float, radius_y: float, n: int = 32) -> Array:
    a = np.linspace(0.0, 2.0 * math.pi, n + 1)
    return np.stack([radius_x * np.cos(a), radius_y * np.sin(a), np.zeros_like(a)], axis=1)


Segment = tuple[str, Array, tuple[float, ...], float]


def entity_segments(e: Any, frame: Pose) -> Iterable[Segment]:
    """The entity's drawing in world coordinates: (kind "line" | "marker" | "text:...", points (n, 3),
    rgba, line width [pt] or marker size)."""
    def world(prim_pose: Any, pts: Array) -> Array:
        p, R = pose_of(prim_pose.position, prim_pose.orientation)
        return (pts @ R.T + p) @ frame[1].T + frame[0]

    for ln in e.lines:
        yield from _line_segments(ln, world)
    for c in e.cylinders:
        yield from _cylinder_segments(c, world)
    for a in e.arrows:
        yield from _arrow_segments(a, world)
    for c in e.cubes:
        yield from _cube_segments(c, world)
    for s in e.spheres:
        yield "marker", world(s.pose, np.zeros((1, 3))), _rgba(s.color), float(np.clip(s.size.x * 200, 3, 12))
    for t in e.texts:
        yield f"text:{t.text}", world(t.pose, np.zeros((1, 3))), _rgba(t.color), 9.0


def _line_segments(ln: Any, world: Any) -> Iterable[Segment]:
    pts = np.array([[q.x, q.y, q.z] for q in ln.points]).reshape(-1, 3)
    if len(ln.indices):
        pts = pts[list(ln.indices)]
    pts, lw, col = world(ln.pose, pts), float(np.clip(ln.thickness * 150, 0.6, 3.0)), _rgba(ln.color)
    if ln.type == 2:  # LINE_LIST: pairs
        for k in range(0, len(pts) - 1, 2):
            yield "line", pts[k:k + 2], col, lw
    else:  # LINE_STRIP, LINE_LOOP (closed)
        yield "line", np.vstack([pts, pts[:1]]) if ln.type == 1 and len(pts) else pts, col, lw


def _cylinder_segments(c: Any, world: Any) -> Iterable[Segment]:
    """Its circle and four spokes."""
    rx, ry = 0.5 * c.size.x, 0.5 * c.size.y
    yield "line", world(c.pose, _ring(rx, ry)), _rgba(c.color), 1.2
    for a in (0.0, 0.5 * math.pi):
        d = np.array([[-rx * math.cos(a), -ry * math.sin(a), 0.0], [rx * math.cos(a), ry * math.sin(a), 0.0]])
        yield "line", world(c.pose, d), _rgba(c.color), 0.8


def _arrow_segments(a: Any, world: Any) -> Iterable[Segment]:
    """A shaft and a wire cone, along the pose's +x."""
    tip = a.shaft_length + a.head_length
    yield "line", world(a.pose, np.array([[0.0, 0, 0], [a.shaft_length, 0, 0]])), _rgba(a.color), 2.0
    base = _ring(0.5 * a.head_diameter, 0.5 * a.head_diameter, 6)[:, [2, 0, 1]] + [a.shaft_length, 0, 0]
    yield "line", world(a.pose, base), _rgba(a.color), 1.0
    for b in base[:-1:2]:
        yield "line", world(a.pose, np.array([b, [tip, 0, 0]])), _rgba(a.color), 1.0


def _cube_segments(c: Any, world: Any) -> Iterable[Segment]:
    """The 12 edges."""
    h = 0.5 * np.array([c.size.x, c.size.y, c.size.z])
    corners = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)]) * h
    for u in range(8):
        for v in range(u + 1, 8):
            if bin(u ^ v).count("1") == 1:
                yield "line", world(c.pose, corners[[u, v]]), _rgba(c.color), 1.0


def render(path: str | Path, out: str | Path, t_s: float | None = None, vehicle: int | None = None,
           elev_deg: float = 20.0, azim_deg: float = -60.0, size_px: tuple[int, int] = (1000, 800),
           span_m: float | None = None) -> float:
    """Draw the scene of ``path`` nearest ``t_s`` to the PNG ``out`` of ``size_px``, the axes ``span_m``
    either side of the vehicle (None: its own extent, arrows and ghost included); returns the time [s]."""
    try:
        import matplotlib
    except ImportError as exc:
        raise RenderError("drawing a recording needs matplotlib: pip install -e '.[view,plots]'") from exc
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t, update, tf = read_scene(path, t_s)
    poses = world_poses(tf)
    bases = sorted(int(f[5:]) for f in poses if f.startswith("base_") and f[5:].isdigit())
    if vehicle is None and bases:
        vehicle = bases[0]
    if vehicle not in bases:
        raise RenderError(f"{path}: no frame base_{vehicle} reaching world in {TOPIC_TF} (vehicles: {bases})")
    centre, R_b = poses[f"base_{vehicle}"]
    own = {f"base_{vehicle}", f"ref_{vehicle}",  # what sets the span: the vehicle, its arrows, its ghost
           *(f"{k}_{vehicle}_{i}" for k in ("va", "outer", "thrust") for i in range(3))}
    drawn, skipped, reach = [], [], 0.3
    for e in update.entities:
        if e.frame_id not in poses:
            skipped.append(e.id)
            continue
        for kind, pts, col, size in entity_segments(e, poses[e.frame_id]):
            drawn.append((kind, pts, col, size))
            if e.id in own:
                reach = max(reach, float(np.max(np.linalg.norm(pts - centre, axis=1))))
    half = min(1.1 * reach, 3.0) if span_m is None else float(span_m)
    fig = plt.figure(figsize=(size_px[0] / 100, size_px[1] / 100), dpi=100)
    ax = cast("Axes3D", fig.add_axes((0.0, 0.03, 1.0, 0.87), projection="3d"))
    for kind, pts, col, size in drawn:
        if kind == "line":
            ax.plot(pts[:, 0], pts[:, 1], pts[:, 2], color=col, lw=size, axlim_clip=True)
        elif kind == "marker":
            ax.plot(*pts.T, "o", color=col, ms=size, axlim_clip=True)
        elif np.all(np.abs(pts[0] - centre) < half):
            # pts[0]: one point (x, y, z); pyright can't size the unpacked array
            ax.text(*pts[0], kind[5:], color=col[:3], fontsize=size)  # pyright: ignore[reportCallIssue]
    ax.set(xlim=(centre[0] - half, centre[0] + half), ylim=(centre[1] - half, centre[1] + half),
           zlim=(centre[2] - half, centre[2] + half), xlabel="x east [m]", ylabel="y north [m]", zlabel="z up [m]")
    ax.set_box_aspect((1, 1, 1), zoom=1.0)  # pyright: ignore[reportArgumentType]  # unannotated: int from its default
    ax.view_init(elev=elev_deg, azim=azim_deg)
    rpy = (math.atan2(R_b[2, 1], R_b[2, 2]), math.asin(max(-1.0, min(1.0, -R_b[2, 0]))),
           math.atan2(R_b[1, 0], R_b[0, 0]))
    roll, pitch, yaw = (round(math.degrees(a), 1) + 0.0 for a in rpy)  # ZYX Euler angles, no "-0.0"
    ax.set_title(f"{Path(path).name}: vehicle {vehicle} at t = {t:.2f} s (simulated)\nroll {roll:.1f} deg, pitch "
                 f"{pitch:.1f} deg, yaw {yaw:.1f} deg; x = ({', '.join(f'{round(c, 2) + 0.0:.2f}' for c in centre)}) m"
                 + (f"\nnot in /tf: {', '.join(skipped)}" if skipped else ""))
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return t


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sitl.view.render", description=cast(str, __doc__).splitlines()[0])
    p.add_argument("mcap", help="a recording with /tf and /scene (docs/view.md)")
    p.add_argument("out", help="the PNG to write")
    p.add_argument("--time", type=float, default=None, help="simulated time [s] (default: the last scene)")
    p.add_argument("--vehicle", type=int, default=None, help="the vehicle to centre on (default: the lowest)")
    p.add_argument("--elev", type=float, default=20.0, help="view elevation [deg]")
    p.add_argument("--azim", type=float, default=-60.0, help="view azimuth [deg]")
    p.add_argument("--size", default="1000x800", help="WIDTHxHEIGHT [px]")
    p.add_argument("--span", type=float, default=None, help="the axes' half width [m] (default: the vehicle's)")
    a = p.parse_args(argv)
    try:
        w, h = (int(v) for v in a.size.lower().split("x"))
        t = render(a.mcap, a.out, a.time, a.vehicle, a.elev, a.azim, (w, h), a.span)
    except (ValueError, OSError) as exc:  # RenderError, a bad --size
        print(f"render: {exc}", file=sys.stderr)
        return 2
    except ImportError as exc:  # mcap or protobuf (matplotlib's is a RenderError)
        print(f"render: {exc}: pip install -e '.[view,plots]'", file=sys.stderr)
        return 2
    print(f"{a.out}: the scene at t = {t:.3f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
