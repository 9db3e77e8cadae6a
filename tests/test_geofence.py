"""The geofence core (autopilot/geofence.py): shapes, PX4's limits, the box, prediction, the monitor."""

from __future__ import annotations

import math
import timeit

import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from autopilot.geofence import (
    BOX_PARAMS,
    PARAM_NAMES,
    Box,
    Breach,
    Circle,
    Fence,
    FenceBreach,
    FenceChange,
    FenceError,
    FenceMonitor,
    GeofenceAction,
    Polygon,
    breach_type,
    stopping_point,
)
from autopilot.params import BY_NAME, ParameterError, ParamStore

SQUARE = ((0.0, 0.0), (10.0, 0.0), (10.0, 10.0), (0.0, 10.0))
# a U, open to the north: the notch is 4 < x < 6, 4 < y <= 10
U_SHAPE = ((0.0, 0.0), (10.0, 0.0), (10.0, 10.0), (6.0, 10.0), (6.0, 4.0), (4.0, 4.0), (4.0, 10.0), (0.0, 10.0))


def incl(vertices, group=0) -> Polygon:
    return Polygon(tuple(vertices), True, group)


def excl(vertices) -> Polygon:
    return Polygon(tuple(vertices), False)


def square(x0, y0, side) -> tuple[tuple[float, float], ...]:
    return ((x0, y0), (x0 + side, y0), (x0 + side, y0 + side), (x0, y0 + side))


# --- polygons and circles ---------------------------------------------------------------------------------

def test_a_convex_polygon_contains_its_inside_and_its_edges_not_its_outside():
    p = incl(SQUARE)
    for x, y in [(5, 5), (0.1, 9.9), (9.99, 0.01)]:
        assert p.contains_xy(x, y), (x, y)
    for x, y in [(-0.1, 5), (10.1, 5), (5, -0.1), (5, 10.1), (11, 11), (-1, -1)]:
        assert not p.contains_xy(x, y), (x, y)
    # the boundary counts inside: every edge and every vertex
    for x, y in [(0, 5), (10, 5), (5, 0), (5, 10), *SQUARE]:
        assert p.contains_xy(x, y), (x, y)


def test_a_concave_polygon_excludes_its_notch_also_where_the_ray_passes_through_vertices():
    p = incl(U_SHAPE)
    for x, y in [(2, 8), (8, 8), (5, 2), (5, 4), (4, 7), (6, 7), (2, 4), (8, 4)]:  # arms, base, notch edges
        assert p.contains_xy(x, y), (x, y)
    # in the notch, and left of it at the heights of its vertices (the +x ray meets vertices there)
    for x, y in [(5, 8), (5, 4.0001), (5, 10), (-1, 4), (-1, 10), (-1, 0), (11, 4)]:
        assert not p.contains_xy(x, y), (x, y)


def test_the_polygon_test_runs_on_a_fence_and_numpy_positions_work():
    f = Fence((incl(U_SHAPE),))
    assert f.breach((2.0, 8.0, 1.0)) == Breach.NONE
    assert f.breach(np.array([5.0, 8.0, 1.0])) == Breach.INCLUSION
    assert Fence((excl(U_SHAPE),)).breach(np.array([2.0, 8.0, 1.0])) == Breach.EXCLUSION
    assert Fence((excl(U_SHAPE),)).breach((5.0, 8.0, 1.0)) == Breach.NONE


def test_circles_inclusion_and_exclusion_with_the_circle_itself_inside():
    c = Circle((3.0, -2.0), 5.0, True)
    assert c.contains_xy(3, -2) and c.contains_xy(7.9, -2) and c.contains_xy(3, 3)  # (3, 3) on it
    assert not c.contains_xy(8.1, -2) and not c.contains_xy(7, 1.1)
    assert Fence((c,)).breach((6.0, 1.0, 0.0)) == Breach.NONE  # 4.24 m from the centre
    assert Fence((c,)).breach((7.0, 1.5, 0.0)) == Breach.INCLUSION  # 5.32 m
    ex = Circle((3.0, -2.0), 5.0, False)
    assert Fence((ex,)).breach((6.0, 1.0, 0.0)) == Breach.EXCLUSION
    assert Fence((ex,)).breach((7.0, 1.5, 0.0)) == Breach.NONE
    assert c.signed_distance_xy(3, 1) == pytest.approx(2.0) and c.signed_distance_xy(3, 6) == pytest.approx(-3.0)


