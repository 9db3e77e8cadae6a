"""The geofence: where the vehicle may fly, and whether it is there. Pure: inputs in, outputs out.

No clock, no transport, no MAVLink. Everything is in the world frame (ENU, z up, metres, origin at
home, x east, y north); a fence arrives already in it (the bridge converts MAVLink's lat/lon).

What limits the vehicle (PX4's navigator, ``src/modules/navigator/geofence.cpp``, is the reference):

| limit | breached when | :class:`Breach` | FENCE_BREACH |
|---|---|---|---|
| GF_MAX_HOR_DIST (0: off) | horizontal distance from home > it (``isCloserThanMaxDistToHome``) | HOR_DIST | BOUNDARY |
| GF_MAX_VER_DIST (0: off) | height above home > it (``isBelowMaxAltitude``) | VER_DIST | MAXALT |
| inclusion polygons/circles | outside them (``isInsidePolygonOrCircle``, below) | INCLUSION | BOUNDARY |
| exclusion polygons/circles | inside one of them | EXCLUSION | BOUNDARY |
| the box (GF_BOX_EN, ours): walls | x or y outside GF_BOX_X/Y_MIN..MAX | BOX_WALL | BOUNDARY |
| the box: floor, ceiling | z below GF_BOX_Z_MIN, above GF_BOX_Z_MAX | BOX_FLOOR, BOX_CEILING | MINALT, MAXALT |

Several areas (PX4's ``Geofence::isInsidePolygonOrCircle``, which ANDs every area's
``checkPointAgainstPolygonCircle``): the vehicle must be outside every exclusion area and inside
every inclusion area, i.e. inclusion areas *intersect*. PX4's original design (PR #7238, 2017) was
the union ("inside at least one inclusion area"); today's code intersects, issue #27099 (2026)
asking for the union was closed unmerged, and MAVLink's "inclusion group" (param 2 of
MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION / _CIRCLE_INCLUSION) says the same: inside ALL the
inclusion areas of a group, inside at least one group. PX4 ignores the group (all areas are one
group); here each area carries its ``group`` (default 0), so with the default this is PX4's
behaviour, and distinct groups give the union.

Boundaries: a point on a polygon's edge or a circle is *inside* that area (PNPOLY ray casting with
the edges counted inside, to 1e-9 m), so it is allowed by an inclusion area and breaches an exclusion
area; exactly at GF_MAX_HOR_DIST / GF_MAX_VER_DIST or on the box's faces is allowed. (PX4's circle
test is strict, ``d < r``, and its max-distance tests differ between releases at equality: these
are measure-zero differences.) Polygons and circles have no height (PX4 ignores the items' alt).

Prediction (GF_PREDICT, PX4's ``GeofenceBreachAvoidance::computeBrakingDistanceMultirotor`` and
``computeVerticalBrakingDistanceMultirotor`` as used in ``Navigator::geofence_breach_check``): with
it, the test point is where braking at ``a_max`` would stop: horizontally |v_h|^2 / (2 a_max) ahead
along the horizontal velocity, vertically v_z |v_z| / (2 a_max), i.e. x + v |v| / (2 a_max). PX4
brakes along a jerk-limited profile and adds one 200 ms check interval (``t_react_s`` here; the
check runs every period). Only the test point is checked, as in PX4: a vehicle outside that will
stop inside is not breaching. PX4 v1.18 removed GF_PREDICT (its last description: "experimental,
known for causing flyaways"); its default there was 0, so it is here.

GF_ACTION (PX4's values, :class:`GeofenceAction`; 4, terminate, is refused on this vehicle): with 0
PX4 checks nothing (``Navigator::geofence_breach_check`` returns), so :class:`FenceMonitor` never
breaches; a target (a goto, a reposition) is refused only when the action is neither none nor a
warning (``Navigator::geofence_allows_position``, :attr:`Fence.refuses_targets`); a mission item is
checked whatever the action (``MissionFeasibilityChecker::checkGeofence``). Arming is refused while
breached (commander ``GeofenceChecks::checkAndReport``: :attr:`FenceStatus.breach_status`).

An upload PX4 would drop (``checkHomeRequirementsForGeofence`` and
``checkCurrentPositionRequirementsForGeofence``: home, and in the air the vehicle, must be inside the
areas) is refused whole here, with the reason (:meth:`Fence.upload_refusal`), not area by area.

Cost (1 kHz, 30 vehicles in one process): :meth:`Fence.breach` with nothing defined returns at once
(~0.15 us); with a 10-vertex polygon ~1.5 us (plain floats, a bounding box first, one pass over
precomputed edges). Pass positions as tuples or lists of floats where it matters; a numpy array
works (about twice as slow per call).
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol

from tricopter_common.messages import MissionAction as MA

if TYPE_CHECKING:
    from typing import TypeAlias

    import numpy as np
    from numpy.typing import NDArray

    Point: TypeAlias = Sequence[float] | NDArray[np.float64]  # a world point [m]: a tuple or an array

__all__ = [
    "BOX_PARAMS", "PARAM_NAMES", "Area", "Box", "Breach", "Circle", "Fence", "FenceBreach", "FenceChange",
    "FenceError", "FenceEvent", "FenceItem", "FenceMonitor", "FenceStatus", "GeofenceAction", "Polygon",
    "areas_from_items", "breach_type",
    "stopping_point",
]

EDGE_TOL_M = 1e-9  # a point this close to a polygon's edge or a circle is on it (inside the area)


class FenceError(ValueError):
    """A fence shape or fence setting that cannot be used; the message says why."""


class GeofenceAction(enum.IntEnum):
    """GF_ACTION, PX4's values (``geofence_result_s::GF_ACTION_*``). TERMINATE is refused here."""

    NONE = 0
    WARNING = 1
    HOLD = 2  # PX4's "Hold mode" (AUTO_LOITER)
    RETURN = 3
    TERMINATE = 4
    LAND = 5


