"""What the live view and the .mcap recordings show, built from one vehicle's data at one simulated time.

Pure: data in, the Foxglove SDK's message objects (or a plain dict) out. No clock, no transport, no
server, no file. The process wiring (subscribing over Zenoh, the server, the MCAP writer, the rates)
is elsewhere; it logs what these return with ``log_time=sim_ns(t_s)``.

**The SDK.** This is the only module of the project that imports the Foxglove SDK (``foxglove-sdk``,
the ``[view]`` extra), and it imports it lazily (:func:`_sdk`), on the first message object it
builds. Importing this module and :class:`Trail` need only numpy.

**Frames** (REP-103: world ENU, body FLU, which is the paper's I_R and I_b as this project uses them,
docs/model.md 1). For vehicle N:

- ``world -> base_N``: the base CM x (STATE.X) and its attitude Q (STATE.Q, base -> world);
- ``base_N -> va_N_i`` (i = 0, 1, 2): origin at VA i's pivot ``b_p_i`` (VehicleParams.b_p, the leg's
  extremity), orientation the **gimbal frame** ``G_i = Q_i R_z(-phi_i)`` (sitl/view/kinematics.py): its
  z axis the thrust axis, without the rotor's spin phase;
- ``base_N -> outer_N_i``: the outer ring's frame ``O_i = M R_x(theta_1)`` at the same pivot (where the
  outer ring is drawn: constant in it, so its entity need not be resent as the joint turns);
- ``world -> ref_N``: the reference pose (x_d, Q_d), where the ghost is drawn;
- the same tree from the estimate with the suffix ``_est`` (``base_N_est``, ``va_N_i_est``; no outer ring
  frames: nothing is drawn in the estimate's).

**Scene** (one SceneUpdate for all vehicles): per vehicle the base (hub, three arms to the pivots,
the landing legs and feet of GroundContact.feet_b, a nose marker on +x), per VA its rotor disc (a flat
cylinder about the thrust axis at ``d`` from the pivot, the VA CM of eq. (3b)), its two gimbal rings at
the encoder angles (the outer ring turns by theta_1 about ``a = M e_x``, the inner by theta_2 about the
outer ring's y, docs/model.md 2.8) and the thrust ``f_i e_i3`` as an arrow of length ``f_i *
thrust_scale_m_per_n``; the reference as a translucent ghost of the base; the trail; the fence and
the mission when there are any. Every entity but the thrust arrows (``thrust_N_i``) and the trail is
constant in its frame (the ``static`` ones of :func:`vehicle_entities`): the frames move them, so a
live view may send them seldom (a viewer
keeps an entity until one of its id replaces it), and the arrows, which change with the thrust, often.

The kinematics drawn (the gimbal's angles and frames, the continuous attitude) are
sitl/view/kinematics.py; the plot channel's values sitl/view/plot.py (neither needs the SDK).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sitl.view.kinematics import _kinematics, _ref_pose
from tricopter_common.layout import N_VA

if TYPE_CHECKING:  # the SDK's types, for the annotations only (never imported at run time here)
    from foxglove.messages import (
        Color,
        FrameTransform,
        FrameTransforms,
        LinePrimitive,
        Point3,
        Pose,
        Quaternion,
        SceneEntity,
        SceneUpdate,
        Timestamp,
    )

    from autopilot.geofence import Fence
    from tricopter_common.params import GroundContact, VehicleParams

Array = NDArray[np.float64]

# --- names and defaults -------------------------------------------------------------------------------------

WORLD_FRAME = "world"
TOPIC_TF = "/tf"  # FrameTransforms, truth and reference (all vehicles)
TOPIC_TF_EST = "/tf_est"  # FrameTransforms of the estimate
TOPIC_SCENE = "/scene"  # SceneUpdate, all vehicles

# Not in VehicleParams (the paper gives no propeller size; its b_F = 3.4e-4 N s^2/rad^2 would mean a
# ~0.56 m propeller at C_T = 0.11, which the pivots 0.388 m apart could not carry): a visual default,
# an 8-inch propeller, whose discs never touch (0.2 m < 0.388 m).
ROTOR_RADIUS_M = 0.10
# the thrust arrows: 0.05 m per newton (hover, 3.9 N: 0.19 m; the spin limit's 9.85 N: 0.49 m)
THRUST_SCALE_M_PER_N = 0.05
FENCE_HEIGHT_M = 5.0  # the walls' height above home when nothing bounds it (no GF_MAX_VER_DIST, no box)
TWO_PI = 2.0 * math.pi

# colours (r, g, b, a)
BASE_RGBA = (0.30, 0.30, 0.35, 1.0)
NOSE_RGBA = (0.90, 0.15, 0.15, 1.0)
GHOST_RGBA = (0.20, 0.60, 1.00, 0.25)
VA_RGBA = ((1.00, 0.55, 0.10, 0.55), (0.10, 0.75, 0.70, 0.55), (0.60, 0.35, 0.95, 0.55))
OUTER_RING_RGBA = (0.85, 0.85, 0.85, 1.0)
INNER_RING_RGBA = (0.55, 0.55, 0.60, 1.0)
THRUST_RGBA = (1.00, 0.85, 0.10, 0.9)
TRAIL_RGBA = ((0.95, 0.30, 0.30, 0.9), (0.30, 0.80, 0.30, 0.9), (0.30, 0.50, 1.00, 0.9), (0.95, 0.75, 0.20, 0.9),
              (0.80, 0.35, 0.90, 0.9), (0.20, 0.80, 0.85, 0.9))
FENCE_RGBA = {"inclusion": (0.20, 0.85, 0.30, 0.8), "exclusion": (0.95, 0.25, 0.20, 0.8),
              "box": (0.25, 0.55, 1.00, 0.8), "max_dist": (1.00, 0.70, 0.10, 0.8)}
MISSION_RGBA = (1.00, 0.40, 0.80, 0.9)


def base_frame(vehicle: int, est: bool = False) -> str:
    return f"base_{vehicle}_est" if est else f"base_{vehicle}"


def outer_frame(vehicle: int, i: int) -> str:
    return f"outer_{vehicle}_{i}"


def va_frame(vehicle: int, i: int, est: bool = False) -> str:
    return f"va_{vehicle}_{i}_est" if est else f"va_{vehicle}_{i}"


def ref_frame(vehicle: int) -> str:
    return f"ref_{vehicle}"


_SDK: Any = None


def _sdk() -> Any:
    """foxglove.messages, imported on first use (the [view] extra; ImportError without it)."""
    global _SDK
    if _SDK is None:
        import foxglove.messages as messages  # the SDK: this module's only import of it

        _SDK = messages
    return _SDK


# --- geometry -----------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class VehicleGeometry:
    """What the scene draws, in the base frame I_b (FLU) [m], and the thrust arrows' scale.

    From the parameters (:meth:`from_params`): the pivots VehicleParams.b_p (the arm tips, 0.224 m
    from the CM in the paper), the pivot -> VA CM distance ``d`` (where the rotor disc sits), b_F
    (thrust from the spin, eq. (2)), the feet GroundContact.feet_b. The rest are visual choices."""

    pivots_b_m: Array  # (3, 3) row i: VA i's pivot, b_p_i
    va_cm_m: float  # d, pivot -> VA CM along e_i3
    b_F: float  # f_i = b_F (m_omega_i . e3)^2 [N s^2/rad^2]
    feet_b_m: Array  # (n, 3) contact points: feet below the arms, the arm tips
    rotor_radius_m: float = ROTOR_RADIUS_M
    thrust_scale_m_per_n: float = THRUST_SCALE_M_PER_N
    hub_radius_m: float = 0.06
    outer_ring_radius_m: float = 0.055
    inner_ring_radius_m: float = 0.042
    ring_segments: int = 24
    _cache: dict[str, Any] = field(default_factory=dict, init=False, repr=False)

    @classmethod
    def from_params(cls, vehicle: VehicleParams, contact: GroundContact | None = None,
                    **visual: Any) -> VehicleGeometry:
        """The geometry of these parameters (``contact`` None: GroundContact's default feet)."""
        if contact is None:
            from tricopter_common.params import GroundContact

            contact = GroundContact()
        return cls(pivots_b_m=np.array(vehicle.b_p, dtype=float), va_cm_m=float(vehicle.d), b_F=float(vehicle.b_F),
                   feet_b_m=np.array(contact.feet_b, dtype=float), **visual)


# --- the trail ----------------------------------------------------------------------------------------------


class Trail:
    """The last positions of one vehicle (world [m]), at least ``min_step_m`` apart, at most ``max_points``
    (a bounded deque: the oldest drop). Cleared when the time goes back. Keeps the SDK's points of the
    positions it has drawn, so a frame converts only the new ones."""

    def __init__(self, max_points: int = 300, min_step_m: float = 0.02) -> None:
        if max_points < 2:
            raise ValueError(f"a trail needs at least 2 points, got {max_points}")
        self.max_points, self.min_step_m = int(max_points), float(min_step_m)
        self._xyz: deque[tuple[float, float, float]] = deque(maxlen=self.max_points)
        self._pts: deque[Point3] = deque(maxlen=self.max_points)  # the SDK's Point3 of _xyz, once converted
        self._added = 0  # positions added since the last clear
        self._converted = 0  # of which converted to _pts
        self._t_s = -math.inf

    def __len__(self) -> int:
        return len(self._xyz)

    def clear(self) -> None:
        self._xyz.clear()
        self._pts.clear()
        self._added = self._converted = 0

    def update(self, t_s: float, x_w: ArrayLike) -> bool:
        """Add the position of time t_s if it is ``min_step_m`` from the last; True if added."""
        if t_s < self._t_s:
            self.clear()
        self._t_s = t_s
        x, y, z = (float(c) for c in np.asarray(x_w, dtype=float)[:3])
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
            return False
        if self._xyz:
            lx, ly, lz = self._xyz[-1]
            if (x - lx) ** 2 + (y - ly) ** 2 + (z - lz) ** 2 < self.min_step_m ** 2:
                return False
        self._xyz.append((x, y, z))
        self._added += 1
        return True

    def points_w(self) -> list[tuple[float, float, float]]:
        return list(self._xyz)

    def sdk_points(self) -> list[Point3]:
        """The positions as the SDK's Point3, converting only those added since the last call (both
        deques have the same bound, so they drop the same oldest points)."""
        n_new = min(self._added - self._converted, len(self._xyz))
        if n_new > 0:
            P = _sdk().Point3
            for k in range(len(self._xyz) - n_new, len(self._xyz)):
                x, y, z = self._xyz[k]
                self._pts.append(P(x=x, y=y, z=z))
            self._converted = self._added
        return list(self._pts)


# --- message helpers ----------------------------------------------------------------------------------------


def sim_ns(t_s: float) -> int:
    """Simulated time [s] -> the integer nanoseconds of a log time and of broadcast_time."""
    return int(round(t_s * 1e9))


def timestamp(t_s: float) -> Timestamp:
    ns = sim_ns(t_s)
    return _sdk().Timestamp(ns // 1_000_000_000, ns % 1_000_000_000)


def _color(rgba: Sequence[float]) -> Color:
    return _sdk().Color(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])


def _quat(q_wxyz: Sequence[float]) -> Quaternion:
    return _sdk().Quaternion(x=float(q_wxyz[1]), y=float(q_wxyz[2]), z=float(q_wxyz[3]), w=float(q_wxyz[0]))


def _pose(p: Sequence[float] = (0.0, 0.0, 0.0), q_wxyz: Sequence[float] = (1.0, 0.0, 0.0, 0.0)) -> Pose:
    M = _sdk()
    return M.Pose(position=M.Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2])), orientation=_quat(q_wxyz))