def test_an_exclusion_inside_an_inclusion_is_a_hole():
    f = Fence((incl(square(-10, -10, 20)), excl(square(2, 2, 3)), Circle((-5.0, -5.0), 1.0, False)))
    assert f.breach((0.0, 0.0, 1.0)) == Breach.NONE
    assert f.breach((3.0, 3.0, 1.0)) == Breach.EXCLUSION
    assert f.breach((-5.0, -5.5, 1.0)) == Breach.EXCLUSION
    assert f.breach((12.0, 0.0, 1.0)) == Breach.INCLUSION
    assert f.breach((6.0, 0.0, 1.0)) == Breach.NONE


def test_several_inclusion_areas_intersect_as_in_px4_and_inclusion_groups_unite():
    """PX4's isInsidePolygonOrCircle ANDs every area; MAVLink: inside all the areas of a group, inside
    at least one group (PX4 puts every area in one group)."""
    a, b = square(0, 0, 10), square(5, 0, 10)  # overlap 5 <= x <= 10
    same = Fence((incl(a), incl(b)))
    assert same.breach((7.0, 5.0, 0.0)) == Breach.NONE
    assert same.breach((2.0, 5.0, 0.0)) == Breach.INCLUSION  # in a only
    assert same.breach((13.0, 5.0, 0.0)) == Breach.INCLUSION  # in b only
    groups = Fence((incl(a, 0), incl(b, 1)))
    for x in (2.0, 7.0, 13.0):
        assert groups.breach((x, 5.0, 0.0)) == Breach.NONE, x
    assert groups.breach((16.0, 5.0, 0.0)) == Breach.INCLUSION
    # a circle joins its group's intersection
    g = Fence((incl(a, 0), Circle((2.0, 5.0), 1.0, True, 0), incl(b, 1)))
    assert g.breach((2.0, 5.5, 0.0)) == Breach.NONE and g.breach((4.0, 5.0, 0.0)) == Breach.INCLUSION
    assert g.breach((14.0, 5.0, 0.0)) == Breach.NONE


# --- PX4's max distances and the box ------------------------------------------------------------------------

def test_the_max_distances_from_home():
    f = Fence(max_hor_dist_m=10.0, max_ver_dist_m=5.0)
    assert f.breach((6.0, 7.9, 4.9)) == Breach.NONE  # 9.996 m
    assert f.breach((10.0, 0.0, 5.0)) == Breach.NONE  # on both limits: allowed
    assert f.breach((6.0, 8.1, 0.0)) == Breach.HOR_DIST
    assert f.breach((0.0, 0.0, 5.1)) == Breach.VER_DIST
    assert f.breach((0.0, 0.0, -50.0)) == Breach.NONE  # below home: not a vertical limit
    assert f.breach((20.0, 0.0, 6.0)) == Breach.HOR_DIST | Breach.VER_DIST
    off = Fence(max_hor_dist_m=0.0, max_ver_dist_m=0.0)
    assert not off.defined and off.breach((1e6, 1e6, 1e6)) == Breach.NONE
    moved = Fence(max_hor_dist_m=10.0, max_ver_dist_m=5.0, home_w=(100.0, 0.0, 2.0))
    assert moved.breach((108.0, 0.0, 6.5)) == Breach.NONE
    assert moved.breach((0.0, 0.0, 2.0)) == Breach.HOR_DIST and moved.breach((100.0, 0.0, 7.1)) == Breach.VER_DIST


def test_the_box_has_walls_a_floor_and_a_ceiling_relative_to_home():
    f = Fence(box=Box(-2.0, 3.0, -1.0, 1.0, -0.5, 2.5))
    assert f.breach((0.0, 0.0, 1.0)) == Breach.NONE
    assert f.breach((3.0, 1.0, 2.5)) == Breach.NONE and f.breach((-2.0, -1.0, -0.5)) == Breach.NONE  # faces
    assert f.breach((3.1, 0.0, 1.0)) == Breach.BOX_WALL
    assert f.breach((0.0, -1.1, 1.0)) == Breach.BOX_WALL
    assert f.breach((0.0, 0.0, -0.6)) == Breach.BOX_FLOOR
    assert f.breach((0.0, 0.0, 2.6)) == Breach.BOX_CEILING
    assert f.breach((5.0, 0.0, 3.0)) == Breach.BOX_WALL | Breach.BOX_CEILING
    assert f.breach((5.0, 0.0, 3.0)) & Breach.BOX and not f.breach((0.0, 0.0, 1.0)) & Breach.BOX
    moved = Fence(box=Box(-2.0, 3.0, -1.0, 1.0, -0.5, 2.5), home_w=(10.0, 20.0, 1.0))
    assert moved.breach((12.9, 20.5, 3.4)) == Breach.NONE and moved.breach((0.0, 0.0, 1.0)) == Breach.BOX_WALL