class Breach(enum.IntFlag):
    """Which limits a point violates (0: none)."""

    NONE = 0
    HOR_DIST = 1  # farther than GF_MAX_HOR_DIST from home
    VER_DIST = 2  # higher than GF_MAX_VER_DIST above home
    INCLUSION = 4  # outside the inclusion polygons/circles
    EXCLUSION = 8  # inside an exclusion polygon/circle
    BOX_WALL = 16  # outside the box's walls (x or y)
    BOX_FLOOR = 32  # below the box's floor
    BOX_CEILING = 64  # above the box's ceiling
    BOX = BOX_WALL | BOX_FLOOR | BOX_CEILING


_BREACHES: tuple[Breach, ...] = tuple(Breach(i) for i in range(128))  # int -> member without the enum call
_HORIZONTAL = Breach.HOR_DIST | Breach.INCLUSION | Breach.EXCLUSION | Breach.BOX_WALL


class FenceBreach(enum.IntEnum):
    """MAVLink's FENCE_BREACH (FENCE_STATUS.breach_type)."""

    NONE = 0
    MINALT = 1
    MAXALT = 2
    BOUNDARY = 3


def breach_type(b: Breach) -> FenceBreach:
    """The FENCE_BREACH of a breach: a horizontal limit before a ceiling before a floor (ArduPilot's
    ``GCS_MAVLINK::send_fence_status`` order, the producer of FENCE_STATUS)."""
    if b & _HORIZONTAL:
        return FenceBreach.BOUNDARY
    if b & (Breach.VER_DIST | Breach.BOX_CEILING):
        return FenceBreach.MAXALT
    if b & Breach.BOX_FLOOR:
        return FenceBreach.MINALT
    return FenceBreach.NONE


# --- the shapes -------------------------------------------------------------------------------------------

def _pair(what: str, v: object) -> tuple[float, float]:
    try:
        a, b = v  # type: ignore[misc]
        x, y = float(a), float(b)
    except (TypeError, ValueError):
        raise FenceError(f"{what}: expected an (x, y) pair of numbers, got {v!r}") from None
    if not (math.isfinite(x) and math.isfinite(y)):
        raise FenceError(f"{what} ({x:g}, {y:g}) is not finite")
    return x, y


def _group(g: object) -> int:
    if isinstance(g, bool) or not isinstance(g, int) or g < 0:
        raise FenceError(f"inclusion group {g!r}: expected an integer >= 0")
    return g


def _orient(ax: float, ay: float, bx: float, by: float, cx: float, cy: float) -> float:
    return (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)


def _on_segment(ax: float, ay: float, bx: float, by: float, cx: float, cy: float) -> bool:
    """c (collinear with a-b) within the segment's extents."""
    return min(ax, bx) <= cx <= max(ax, bx) and min(ay, by) <= cy <= max(ay, by)


def _segments_meet(p: tuple[float, float], q: tuple[float, float], r: tuple[float, float],
                   s: tuple[float, float]) -> bool:
    """Do the closed segments p-q and r-s share a point?"""
    d1 = _orient(*r, *s, *p)
    d2 = _orient(*r, *s, *q)
    d3 = _orient(*p, *q, *r)
    d4 = _orient(*p, *q, *s)
    if ((d1 > 0 > d2) or (d1 < 0 < d2)) and ((d3 > 0 > d4) or (d3 < 0 < d4)):
        return True
    return ((d1 == 0 and _on_segment(*r, *s, *p)) or (d2 == 0 and _on_segment(*r, *s, *q))
            or (d3 == 0 and _on_segment(*p, *q, *r)) or (d4 == 0 and _on_segment(*p, *q, *s)))