def _rot_z_q(a: float) -> tuple[float, float, float, float]:
    return (math.cos(0.5 * a), 0.0, 0.0, math.sin(0.5 * a))


def _rot_y_q(a: float) -> tuple[float, float, float, float]:
    return (math.cos(0.5 * a), 0.0, math.sin(0.5 * a), 0.0)


Q_X_TO_Z = _rot_y_q(-0.5 * math.pi)  # an arrow points along its +x: R_y(-90 deg) turns it to +z


def _transform(t: Timestamp, parent: str, child: str, p: Sequence[float], q_wxyz: Sequence[float]) -> FrameTransform:
    M = _sdk()
    return M.FrameTransform(timestamp=t, parent_frame_id=parent, child_frame_id=child,
                            translation=M.Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2])),
                            rotation=_quat(q_wxyz))


# --- the frame tree -----------------------------------------------------------------------------------------


def vehicle_transforms(vehicle: int, t_s: float, y: ArrayLike, geom: VehicleGeometry, *, est: bool = False,
                       r: ArrayLike | None = None) -> list[FrameTransform]:
    """world -> base_N -> va_N_i and base_N -> outer_N_i (i = 0, 1, 2) of state y (truth, or ``est``:
    the estimate's frames ``base_N_est`` ..., without outer ring frames), and world -> ref_N of reference
    r when given (and finite)."""
    k = _kinematics(y)  # type: ignore[arg-type]
    t = timestamp(t_s)
    base = base_frame(vehicle, est)
    out = [_transform(t, WORLD_FRAME, base, k.x_w, k.q_wb)]
    for i, va in enumerate(k.vas):
        out.append(_transform(t, base, va_frame(vehicle, i, est), geom.pivots_b_m[i], va.q_G))
    if not est:
        for i, va in enumerate(k.vas):
            out.append(_transform(t, base, outer_frame(vehicle, i), geom.pivots_b_m[i], va.q_O))
    ref = _ref_pose(r)
    if ref is not None:
        out.append(_transform(t, WORLD_FRAME, ref_frame(vehicle), *ref))
    return out