def test_the_box_walls_agree_with_the_same_rectangle_as_a_polygon():
    box = Fence(box=Box(-2.0, 3.0, -1.0, 1.0, -100.0, 100.0))
    poly = Fence((incl(((-2.0, -1.0), (3.0, -1.0), (3.0, 1.0), (-2.0, 1.0))),))
    rng = np.random.default_rng(1)
    for x, y in rng.uniform(-4.0, 5.0, (500, 2)).tolist() + [(3.0, 0.0), (-2.0, 1.0), (0.0, -1.0)]:
        assert bool(box.breach((x, y, 0.0))) == bool(poly.breach((x, y, 0.0))), (x, y)


# --- prediction ---------------------------------------------------------------------------------------------

def test_a_vehicle_braking_toward_a_wall_breaches_predicted_but_not_now():
    """1 m/s toward a wall 0.2 m away, braking at 1 m/s^2: it stops 0.5 m on, 0.3 m past the wall."""
    wall = incl(((-5.0, -5.0), (0.2, -5.0), (0.2, 5.0), (-5.0, 5.0)))
    for f in (Fence(box=Box(-5.0, 0.2, -5.0, 5.0, -1.0, 3.0)), Fence((wall,))):
        x, v = (0.0, 0.0, 1.0), (1.0, 0.0, 0.0)
        assert f.breach(x) == Breach.NONE
        assert f.predicted_breach(x, v, 1.0) in (Breach.BOX_WALL, Breach.INCLUSION)
        assert f.predicted_breach(x, (-1.0, 0.0, 0.0), 1.0) == Breach.NONE  # moving away
        assert f.predicted_breach(x, (0.5, 0.0, 0.0), 1.0) == Breach.NONE  # stops 0.125 m on
        assert f.predicted_breach(x, (0.5, 0.0, 0.0), 1.0, t_react_s=0.2) != Breach.NONE  # + 0.1 m reacting
        assert f.predicted_breach(x, (1.0, 0.0, 0.0), 4.0) == Breach.NONE  # harder braking: 0.125 m


def test_the_stopping_point_is_along_the_horizontal_velocity_and_vertical_apart():
    sx, sy, sz = stopping_point((1.0, 2.0, 3.0), (3.0, 4.0, -2.0), 2.5)
    assert (sx, sy) == pytest.approx((1.0 + 3.0 * 5.0 / 5.0, 2.0 + 4.0 * 5.0 / 5.0))  # 25 / 5 = 5 m along (0.6, 0.8)
    assert sz == pytest.approx(3.0 - 4.0 / 5.0)
    assert stopping_point((1.0, 2.0, 3.0), (0.0, 0.0, 0.0), 1.0) == (1.0, 2.0, 3.0)
    ceiling = Fence(max_ver_dist_m=2.0)
    assert ceiling.predicted_breach((0.0, 0.0, 1.5), (0.0, 0.0, 1.2), 1.0) == Breach.VER_DIST  # stops at 2.22
    assert ceiling.predicted_breach((0.0, 0.0, 1.5), (0.0, 0.0, 0.9), 1.0) == Breach.NONE  # at 1.905
    for bad in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(ValueError, match="a_max_m_s2"):
            stopping_point((0.0, 0.0, 0.0), (1.0, 0.0, 0.0), bad)


# --- the monitor and FENCE_STATUS ---------------------------------------------------------------------------

def test_the_monitor_fires_once_per_breach_and_counts():
    m = FenceMonitor(Fence(max_hor_dist_m=10.0), a_max_m_s2=2.0)
    still = (0.0, 0.0, 0.0)
    assert m.update(0.0, (5.0, 0.0, 1.0), still) is None
    assert m.status.breach_status == 0 and m.status.breach_count == 0 and m.status.breach_type == FenceBreach.NONE
    e = m.update(0.1, (10.5, 0.0, 1.0), still)
    assert e is not None and e.change == FenceChange.ENTERED and e.count == 1 and e.t_s == 0.1
    assert e.breach == Breach.HOR_DIST and "10.5 m from home, GF_MAX_HOR_DIST 10" in e.text
    for k in range(20):  # still outside: nothing more
        assert m.update(0.2 + k, (11.0 + k, 0.0, 1.0), still) is None
    assert m.status.breach_status == 1 and m.status.breach_count == 1 and m.status.breach_type == FenceBreach.BOUNDARY
    left = m.update(30.0, (9.0, 0.0, 1.0), still)
    assert left is not None and left.change == FenceChange.LEFT and left.count == 1 and left.breach == Breach.HOR_DIST
    assert m.update(30.1, (9.0, 0.0, 1.0), still) is None
    assert m.status.breach_status == 0 and m.status.breach_type == FenceBreach.BOUNDARY  # the last breach's type
    again = m.update(31.0, (0.0, -12.0, 1.0), still)
    assert again is not None and again.change == FenceChange.ENTERED and again.count == 2
    assert m.status.breach_count == 2