def _check_simple(v: tuple[tuple[float, float], ...]) -> None:
    """FenceError unless the closed polygon v has area and no edge meets another except its neighbours
    at their shared vertex (MAVLink: "the polygon must not be self-intersecting"; PX4's PNPOLY
    ``insidePolygon`` "only supports non-complex polygons")."""
    n = len(v)
    for i in range(n):
        j = (i + 1) % n
        if math.dist(v[i], v[j]) <= EDGE_TOL_M:
            hint = " (a polygon closes itself: do not repeat the first vertex at the end)" if j == 0 else ""
            raise FenceError(f"vertices {i} and {j} coincide{hint}")
    xs, ys = [p[0] for p in v], [p[1] for p in v]
    tiny = 1e-12 * max(max(xs) - min(xs), max(ys) - min(ys)) ** 2
    if all(abs(_orient(*v[i - 1], *v[i], *v[(i + 1) % n])) <= tiny for i in range(n)):
        raise FenceError("the polygon has no area (its vertices are collinear)")
    edges = [(v[i], v[(i + 1) % n]) for i in range(n)]
    for i in range(n):
        for j in range(i + 1, n):
            (p, q), (r, s) = edges[i], edges[j]
            if j == i + 1 or (i == 0 and j == n - 1):  # neighbours: they share one vertex
                shared, a, b = (q, p, s) if j == i + 1 else (p, q, r)
                if (_orient(*shared, *a, *b) == 0
                        and (a[0] - shared[0]) * (b[0] - shared[0]) + (a[1] - shared[1]) * (b[1] - shared[1]) > 0):
                    raise FenceError(f"edges {i} and {j} overlap (the polygon doubles back at a vertex)")
            elif _segments_meet(p, q, r, s):
                raise FenceError(f"edges {i} and {j} cross: the polygon must not be self-intersecting")
    if abs(sum(v[i][0] * v[(i + 1) % n][1] - v[(i + 1) % n][0] * v[i][1] for i in range(n))) <= tiny:
        raise FenceError("the polygon has no area")


@dataclass(frozen=True)
class Polygon:
    """A fence polygon, world ENU [m]: >= 3 vertices, closed implicitly, simple (not self-intersecting).

    ``inclusion``: the vehicle must stay inside (MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION), else
    outside (..._EXCLUSION). ``group``: MAVLink's inclusion group (ignored for an exclusion area)."""

    vertices_xy: tuple[tuple[float, float], ...]
    inclusion: bool
    group: int = 0
    # (y_lo, y_hi, ay, by, ax, dx, dy, tol, t_hi) per edge, a the lower endpoint: the same edges
    # whatever the vertex order or the starting vertex, so the test is exactly invariant under both
    _edges: tuple[tuple[float, ...], ...] = field(init=False, repr=False, compare=False)
    _bbox: tuple[float, float, float, float] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        try:
            raw = tuple(self.vertices_xy)
        except TypeError:
            raise FenceError(f"polygon vertices: expected a sequence of (x, y) pairs, got {self.vertices_xy!r}") \
                from None
        if len(raw) < 3:
            raise FenceError(f"a polygon needs at least 3 vertices, got {len(raw)}")
        v = tuple(_pair(f"vertex {i}", p) for i, p in enumerate(raw))
        _check_simple(v)
        object.__setattr__(self, "vertices_xy", v)
        object.__setattr__(self, "inclusion", bool(self.inclusion))
        object.__setattr__(self, "group", _group(self.group))
        edges = []
        for i in range(len(v)):
            p, q = v[i], v[(i + 1) % len(v)]
            (ax, ay), (bx, by) = (p, q) if (p[1], p[0]) <= (q[1], q[0]) else (q, p)
            dx, dy = bx - ax, by - ay
            length = math.hypot(dx, dy)
            tol = EDGE_TOL_M * length  # |cross| <= tol: within EDGE_TOL_M of the edge's line
            edges.append((ay - EDGE_TOL_M, by + EDGE_TOL_M, ay, by, ax, dx, dy, tol, length * length + tol))
        object.__setattr__(self, "_edges", tuple(edges))
        xs, ys = [p[0] for p in v], [p[1] for p in v]
        object.__setattr__(self, "_bbox", (min(xs) - EDGE_TOL_M, max(xs) + EDGE_TOL_M,
                                           min(ys) - EDGE_TOL_M, max(ys) + EDGE_TOL_M))

    def contains_xy(self, x: float, y: float) -> bool:
        """Is (x, y) inside or on the edge? Ray casting (PX4's PNPOLY ``Geofence::insidePolygon``:
        a crossing counts where one end is at or below y and the other above), with the edges inside."""
        xmin, xmax, ymin, ymax = self._bbox
        if x < xmin or x > xmax or y < ymin or y > ymax:
            return False
        inside = False
        for y_lo, y_hi, ay, by, ax, dx, dy, tol, t_hi in self._edges:
            if y < y_lo or y > y_hi:
                continue
            ry, rx = y - ay, x - ax
            c = dx * ry - dy * rx  # > 0: the edge passes right of the point (dy >= 0)
            if -tol <= c <= tol and -tol <= dx * rx + dy * ry <= t_hi:
                return True  # on the edge
            if ay <= y < by and c > 0:
                inside = not inside
        return inside

    def signed_distance_xy(self, x: float, y: float) -> float:
        """Distance to the nearest edge [m], positive inside (0 on an edge)."""
        d2 = math.inf
        for _, _, ay, _, ax, dx, dy, _, _ in self._edges:
            rx, ry = x - ax, y - ay
            t = min(max((rx * dx + ry * dy) / (dx * dx + dy * dy), 0.0), 1.0)
            ex, ey = rx - t * dx, ry - t * dy
            d2 = min(d2, ex * ex + ey * ey)
        d = math.sqrt(d2)
        return d if self.contains_xy(x, y) else -d