def frame_transforms(transforms: Iterable[FrameTransform]) -> FrameTransforms:
    """One FrameTransforms message of several vehicles' transforms."""
    return _sdk().FrameTransforms(transforms=list(transforms))


# --- the scene ----------------------------------------------------------------------------------------------


def _circle(radius: float, n: int, z: float = 0.0, cx: float = 0.0, cy: float = 0.0) -> list[Point3]:
    P = _sdk().Point3
    return [P(x=cx + radius * math.cos(TWO_PI * k / n), y=cy + radius * math.sin(TWO_PI * k / n), z=z)
            for k in range(n)]


def _base_primitives(geom: VehicleGeometry, rgba: Sequence[float], ghost: bool) -> dict[str, list[Any]]:
    """The base's primitives in its own frame (constant: built once per geometry and style)."""
    key = f"base/{tuple(rgba)}/{ghost}"
    if key in geom._cache:
        return geom._cache[key]
    M = _sdk()
    col = _color(rgba)
    hub = M.CylinderPrimitive(pose=_pose(), size=M.Vector3(x=2 * geom.hub_radius_m, y=2 * geom.hub_radius_m, z=0.04),
                              bottom_scale=1.0, top_scale=1.0, color=col)
    cubes = []
    for p in geom.pivots_b_m:
        length = math.hypot(p[0], p[1])
        cubes.append(M.CubePrimitive(pose=_pose(0.5 * p, _rot_z_q(math.atan2(p[1], p[0]))),
                                     size=M.Vector3(x=length, y=0.022, z=0.014), color=col))
    nose_x = geom.hub_radius_m + 0.02
    cubes.append(M.CubePrimitive(pose=_pose((nose_x, 0.0, 0.0)), size=M.Vector3(x=0.04, y=0.02, z=0.02),
                                 color=_color((*NOSE_RGBA[:3], rgba[3]))))
    legs, feet = [], []
    for f in geom.feet_b_m:
        if f[2] < -1e-9:  # a foot below an arm: its leg from the arm (z = 0)
            legs += [M.Point3(x=f[0], y=f[1], z=0.0), M.Point3(x=f[0], y=f[1], z=f[2])]
            feet.append(M.SpherePrimitive(pose=_pose(f), size=M.Vector3(x=0.025, y=0.025, z=0.025), color=col))
    lines = [M.LinePrimitive(type=M.LinePrimitiveLineType.LineList, pose=_pose(), thickness=0.008, points=legs,
                             color=col)] if legs else []
    prims = {"cylinders": [hub], "cubes": cubes, "spheres": [] if ghost else feet, "lines": lines}
    geom._cache[key] = prims
    return prims