def test_the_monitor_ignores_a_fence_whose_action_is_none_and_a_position_that_is_not_finite():
    m = FenceMonitor(Fence(max_hor_dist_m=1.0, action=GeofenceAction.NONE), 2.0)
    assert m.update(0.0, (5.0, 0.0, 0.0), (0.0, 0.0, 0.0)) is None and m.status.breach_status == 0
    m.set_fence(Fence(max_hor_dist_m=1.0, action=GeofenceAction.WARNING))
    assert m.update(0.1, (math.nan, 0.0, 0.0), (0.0, 0.0, 0.0)) is None  # no position: no check
    e = m.update(0.2, (5.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert e is not None and e.change == FenceChange.ENTERED
    assert m.update(0.3, (math.nan, 0.0, 0.0), (0.0, 0.0, 0.0)) is None and m.status.breach_status == 1
    m.set_fence(Fence(max_hor_dist_m=10.0, action=GeofenceAction.WARNING))  # a new fence: judged at the next update
    e = m.update(0.4, (5.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert e is not None and e.change == FenceChange.LEFT and m.status.breach_count == 1


def test_the_monitor_breaches_at_the_stopping_point_with_gf_predict():
    box = Box(-5.0, 0.2, -5.0, 5.0, -1.0, 3.0)
    x, v = (0.0, 0.0, 1.0), (1.0, 0.0, 0.0)
    assert FenceMonitor(Fence(box=box, predict=False), 1.0).update(0.0, x, v) is None
    e = FenceMonitor(Fence(box=box, predict=True), 1.0).update(0.0, x, v)
    assert e is not None and e.breach == Breach.BOX_WALL and "predicted" in e.text


def test_the_breach_types_are_mavlinks_fence_breach():
    assert breach_type(Breach.NONE) == FenceBreach.NONE == 0
    assert breach_type(Breach.BOX_FLOOR) == FenceBreach.MINALT == 1
    assert breach_type(Breach.VER_DIST) == breach_type(Breach.BOX_CEILING) == FenceBreach.MAXALT == 2
    for b in (Breach.HOR_DIST, Breach.INCLUSION, Breach.EXCLUSION, Breach.BOX_WALL):
        assert breach_type(b) == FenceBreach.BOUNDARY == 3
    assert breach_type(Breach.VER_DIST | Breach.INCLUSION) == FenceBreach.BOUNDARY
    assert breach_type(Breach.BOX_CEILING | Breach.BOX_FLOOR) == FenceBreach.MAXALT


# --- targets, distances, uploads ---------------------------------------------------------------------------

def test_a_target_is_refused_with_the_limit_and_the_distance():
    f = Fence(max_hor_dist_m=10.0, max_ver_dist_m=5.0)
    assert f.target_ok((3.0, 4.0, 4.0)) == ""
    assert f.target_ok((12.3, 0.0, 1.0)) == "beyond the geofence: 12.3 m from home, GF_MAX_HOR_DIST 10"
    assert f.target_ok((0.0, 0.0, 7.25)) == "above the geofence: 7.2 m above home, GF_MAX_VER_DIST 5"
    both = f.target_ok((0.0, 20.0, 6.0))
    assert "GF_MAX_HOR_DIST" in both and "GF_MAX_VER_DIST" in both
    assert f.target_ok((math.nan, 0.0, 100.0)) == ""  # not checked (PX4's geofence_allows_position)
    b = Fence(box=Box(-2.0, 3.0, -1.0, 1.0, -0.5, 2.5))
    assert b.target_ok((4.0, 0.0, 1.0)) == "outside the box fence: x 4.0 m, GF_BOX_X_MAX 3"
    assert b.target_ok((0.0, 0.0, -0.75)) == "below the box fence: z -0.8 m, GF_BOX_Z_MIN -0.5"
    assert b.target_ok((0.0, 0.0, 3.0)) == "above the box fence: z 3.0 m, GF_BOX_Z_MAX 2.5"
    a = Fence((incl(SQUARE), excl(square(4, 4, 2))))
    assert a.target_ok((13.0, 5.0, 0.0)) == "outside the geofence: 3.0 m outside its inclusion areas"
    assert a.target_ok((5.0, 4.5, 0.0)) == "inside geofence exclusion area 1 (polygon): 0.5 m from its edge"


def test_targets_are_refused_only_when_the_action_acts():
    for action, refuses in [(0, False), (1, False), (2, True), (3, True), (5, True)]:
        assert Fence(max_hor_dist_m=5.0, action=GeofenceAction(action)).refuses_targets == refuses, action
    assert not Fence(action=GeofenceAction.HOLD).refuses_targets  # nothing defined


def test_the_signed_distance_to_the_boundary():
    assert Fence().distance_to_boundary((1.0, 2.0, 3.0)) == math.inf
    sq = Fence((incl(SQUARE),))
    assert sq.distance_to_boundary((5.0, 5.0, 0.0)) == pytest.approx(5.0)
    assert sq.distance_to_boundary((1.0, 7.0, 0.0)) == pytest.approx(1.0)
    assert sq.distance_to_boundary((13.0, 14.0, 0.0)) == pytest.approx(-5.0)
    assert sq.distance_to_boundary((10.0, 3.0, 0.0)) == pytest.approx(0.0)
    assert Fence(max_hor_dist_m=10.0).distance_to_boundary((3.0, 4.0, 0.0)) == pytest.approx(5.0)
    holed = Fence((incl(SQUARE), excl(square(4, 4, 2))))
    assert holed.distance_to_boundary((5.0, 3.0, 0.0)) == pytest.approx(1.0)
    assert holed.distance_to_boundary((5.0, 4.5, 0.0)) == pytest.approx(-0.5)
    box = Fence(box=Box(-2.0, 3.0, -1.0, 1.0, -0.5, 2.5))
    assert box.distance_to_boundary((0.0, 0.5, 9.0)) == pytest.approx(0.5)  # horizontal only
    assert box.distance_to_boundary((6.0, 5.0, 0.0)) == pytest.approx(-5.0)


def test_an_upload_that_leaves_home_or_the_vehicle_outside_is_refused():
    assert Fence((incl(square(-5, -5, 10)),)).upload_refusal() == ""
    assert Fence((incl(square(1, 1, 10)),)).upload_refusal() == "geofence inclusion area 0 does not contain home"
    assert Fence((incl(square(-5, -5, 10)), Circle((0.0, 0.0), 1.0, False))).upload_refusal() == \
        "geofence exclusion area 1 contains home"
    f = Fence((incl(square(-5, -5, 10)),))
    assert f.upload_refusal((4.0, 4.0, 2.0)) == ""
    assert f.upload_refusal((6.0, 0.0, 2.0)) == "geofence inclusion area 0 does not contain the vehicle's position"
    groups = Fence((incl(square(1, 1, 5), 0), incl(square(-9, -9, 5), 1)))
    assert groups.upload_refusal() == "no geofence inclusion group contains home"
    assert Fence((incl(square(1, 1, 5), 0), incl(square(-2, -2, 4), 1))).upload_refusal() == ""


# --- refusals ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize(("make", "why"), [
    (lambda: Polygon(((0, 0), (1, 0)), True), "at least 3 vertices, got 2"),
    (lambda: Polygon((), True), "at least 3 vertices, got 0"),
    (lambda: Polygon(((0, 0), (1, math.nan), (0, 1)), True), "vertex 1 (1, nan) is not finite"),
    (lambda: Polygon(((0, 0), (1, math.inf), (0, 1)), True), "vertex 1 (1, inf) is not finite"),
    (lambda: Polygon(((0, 0), (1,), (0, 1)), True), "vertex 1: expected an (x, y) pair"),
    (lambda: Polygon(((0, 0), ("a", 1), (0, 1)), True), "vertex 1: expected an (x, y) pair"),
    (lambda: Polygon(5, True), "expected a sequence of (x, y) pairs"),
    (lambda: Polygon(((0, 0), (1, 1), (2, 2)), True), "no area"),
    (lambda: Polygon(((0, 0), (1, 0), (1, 0), (0, 1)), True), "vertices 1 and 2 coincide"),
    (lambda: Polygon(((0, 0), (1, 0), (1, 1e-10), (0, 1)), True), "vertices 1 and 2 coincide"),
    (lambda: Polygon(((0, 0), (1, 0), (0, 1), (0, 0)), True), "do not repeat the first vertex"),
    (lambda: Polygon(((0, 0), (2, 2), (2, 0), (0, 2)), True), "edges 0 and 2 cross"),  # a bow tie
    (lambda: Polygon(((0, 0), (4, 0), (4, 4), (2, 0), (0, 4)), True), "cross"),  # a vertex on an edge
    (lambda: Polygon(((0, 0), (4, 0), (2, 0), (2, 3)), True), "overlap"),  # doubles back along an edge
    (lambda: Polygon(SQUARE, True, -1), "inclusion group -1"),
    (lambda: Circle((0.0, 0.0), 0.0, True), "radius 0 m: must be finite and > 0"),
    (lambda: Circle((0.0, 0.0), -3.0, True), "radius -3 m"),
    (lambda: Circle((0.0, 0.0), math.nan, True), "radius nan m"),
    (lambda: Circle((math.nan, 0.0), 1.0, True), "circle centre (nan, 0) is not finite"),
    (lambda: Box(1.0, 1.0, -1.0, 1.0, 0.0, 2.0), "GF_BOX_X_MIN 1 must be below GF_BOX_X_MAX 1"),
    (lambda: Box(-1.0, 1.0, -1.0, 1.0, 3.0, 2.0), "GF_BOX_Z_MIN 3 must be below GF_BOX_Z_MAX 2"),
    (lambda: Box(-1.0, 1.0, -1.0, math.inf, 0.0, 2.0), "GF_BOX_Y_MAX inf is not finite"),
    (lambda: Fence(action=GeofenceAction.TERMINATE), "GF_ACTION 4 (terminate) is refused on this vehicle"),
    (lambda: Fence(action=9), "GF_ACTION 9"),
    (lambda: Fence(max_hor_dist_m=-1.0), "GF_MAX_HOR_DIST -1.0: must be finite and >= 0"),
    (lambda: Fence(max_ver_dist_m=math.nan), "GF_MAX_VER_DIST nan"),
    (lambda: Fence(areas=((0, 0),)), "area 0: expected a Polygon or a Circle"),
])
def test_bad_shapes_and_settings_are_refused_with_the_reason(make, why):
    with pytest.raises(FenceError) as e:
        make()
    assert why in str(e.value), str(e.value)
    assert isinstance(e.value, ValueError)


def test_a_valid_polygon_is_kept_as_floats_and_compares_by_its_vertices():
    p = Polygon([[0, 0], [1, 0], [0, 1]], 1)  # lists and ints are accepted
    assert p.vertices_xy == ((0.0, 0.0), (1.0, 0.0), (0.0, 1.0)) and p.inclusion is True
    assert p == Polygon(((0.0, 0.0), (1.0, 0.0), (0.0, 1.0)), True) and hash(p) == hash(Polygon(p.vertices_xy, True))
    Polygon(U_SHAPE, False)  # concave is fine


# --- the parameters ---------------------------------------------------------------------------------------

def test_the_parameters_are_pxs_and_build_the_fence():
    assert all(n in BY_NAME and len(n) <= 16 for n in PARAM_NAMES)
    s = BY_NAME["GF_ACTION"]
    assert s.default == 2 and (s.lo, s.hi) == (0, 5) and s.choices == frozenset({0, 1, 2, 3, 5})
    assert [BY_NAME[n].default for n in ("GF_MAX_HOR_DIST", "GF_MAX_VER_DIST", "GF_BOX_EN")] == [0] * 3
    assert BY_NAME["GF_PREDICT"].default == 1  # ours: the reference's brake is known (PX4's last default: 0)
    p = ParamStore(None)
    f = Fence.from_params(p)
    assert f == Fence(predict=True) and f.action == GeofenceAction.HOLD and not f.defined and f.box is None
    with pytest.raises(ParameterError, match="GF_ACTION: 4 is not one of 0, 1, 2, 3, 5 on this vehicle"):
        p.set("GF_ACTION", 4)
    p.set("GF_BOX_EN", 1)
    p.set("GF_MAX_HOR_DIST", 30.0)
    p.set("GF_PREDICT", 1)
    p.set("GF_ACTION", 3)
    f = Fence.from_params(p, [incl(square(-20, -20, 40))], home_w=(1.0, 2.0, 0.5))
    assert f.box == Box(*(BY_NAME[n].default for n in BOX_PARAMS))
    assert (f.max_hor_dist_m, f.predict, f.action, f.home_w) == (30.0, True, GeofenceAction.RETURN, (1.0, 2.0, 0.5))
    assert len(f.areas) == 1 and f.defined
    assert f.breach((1.0, 2.0, 0.5 + BY_NAME["GF_BOX_Z_MAX"].default + 0.1)) == Breach.BOX_CEILING
    why = "GF_BOX_X_MIN: 6 refused: GF_BOX_X_MIN 6 must be below GF_BOX_X_MAX 5; it stays -5"
    with pytest.raises(ParameterError, match=why):
        p.set("GF_BOX_X_MIN", 6.0)  # the parameters refuse a box the fence could not build
    assert p["GF_BOX_X_MIN"] == -5.0


def test_the_default_box_holds_a_vehicle_resting_or_hovering_at_home():
    p = ParamStore(None)
    p.set("GF_BOX_EN", 1)
    f = Fence.from_params(p)
    for z in (0.0, 0.2, p["TKO_HEIGHT"]):
        assert f.breach((0.0, 0.0, z)) == Breach.NONE, z


# --- the cost (1 kHz, 30 vehicles in one process) ------------------------------------------------------------

def _us_per_call(fn, n=2000) -> float:
    return min(timeit.repeat(fn, number=n, repeat=7)) / n * 1e6


def test_a_fence_costs_little_per_call():
    """Generous bounds (the best of 7 runs, so load does not fail it): ~0.15 us with nothing defined
    and ~1.5 us with a 10-vertex polygon where these were measured; numpy per call would be ~10x."""
    nothing = Fence()
    ring = Fence((incl([(10 * math.cos(2 * math.pi * k / 10), 10 * math.sin(2 * math.pi * k / 10))
                        for k in range(10)]),))
    x = (1.0, 2.0, 1.0)
    assert _us_per_call(lambda: nothing.breach(x)) < 1.0
    assert _us_per_call(lambda: ring.breach(x)) < 10.0
    m = FenceMonitor(nothing, 2.0)
    assert _us_per_call(lambda: m.update(0.0, x, x)) < 1.0


# --- properties ---------------------------------------------------------------------------------------------

def _hull(points):
    """Andrew's monotone chain, strictly convex (collinear points dropped), counter-clockwise."""
    pts = sorted(set(points))
    if len(pts) < 3:
        return pts

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower, upper = [], []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    for p in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    return lower[:-1] + upper[:-1]


def _area(v) -> float:
    return 0.5 * abs(sum(v[i][0] * v[(i + 1) % len(v)][1] - v[(i + 1) % len(v)][0] * v[i][1] for i in range(len(v))))


coord = st.floats(-50.0, 50.0, allow_nan=False, allow_infinity=False)


@st.composite
def convex_polygons(draw):
    pts = draw(st.lists(st.tuples(coord, coord), min_size=3, max_size=12))
    hull = _hull(pts)
    assume(len(hull) >= 3 and _area(hull) > 1.0)
    assume(all(math.dist(hull[i - 1], hull[i]) > 1e-6 for i in range(len(hull))))  # no vertices nearly coincide
    return tuple(hull)


@st.composite
def star_polygons(draw):
    """Simple, usually concave: vertices at increasing angles (gaps < pi) around a centre."""
    n = draw(st.integers(3, 12))
    cx, cy = draw(coord), draw(coord)
    jitter = draw(st.lists(st.floats(0.0, 0.4), min_size=n, max_size=n))
    radii = draw(st.lists(st.floats(0.5, 20.0), min_size=n, max_size=n))
    return tuple((cx + r * math.cos(2 * math.pi * (k + j) / n), cy + r * math.sin(2 * math.pi * (k + j) / n))
                 for k, (j, r) in enumerate(zip(jitter, radii, strict=True)))


@given(convex_polygons(), st.data(), st.floats(0.0, 0.9))
def test_points_well_inside_a_random_convex_polygon_are_inside(vertices, data, shrink):
    w = data.draw(st.lists(st.floats(0.0, 1.0), min_size=len(vertices), max_size=len(vertices)))
    assume(sum(w) > 1e-3)
    q = (sum(wi * v[0] for wi, v in zip(w, vertices, strict=True)) / sum(w),
         sum(wi * v[1] for wi, v in zip(w, vertices, strict=True)) / sum(w))
    c = (sum(v[0] for v in vertices) / len(vertices), sum(v[1] for v in vertices) / len(vertices))
    p = (c[0] + shrink * (q[0] - c[0]), c[1] + shrink * (q[1] - c[1]))
    assert incl(vertices).contains_xy(*p)
    assert Fence((incl(vertices),)).breach((*p, 0.0)) == Breach.NONE
    assert Fence((excl(vertices),)).breach((*p, 0.0)) == Breach.EXCLUSION
    assert Fence((incl(vertices),)).distance_to_boundary((*p, 0.0)) >= 0.0


@given(st.one_of(convex_polygons(), star_polygons()), st.floats(0.0, 2 * math.pi), st.floats(1.0, 1e4))
def test_points_far_outside_the_bounding_box_are_outside(vertices, angle, far):
    xs, ys = [v[0] for v in vertices], [v[1] for v in vertices]
    # from the box's centre, out past its corner radius by `far`
    cx, cy = (min(xs) + max(xs)) / 2, (min(ys) + max(ys)) / 2
    r = math.hypot(max(xs) - min(xs), max(ys) - min(ys)) / 2 + far
    p = (cx + r * math.cos(angle), cy + r * math.sin(angle))
    assert not incl(vertices).contains_xy(*p)
    assert Fence((incl(vertices),)).breach((*p, 0.0)) == Breach.INCLUSION
    assert Fence((excl(vertices),)).breach((*p, 0.0)) == Breach.NONE
    assert Fence((incl(vertices),)).distance_to_boundary((*p, 0.0)) <= -far + 1e-9


@given(st.one_of(convex_polygons(), star_polygons()), st.integers(0, 11), st.data())
def test_the_polygon_test_does_not_depend_on_the_vertex_order_or_the_first_vertex(vertices, k, data):
    k %= len(vertices)
    forms = [vertices, vertices[::-1], vertices[k:] + vertices[:k], (vertices[k:] + vertices[:k])[::-1]]
    polys = [incl(v) for v in forms]
    xs, ys = [v[0] for v in vertices], [v[1] for v in vertices]
    pts = data.draw(st.lists(st.tuples(st.floats(min(xs) - 1, max(xs) + 1), st.floats(min(ys) - 1, max(ys) + 1)),
                             min_size=1, max_size=20))
    # and the vertices, the edges' midpoints and points level with the vertices (the ray's hard cases)
    n = len(vertices)
    pts += list(vertices) + [((vertices[i][0] + vertices[(i + 1) % n][0]) / 2,
                              (vertices[i][1] + vertices[(i + 1) % n][1]) / 2) for i in range(n)]
    pts += [(min(xs) - 1.0, v[1]) for v in vertices] + [((min(xs) + max(xs)) / 2, v[1]) for v in vertices]
    for x, y in pts:
        answers = {p.contains_xy(x, y) for p in polys}
        assert len(answers) == 1, (x, y)
        d = {round(p.signed_distance_xy(x, y), 9) for p in polys}
        assert len(d) == 1, (x, y, d)


def _segment_distance(p, a, b) -> float:
    ax, ay, bx, by = a[0], a[1], b[0], b[1]
    dx, dy = bx - ax, by - ay
    t = min(max(((p[0] - ax) * dx + (p[1] - ay) * dy) / (dx * dx + dy * dy), 0.0), 1.0)
    return math.hypot(p[0] - ax - t * dx, p[1] - ay - t * dy)


@given(st.one_of(convex_polygons(), star_polygons()), st.data())
def test_the_polygon_test_agrees_with_the_winding_number(vertices, data):
    """An independent test: the angle the boundary turns around the point (2 pi inside, 0 outside)."""
    xs, ys = [v[0] for v in vertices], [v[1] for v in vertices]
    p = data.draw(st.tuples(st.floats(min(xs) - 2, max(xs) + 2), st.floats(min(ys) - 2, max(ys) + 2)))
    n = len(vertices)
    near = min(_segment_distance(p, vertices[i], vertices[(i + 1) % n]) for i in range(n))
    assume(near > 1e-6)
    turn = 0.0
    for i in range(n):
        a1 = math.atan2(vertices[i][1] - p[1], vertices[i][0] - p[0])
        a2 = math.atan2(vertices[(i + 1) % n][1] - p[1], vertices[(i + 1) % n][0] - p[0])
        turn += (a2 - a1 + math.pi) % (2 * math.pi) - math.pi
    poly = incl(vertices)
    assert poly.contains_xy(*p) == (abs(turn) > math.pi), (p, turn)
    sd = poly.signed_distance_xy(*p)
    assert abs(abs(sd) - near) < 1e-9 and (sd > 0) == poly.contains_xy(*p)