@dataclass(frozen=True)
class Circle:
    """A fence circle, world ENU [m] (MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION / _EXCLUSION)."""

    center_xy: tuple[float, float]
    radius_m: float
    inclusion: bool
    group: int = 0
    _r2: float = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "center_xy", _pair("circle centre", self.center_xy))
        try:
            r = float(self.radius_m)
        except (TypeError, ValueError):
            raise FenceError(f"circle radius: expected a number, got {self.radius_m!r}") from None
        if not (math.isfinite(r) and r > 0.0):
            raise FenceError(f"circle radius {r:g} m: must be finite and > 0")
        object.__setattr__(self, "radius_m", r)
        object.__setattr__(self, "inclusion", bool(self.inclusion))
        object.__setattr__(self, "group", _group(self.group))
        object.__setattr__(self, "_r2", (r + EDGE_TOL_M) ** 2)

    def contains_xy(self, x: float, y: float) -> bool:
        """Is (x, y) inside or on the circle? (PX4's ``Geofence::insideCircle``, closed here.)"""
        cx, cy = self.center_xy
        dx, dy = x - cx, y - cy
        return dx * dx + dy * dy <= self._r2

    def signed_distance_xy(self, x: float, y: float) -> float:
        """Distance to the circle [m], positive inside."""
        cx, cy = self.center_xy
        return self.radius_m - math.hypot(x - cx, y - cy)


Area = Polygon | Circle

# GF_BOX_*: the box fence's parameters, in Box's field order
BOX_PARAMS = ("GF_BOX_X_MIN", "GF_BOX_X_MAX", "GF_BOX_Y_MIN", "GF_BOX_Y_MAX", "GF_BOX_Z_MIN", "GF_BOX_Z_MAX")
PARAM_NAMES = ("GF_ACTION", "GF_MAX_HOR_DIST", "GF_MAX_VER_DIST", "GF_PREDICT", "GF_BOX_EN", *BOX_PARAMS)


@dataclass(frozen=True)
class Box:
    """The box fence (GF_BOX_*, ours: a lab's walls, floor and ceiling from parameters alone): an
    inclusion volume, world ENU axes, relative to home [m], faces included."""

    x_min_m: float
    x_max_m: float
    y_min_m: float
    y_max_m: float
    z_min_m: float
    z_max_m: float

    def __post_init__(self) -> None:
        vals = []
        for name, v in zip(BOX_PARAMS, (self.x_min_m, self.x_max_m, self.y_min_m, self.y_max_m, self.z_min_m,
                                        self.z_max_m), strict=True):
            try:
                f = float(v)
            except (TypeError, ValueError):
                raise FenceError(f"{name}: expected a number, got {v!r}") from None
            if not math.isfinite(f):
                raise FenceError(f"{name} {f:g} is not finite")
            vals.append(f)
        for k in range(0, 6, 2):
            if not vals[k] < vals[k + 1]:
                raise FenceError(f"{BOX_PARAMS[k]} {vals[k]:g} must be below {BOX_PARAMS[k + 1]} {vals[k + 1]:g}")
        for name, f in zip(("x_min_m", "x_max_m", "y_min_m", "y_max_m", "z_min_m", "z_max_m"), vals, strict=True):
            object.__setattr__(self, name, f)


class _Params(Protocol):
    def __getitem__(self, name: str, /) -> float: ...