def _va_constants(geom: VehicleGeometry, i: int) -> dict[str, Any]:
    key = f"va/{i}"
    if key in geom._cache:
        return geom._cache[key]
    M = _sdk()
    r, d = geom.rotor_radius_m, geom.va_cm_m
    ro, ri = geom.outer_ring_radius_m, geom.inner_ring_radius_m
    c = {
        "disc": M.CylinderPrimitive(pose=_pose((0.0, 0.0, d)), size=M.Vector3(x=2 * r, y=2 * r, z=0.004),
                                    bottom_scale=1.0, top_scale=1.0, color=_color(VA_RGBA[i % 3])),
        "motor": M.CylinderPrimitive(pose=_pose((0.0, 0.0, 0.5 * d)), size=M.Vector3(x=0.028, y=0.028, z=0.028),
                                     bottom_scale=1.0, top_scale=1.0, color=_color(BASE_RGBA)),
        # the inner ring turns with G_i (the VA frame): constant in it, with its axle (the outer ring's y)
        "inner": M.LinePrimitive(type=M.LinePrimitiveLineType.LineLoop, pose=_pose(), thickness=0.005,
                                 points=_circle(ri, geom.ring_segments), color=_color(INNER_RING_RGBA)),
        "inner_axle": M.LinePrimitive(type=M.LinePrimitiveLineType.LineList, pose=_pose(), thickness=0.004,
                                      points=[M.Point3(y=-ro), M.Point3(y=ro)], color=_color(INNER_RING_RGBA)),
        # the outer ring turns with O_i = M R_x(theta_1) (its own frame), with its axle: the joint's axis a
        "outer": M.LinePrimitive(type=M.LinePrimitiveLineType.LineLoop, pose=_pose(), thickness=0.005,
                                 points=_circle(ro, geom.ring_segments), color=_color(OUTER_RING_RGBA)),
        "outer_axle": M.LinePrimitive(type=M.LinePrimitiveLineType.LineList, pose=_pose(), thickness=0.004,
                                      points=[M.Point3(x=-1.3 * ro), M.Point3(x=1.3 * ro)],
                                      color=_color(OUTER_RING_RGBA)),
        "thrust_color": _color(THRUST_RGBA),
    }
    geom._cache[key] = c
    return c