# --- the fence --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Fence:
    """Everything that limits the vehicle: the uploaded areas, PX4's max distances, the box, and
    what a breach does. Immutable: a change of parameters or an upload builds a new one
    (:meth:`from_params`)."""

    areas: tuple[Area, ...] = ()
    max_hor_dist_m: float = 0.0  # GF_MAX_HOR_DIST, 0: off
    max_ver_dist_m: float = 0.0  # GF_MAX_VER_DIST, 0: off
    box: Box | None = None  # GF_BOX_EN and GF_BOX_*
    predict: bool = False  # GF_PREDICT
    action: GeofenceAction = GeofenceAction.HOLD  # GF_ACTION
    home_w: tuple[float, float, float] = (0.0, 0.0, 0.0)
    _checks: bool = field(init=False, repr=False, compare=False)
    _incl: tuple[tuple[Callable[[float, float], bool], ...], ...] = field(init=False, repr=False, compare=False)
    _excl: tuple[Callable[[float, float], bool], ...] = field(init=False, repr=False, compare=False)
    _hor2: float = field(init=False, repr=False, compare=False)
    _box_w: tuple[float, ...] | None = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        areas = tuple(self.areas)
        for i, a in enumerate(areas):
            if not isinstance(a, Polygon | Circle):
                raise FenceError(f"area {i}: expected a Polygon or a Circle, got {type(a).__name__}")
        for name, v in (("GF_MAX_HOR_DIST", self.max_hor_dist_m), ("GF_MAX_VER_DIST", self.max_ver_dist_m)):
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0.0):
                raise FenceError(f"{name} {v!r}: must be finite and >= 0 (0: off)")
        try:
            action = GeofenceAction(int(self.action))
        except ValueError:
            raise FenceError(f"GF_ACTION {self.action!r}: not one of PX4's values 0-5") from None
        if action == GeofenceAction.TERMINATE:
            raise FenceError("GF_ACTION 4 (terminate) is refused on this vehicle")
        if self.box is not None and not isinstance(self.box, Box):
            raise FenceError(f"box: expected a Box, got {type(self.box).__name__}")
        home = tuple(float(c) for c in self.home_w)
        if len(home) != 3 or not all(map(math.isfinite, home)):
            raise FenceError(f"home {self.home_w!r}: expected 3 finite coordinates")
        set_ = object.__setattr__
        set_(self, "areas", areas)
        set_(self, "max_hor_dist_m", float(self.max_hor_dist_m))
        set_(self, "max_ver_dist_m", float(self.max_ver_dist_m))
        set_(self, "predict", bool(self.predict))
        set_(self, "action", action)
        set_(self, "home_w", home)
        groups: dict[int, list[Callable[[float, float], bool]]] = {}
        for a in areas:
            if a.inclusion:
                groups.setdefault(a.group, []).append(a.contains_xy)
        set_(self, "_incl", tuple(tuple(g) for _, g in sorted(groups.items())))
        set_(self, "_excl", tuple(a.contains_xy for a in areas if not a.inclusion))
        set_(self, "_hor2", self.max_hor_dist_m ** 2)
        b = self.box
        hx, hy, hz = home
        set_(self, "_box_w", None if b is None else (hx + b.x_min_m, hx + b.x_max_m, hy + b.y_min_m, hy + b.y_max_m,
                                                      hz + b.z_min_m, hz + b.z_max_m))
        set_(self, "_checks", bool(areas or self.max_hor_dist_m or self.max_ver_dist_m or b is not None))

    @classmethod
    def from_params(cls, p: _Params, areas: Iterable[Area] = (),
                    home_w: Point = (0.0, 0.0, 0.0)) -> Fence:
        """The fence of the GF_* parameters (:data:`PARAM_NAMES`; a ParamStore) and the uploaded areas.
        FenceError if the box is enabled with a face not below its opposite."""
        box = Box(*(p[n] for n in BOX_PARAMS)) if int(p["GF_BOX_EN"]) else None
        return cls(tuple(areas), p["GF_MAX_HOR_DIST"], p["GF_MAX_VER_DIST"], box, bool(int(p["GF_PREDICT"])),
                   GeofenceAction(int(p["GF_ACTION"])), (float(home_w[0]), float(home_w[1]), float(home_w[2])))

    @property
    def defined(self) -> bool:
        """Is there anything to check (an area, a max distance or the box)?"""
        return self._checks

    @property
    def refuses_targets(self) -> bool:
        """Are targets outside the fence refused? Only when GF_ACTION is neither none nor a warning
        (PX4's ``Navigator::geofence_allows_position``)."""
        return self._checks and self.action not in (GeofenceAction.NONE, GeofenceAction.WARNING)

    # --- the queries ------------------------------------------------------------------------------------
    def breach(self, x_w: Point) -> Breach:
        """The limits position x_w (world [m]) violates (PX4's ``Geofence::checkPointAgainstAllGeofences``:
        ``isCloserThanMaxDistToHome``, ``isBelowMaxAltitude``, ``isInsidePolygonOrCircle``; and the box).
        x_w must be finite. NONE at once when nothing is defined."""
        if not self._checks:
            return Breach.NONE
        return self._breach_xyz(x_w[0], x_w[1], x_w[2])

    def predicted_breach(self, x_w: Point, v_w: Point, a_max_m_s2: float,
                         t_react_s: float = 0.0) -> Breach:
        """The limits the stopping point violates: where braking at a_max_m_s2 [m/s^2] from velocity
        v_w (world [m/s]), after t_react_s [s] at v_w, would stop (:meth:`stopping_point`; PX4's
        GF_PREDICT test point). Only that point is checked, as in PX4."""
        if not self._checks:
            return Breach.NONE
        return self._breach_xyz(*stopping_point(x_w, v_w, a_max_m_s2, t_react_s))

    def _breach_xyz(self, x: float, y: float, z: float) -> Breach:
        f = 0
        hx, hy, hz = self.home_w
        if self._hor2:
            dx, dy = x - hx, y - hy
            if dx * dx + dy * dy > self._hor2:
                f = 1
        if self.max_ver_dist_m and z - hz > self.max_ver_dist_m:
            f |= 2
        if self._incl:
            inside = False
            for group in self._incl:  # inside every area of one group (PX4: one group, every area)
                for contains in group:
                    if not contains(x, y):
                        break
                else:
                    inside = True
                    break
            if not inside:
                f |= 4
        for contains in self._excl:
            if contains(x, y):
                f |= 8
                break
        b = self._box_w
        if b is not None:
            if x < b[0] or x > b[1] or y < b[2] or y > b[3]:
                f |= 16
            if z < b[4]:
                f |= 32
            elif z > b[5]:
                f |= 64
        return _BREACHES[f]

    def target_ok(self, x_w: Point) -> str:
        """'' if a target (a goto, a setpoint, a mission item) at x_w (world [m]) is inside the fence,
        else why not, naming each limit and the distance, e.g. "beyond the geofence: 12.3 m from
        home, GF_MAX_HOR_DIST 10". A target with a non-finite coordinate is not checked ('', as
        PX4's ``geofence_allows_position``): resolve "keep" (NaN) components first. Whether to refuse
        is the caller's: :attr:`refuses_targets` for gotos, always for mission items (PX4)."""
        if not self._checks:
            return ""
        x, y, z = float(x_w[0]), float(x_w[1]), float(x_w[2])
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
            return ""
        b = self._breach_xyz(x, y, z)
        return "; ".join(self._reasons(x, y, z, b)) if b else ""

    def _reasons(self, x: float, y: float, z: float, b: Breach) -> list[str]:
        hx, hy, hz = self.home_w
        out = []
        if b & Breach.HOR_DIST:
            out.append(f"beyond the geofence: {math.hypot(x - hx, y - hy):.1f} m from home, "
                       f"GF_MAX_HOR_DIST {self.max_hor_dist_m:g}")
        if b & Breach.VER_DIST:
            out.append(f"above the geofence: {z - hz:.1f} m above home, GF_MAX_VER_DIST {self.max_ver_dist_m:g}")
        if b & Breach.INCLUSION:
            out.append(f"outside the geofence: {-self._inclusion_sd(x, y):.1f} m outside its inclusion areas")
        if b & Breach.EXCLUSION:
            i, a = next((i, a) for i, a in enumerate(self.areas) if not a.inclusion and a.contains_xy(x, y))
            out.append(f"inside geofence exclusion area {i} ({type(a).__name__.lower()}): "
                       f"{a.signed_distance_xy(x, y):.1f} m from its edge")
        box = self.box
        if box is not None and b & Breach.BOX:
            rel = (x - hx, y - hy, z - hz)
            lims = (box.x_min_m, box.x_max_m, box.y_min_m, box.y_max_m, box.z_min_m, box.z_max_m)
            for k, axis in enumerate("xyz"):
                lo, hi = lims[2 * k], lims[2 * k + 1]
                if rel[k] < lo:
                    where = "below" if axis == "z" else "outside"
                    out.append(f"{where} the box fence: {axis} {rel[k]:.1f} m, {BOX_PARAMS[2 * k]} {lo:g}")
                elif rel[k] > hi:
                    where = "above" if axis == "z" else "outside"
                    out.append(f"{where} the box fence: {axis} {rel[k]:.1f} m, {BOX_PARAMS[2 * k + 1]} {hi:g}")
        return out

    def _inclusion_sd(self, x: float, y: float) -> float:
        """The inclusion areas' signed distance: max over groups of the min over a group's areas."""
        groups: dict[int, float] = {}
        for a in self.areas:
            if a.inclusion:
                d = a.signed_distance_xy(x, y)
                groups[a.group] = min(groups.get(a.group, math.inf), d)
        return max(groups.values()) if groups else math.inf

    def distance_to_boundary(self, x_w: Point) -> float:
        """Signed horizontal distance [m] to the nearest horizontal limit (GF_MAX_HOR_DIST's circle,
        the areas, the box's walls), positive inside, +inf if there is none. Exact for one limit;
        where limits combine (min for "and", max for "or") the sign is always right and the size a
        lower bound: the vehicle is at least this far from leaving (or from getting back in)."""
        x, y = float(x_w[0]), float(x_w[1])
        hx, hy, _ = self.home_w
        d = math.inf
        if self.max_hor_dist_m:
            d = self.max_hor_dist_m - math.hypot(x - hx, y - hy)
        if self._incl:
            d = min(d, self._inclusion_sd(x, y))
        for a in self.areas:
            if not a.inclusion:
                d = min(d, -a.signed_distance_xy(x, y))
        b = self._box_w
        if b is not None:
            ox = max(b[0] - x, 0.0, x - b[1])
            oy = max(b[2] - y, 0.0, y - b[3])
            sd = -math.hypot(ox, oy) if ox or oy else min(x - b[0], b[1] - x, y - b[2], b[3] - y)
            d = min(d, sd)
        return d

    def upload_refusal(self, x_w: Point | None = None) -> str:
        """'' if these areas may be used, else why not: home (and x_w, the vehicle's position, which
        the caller passes in the air when GF_ACTION is not none) must be inside the inclusion areas and
        outside the exclusion areas (PX4's ``checkHomeRequirementsForGeofence`` and
        ``checkCurrentPositionRequirementsForGeofence``, which drop such an area; refused whole here)."""
        points = [("home", self.home_w[0], self.home_w[1])]
        if x_w is not None:
            points.append(("the vehicle's position", float(x_w[0]), float(x_w[1])))
        for what, x, y in points:
            for i, a in enumerate(self.areas):
                if not a.inclusion and a.contains_xy(x, y):
                    return f"geofence exclusion area {i} contains {what}"
            if self._incl and not self._inside_inclusion(x, y):
                lone = len(self._incl) == 1
                i = next((i for i, a in enumerate(self.areas) if a.inclusion and not a.contains_xy(x, y)), -1)
                return (f"geofence inclusion area {i} does not contain {what}" if lone
                        else f"no geofence inclusion group contains {what}")
        return ""

    def _inside_inclusion(self, x: float, y: float) -> bool:
        return any(all(c(x, y) for c in g) for g in self._incl)


def stopping_point(x_w: Point, v_w: Point, a_max_m_s2: float,
                   t_react_s: float = 0.0) -> tuple[float, float, float]:
    """Where braking at a_max_m_s2 [m/s^2] from v_w (world [m/s]) stops, after t_react_s [s] at v_w:
    horizontally |v_h|^2 / (2 a) ahead along v_h, vertically v_z |v_z| / (2 a), i.e. x + v |v| / (2 a)
    (PX4's GF_PREDICT test point, ``computeBrakingDistanceMultirotor`` and its vertical twin)."""
    a = float(a_max_m_s2)
    if not (math.isfinite(a) and a > 0.0):
        raise ValueError(f"a_max_m_s2 {a_max_m_s2!r}: must be finite and > 0")
    vx, vy, vz = float(v_w[0]), float(v_w[1]), float(v_w[2])
    k = 0.5 / a
    sh = math.hypot(vx, vy) * k + t_react_s
    return (float(x_w[0]) + vx * sh, float(x_w[1]) + vy * sh, float(x_w[2]) + vz * (abs(vz) * k + t_react_s))


# --- the uploaded list -------------------------------------------------------------------------------------

class FenceItem(Protocol):
    """One item of a FENCE_SET list (autopilot/mission.py MissionItem): what :func:`areas_from_items` reads."""

    @property
    def action(self) -> int: ...
    @property
    def x_w(self) -> tuple[float, float, float]: ...
    @property
    def vertices(self) -> int: ...
    @property
    def group(self) -> int: ...
    @property
    def radius_m(self) -> float: ...