def thrust_arrow(f_n: float, geom: VehicleGeometry) -> Any:
    """The thrust f_i e_i3 as an arrow in the VA frame, from the rotor's centre along +z, of total
    length (shaft + head) f_i * thrust_scale_m_per_n (0 for no or a non-finite thrust)."""
    M = _sdk()
    length = max(0.0, float(f_n)) * geom.thrust_scale_m_per_n if math.isfinite(f_n) else 0.0
    head = min(0.3 * length, 0.05)
    return M.ArrowPrimitive(pose=_pose((0.0, 0.0, geom.va_cm_m), Q_X_TO_Z), shaft_length=length - head,
                            shaft_diameter=0.012, head_length=head, head_diameter=0.03,
                            color=_va_constants(geom, 0)["thrust_color"])


def vehicle_entities(vehicle: int, t_s: float, y: ArrayLike, geom: VehicleGeometry, *,
                     thrust_n: ArrayLike | None = None, r: ArrayLike | None = None,
                     trail: Trail | None = None, static: bool = True) -> list[SceneEntity]:
    """One vehicle's entities. Constant in their frames (``static``; False leaves them out): ``base_N``
    (frame base_N), ``va_N_i`` (frame va_N_i: the rotor disc, the motor, the inner ring and its axle),
    ``outer_N_i`` (frame outer_N_i: the outer ring and its axle), ``ref_N`` (the ghost, frame ref_N,
    when r is given and finite). Always: ``thrust_N_i`` (frame va_N_i: the thrust arrow). And
    ``trail_N`` (frame world, when a trail is given; it is not updated here). ``thrust_n``: f_i [N], by
    default the plant's b_F (m_omega_i . e3)^2 of y."""
    M = _sdk()
    t = timestamp(t_s)
    out = []
    if static:
        out.append(M.SceneEntity(timestamp=t, frame_id=base_frame(vehicle), id=f"base_{vehicle}", frame_locked=True,
                                 **_base_primitives(geom, BASE_RGBA, ghost=False)))
        for i in range(N_VA):
            c = _va_constants(geom, i)
            out.append(M.SceneEntity(timestamp=t, frame_id=va_frame(vehicle, i), id=f"va_{vehicle}_{i}",
                                     frame_locked=True, cylinders=[c["disc"], c["motor"]],
                                     lines=[c["inner"], c["inner_axle"]]))
            out.append(M.SceneEntity(timestamp=t, frame_id=outer_frame(vehicle, i), id=f"outer_{vehicle}_{i}",
                                     frame_locked=True, lines=[c["outer"], c["outer_axle"]]))
        if _ref_pose(r) is not None:
            out.append(M.SceneEntity(timestamp=t, frame_id=ref_frame(vehicle), id=f"ref_{vehicle}", frame_locked=True,
                                     **_base_primitives(geom, GHOST_RGBA, ghost=True)))
    if thrust_n is None:
        k = _kinematics(y)  # type: ignore[arg-type]
        f = [geom.b_F * w * w for w in k.w3]
    else:
        f = [float(v) for v in np.asarray(thrust_n).tolist()]
    for i in range(N_VA):
        out.append(M.SceneEntity(timestamp=t, frame_id=va_frame(vehicle, i), id=f"thrust_{vehicle}_{i}",
                                 frame_locked=True, arrows=[thrust_arrow(f[i], geom)]))
    if trail is not None:
        out.append(trail_entity(vehicle, t_s, trail))
    return out