def areas_from_items(items: Sequence[FenceItem]) -> tuple[Area, ...]:
    """The areas of an uploaded fence list, as MAVLink's fence protocol lays them out: a polygon is
    ``vertices`` consecutive vertex items of one kind (MAV_CMD_NAV_FENCE_POLYGON_VERTEX_*, param1 the
    count, on every vertex), a circle one item; a return point is skipped. FenceError (naming the item)
    if the layout or a shape is wrong."""
    out: list[Area] = []
    i = 0
    while i < len(items):
        it = items[i]
        act = int(it.action)
        if act == MA.FENCE_RETURN:
            i += 1
            continue
        if act in (MA.FENCE_CIRCLE_INCLUSION, MA.FENCE_CIRCLE_EXCLUSION):
            try:
                out.append(Circle((it.x_w[0], it.x_w[1]), it.radius_m, act == MA.FENCE_CIRCLE_INCLUSION, it.group))
            except FenceError as exc:
                raise FenceError(f"fence item {i}: {exc}") from None
            i += 1
            continue
        if act not in (MA.FENCE_POLYGON_INCLUSION, MA.FENCE_POLYGON_EXCLUSION):
            raise FenceError(f"fence item {i}: action {act} is not a fence item")
        n = int(it.vertices)
        if n < 3:
            raise FenceError(f"fence item {i}: a polygon of {n} vertices (at least 3)")
        run = items[i:i + n]
        if len(run) < n or any(int(v.action) != act or int(v.vertices) != n for v in run):
            raise FenceError(f"fence items {i}..{i + n - 1}: not {n} vertices of one polygon")
        try:
            out.append(Polygon(tuple((v.x_w[0], v.x_w[1]) for v in run), act == MA.FENCE_POLYGON_INCLUSION,
                               it.group))
        except FenceError as exc:
            raise FenceError(f"fence polygon at item {i}: {exc}") from None
        i += n
    return tuple(out)


# --- the monitor ------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class FenceStatus:
    """MAVLink's FENCE_STATUS, but breach_time (the caller's clock: :attr:`FenceEvent.t_s`)."""

    breach_status: int  # 0 inside, 1 outside (breached)
    breach_count: int  # breaches since start (uint16: saturates at 65535)
    breach_type: FenceBreach  # the last breach's type (NONE before the first)
    breach: Breach  # the limits breached now


class FenceChange(enum.Enum):
    ENTERED = "entered"  # a breach started: fire the GF_ACTION once
    LEFT = "left"  # the vehicle is back inside


@dataclass(frozen=True)
class FenceEvent:
    """A transition of :class:`FenceMonitor`."""

    change: FenceChange
    t_s: float  # the update's time (the caller's clock)
    breach: Breach  # ENTERED: the limits breached; LEFT: those breached until now
    count: int  # breaches so far, this one included
    text: str


class FenceMonitor:
    """Watches (t_s, x_w, v_w) updates and says when a breach starts and ends, so the caller fires
    the GF_ACTION once per breach (PX4: commander's failsafe on ``geofence_breached``, set by
    ``GeofenceChecks::checkAndReport`` from navigator's ``geofence_result``).

    Checks nothing while GF_ACTION is none (PX4's ``geofence_breach_check`` returns); tests the
    stopping point braking at a_max_m_s2 when GF_PREDICT (the position if the velocity is not finite),
    else the position; skips an update whose position is not finite (PX4: no valid position, no check)."""

    def __init__(self, fence: Fence, a_max_m_s2: float, t_react_s: float = 0.0) -> None:
        stopping_point((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), a_max_m_s2)  # validates a_max
        self.a_max_m_s2 = float(a_max_m_s2)
        self.t_react_s = float(t_react_s)
        self.count = 0
        self.breached = Breach.NONE
        self._last_type = FenceBreach.NONE
        self.set_fence(fence)

    @property
    def fence(self) -> Fence:
        return self._fence

    def set_fence(self, fence: Fence) -> None:
        """Check against this fence from the next update on (the count and the state are kept: the
        next update ends or starts a breach as the new fence says)."""
        self._fence = fence
        self._live = fence.defined and fence.action != GeofenceAction.NONE

    def update(self, t_s: float, x_w: Point, v_w: Point) -> FenceEvent | None:
        """The transition this update makes, if any."""
        b = Breach.NONE
        if self._live:
            f = self._fence
            x, y, z = x_w[0], x_w[1], x_w[2]
            if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
                return None
            if f.predict and all(map(math.isfinite, v_w[:3])):
                x, y, z = stopping_point((x, y, z), v_w, self.a_max_m_s2, self.t_react_s)
            b = f._breach_xyz(x, y, z)
        if b:
            self._last_type = breach_type(b)
            if self.breached:
                self.breached = b
                return None
            self.breached = b
            self.count += 1
            why = "; ".join(self._fence._reasons(x, y, z, b))
            where = "predicted stop " if self._fence.predict else ""
            return FenceEvent(FenceChange.ENTERED, t_s, b, self.count, f"geofence breached ({where}{why})")
        if self.breached:
            was, self.breached = self.breached, Breach.NONE
            return FenceEvent(FenceChange.LEFT, t_s, was, self.count, "geofence: back inside")
        return None

    @property
    def status(self) -> FenceStatus:
        """FENCE_STATUS now."""
        return FenceStatus(1 if self.breached else 0, min(self.count, 0xFFFF), self._last_type, self.breached)