def vehicle_entity_ids(vehicle: int, r: ArrayLike | None, trail: bool, static: bool = True) -> list[str]:
    """The ids of :func:`vehicle_entities` (r: its reference; trail: whether a trail is given), in order."""
    ids = []
    if static:
        ids.append(f"base_{vehicle}")
        for i in range(N_VA):
            ids += [f"va_{vehicle}_{i}", f"outer_{vehicle}_{i}"]
        if _ref_pose(r) is not None:
            ids.append(f"ref_{vehicle}")
    ids += [f"thrust_{vehicle}_{i}" for i in range(N_VA)]
    if trail:
        ids.append(f"trail_{vehicle}")
    return ids


def trail_entity(vehicle: int, t_s: float, trail: Trail) -> SceneEntity:
    """The trail as a line strip in the world frame (``trail_N``)."""
    M = _sdk()
    line = M.LinePrimitive(type=M.LinePrimitiveLineType.LineStrip, pose=_pose(), thickness=0.01,
                           points=trail.sdk_points(), color=_color(TRAIL_RGBA[vehicle % len(TRAIL_RGBA)]))
    return M.SceneEntity(timestamp=timestamp(t_s), frame_id=WORLD_FRAME, id=f"trail_{vehicle}", lines=[line])


def _walls(loop_xy: Sequence[tuple[float, float]], z0: float, z1: float, rgba: Sequence[float],
           n_vertical: int | None = None) -> list[LinePrimitive]:
    """A vertical prism's outline: the loop at the floor and the ceiling, and vertical edges (at every
    vertex, or at ``n_vertical`` of them evenly spaced)."""
    M = _sdk()
    col = _color(rgba)
    loops = [M.LinePrimitive(type=M.LinePrimitiveLineType.LineLoop, pose=_pose(), thickness=0.02,
                             points=[M.Point3(x=x, y=y, z=z) for x, y in loop_xy], color=col) for z in (z0, z1)]
    step = 1 if n_vertical is None else max(1, len(loop_xy) // n_vertical)
    vert = [M.Point3(x=x, y=y, z=z) for x, y in loop_xy[::step] for z in (z0, z1)]
    return [*loops, M.LinePrimitive(type=M.LinePrimitiveLineType.LineList, pose=_pose(), thickness=0.01,
                                    points=vert, color=col)]


def _circle_xy(cx: float, cy: float, radius: float, n: int = 48) -> list[tuple[float, float]]:
    return [(cx + radius * math.cos(TWO_PI * k / n), cy + radius * math.sin(TWO_PI * k / n)) for k in range(n)]


def fence_entity(t_s: float, fence: Fence, *, floor_z_m: float | None = None,
                 ceiling_z_m: float | None = None, entity_id: str = "fence") -> SceneEntity | None:
    """The fence (id ``entity_id``, frame world) of autopilot.geofence.Fence, None if nothing is defined.

    Polygons and circles (inclusion green, exclusion red) and GF_MAX_HOR_DIST (amber, a circle about
    home) are vertical walls from ``floor_z_m`` (default home's height) to ``ceiling_z_m`` (default home
    + GF_MAX_VER_DIST, or + FENCE_HEIGHT_M without one); the box (blue) is drawn at its own floor and
    ceiling. GF_MAX_VER_DIST alone has no walls to draw."""
    from autopilot.geofence import Circle  # the fence's types (pure; no SDK)

    if not fence.defined:
        return None
    hx, hy, hz = fence.home_w
    z0 = hz if floor_z_m is None else float(floor_z_m)
    z1 = (hz + (fence.max_ver_dist_m or FENCE_HEIGHT_M)) if ceiling_z_m is None else float(ceiling_z_m)
    lines: list[LinePrimitive] = []
    for a in fence.areas:
        rgba = FENCE_RGBA["inclusion" if a.inclusion else "exclusion"]
        if isinstance(a, Circle):
            lines += _walls(_circle_xy(a.center_xy[0], a.center_xy[1], a.radius_m), z0, z1, rgba, n_vertical=8)
        else:
            lines += _walls(list(a.vertices_xy), z0, z1, rgba)
    if fence.max_hor_dist_m > 0.0:
        lines += _walls(_circle_xy(hx, hy, fence.max_hor_dist_m), z0, z1, FENCE_RGBA["max_dist"], n_vertical=8)
    if fence.box is not None:
        b = fence.box
        corners = [(hx + b.x_min_m, hy + b.y_min_m), (hx + b.x_max_m, hy + b.y_min_m),
                   (hx + b.x_max_m, hy + b.y_max_m), (hx + b.x_min_m, hy + b.y_max_m)]
        lines += _walls(corners, hz + b.z_min_m, hz + b.z_max_m, FENCE_RGBA["box"])
    return _sdk().SceneEntity(timestamp=timestamp(t_s), frame_id=WORLD_FRAME, id=entity_id, lines=lines)


def mission_entity(vehicle: int, t_s: float, waypoints_w: Sequence[Sequence[float]],
                   current: int | None = None) -> SceneEntity | None:
    """The mission's waypoints (``mission_N``, frame world): a sphere at each (the current one larger)
    and the line strip through them. Items with a non-finite coordinate (NaN: keep the current one)
    are left out. None without a finite waypoint."""
    M = _sdk()
    pts = [(k, tuple(float(c) for c in w[:3])) for k, w in enumerate(waypoints_w)]
    pts = [(k, p) for k, p in pts if all(math.isfinite(c) for c in p)]
    if not pts:
        return None
    col = _color(MISSION_RGBA)
    spheres = []
    for k, p in pts:
        s = 0.25 if k == current else 0.12
        spheres.append(M.SpherePrimitive(pose=_pose(p), size=M.Vector3(x=s, y=s, z=s), color=col))
    line = M.LinePrimitive(type=M.LinePrimitiveLineType.LineStrip, pose=_pose(), thickness=0.015,
                           points=[M.Point3(x=p[0], y=p[1], z=p[2]) for _, p in pts], color=col)
    texts = [M.TextPrimitive(pose=_pose((p[0], p[1], p[2] + 0.2)), billboard=True, font_size=14.0,
                             scale_invariant=True, color=col, text=str(k)) for k, p in pts]
    return M.SceneEntity(timestamp=timestamp(t_s), frame_id=WORLD_FRAME, id=f"mission_{vehicle}", spheres=spheres,
                         lines=[line], texts=texts)


def scene_update(entities: Iterable[SceneEntity | None], deleted_ids: Iterable[str] = (),
                 t_s: float = 0.0) -> SceneUpdate:
    """One SceneUpdate of these entities (None left out): entities replace those of the same id, and a
    viewer keeps every other entity it has (they have no lifetime) unless deleted: ``deleted_ids`` are
    deleted (those stamped before ``t_s`` [s], the update's time)."""
    M = _sdk()
    gone = [M.SceneEntityDeletion(timestamp=timestamp(t_s), type=M.SceneEntityDeletionType.MatchingId, id=i)
            for i in deleted_ids]
    return M.SceneUpdate(deletions=gone, entities=[e for e in entities if e is not None])
