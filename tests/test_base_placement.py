"""Base placement: few lane-friendly parts that cover the region from free floor; impossible regions say why."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from shapely.geometry import Polygon

from app.exceptions import UnreachableError
from app.robot.base_placement import ObstacleBox, plan_base_parts
from app.robot.ik import LampIk
from app.robot.kinematics import FetchKinematics

TABLE = np.array([[0.9, -0.6, 0.72], [1.5, -0.6, 0.72], [1.5, 0.6, 0.72], [0.9, 0.6, 0.72]])
TABLE_BOX = ObstacleBox(center_m=np.array([1.2, 0.0, 0.36]), size_m=np.array([0.6, 1.2, 0.72]))
DEMO = np.array([[0.47, -0.58, 0.72], [1.03, -0.58, 0.72], [1.03, 0.58, 0.72], [0.47, 0.58, 0.72]])
DEMO_BOX = ObstacleBox(center_m=np.array([0.75, 0.0, 0.36]), size_m=np.array([0.6, 1.2, 0.72]))


@pytest.fixture(scope="module")
def ik() -> LampIk:
    return LampIk(FetchKinematics())


def _grown_part_reachable(ik: LampIk, part, ext_m: float) -> float:
    """Fraction of a 2 cm grid over the part, grown by ext_m along its lanes, that the lamp reaches pointing down."""
    T_bw = np.linalg.inv(part.T_world_base)
    pb = part.polygon_world_m @ T_bw[:3, :3].T + T_bw[:3, 3]
    x0, x1, y0, y1 = pb[:, 0].min(), pb[:, 0].max(), pb[:, 1].min() - ext_m, pb[:, 1].max() + ext_m
    ok = []
    for x in np.linspace(x0, x1, int(np.ceil((x1 - x0) / 0.02)) + 1):
        ys = np.linspace(y0, y1, int(np.ceil((y1 - y0) / 0.02)) + 1)
        P = np.column_stack([np.full(ys.size, x), ys, np.full(ys.size, pb[0, 2] + 0.30)])
        ok.append(ik.solve_path(P, np.tile([0, 0, -1.0], (ys.size, 1))).success)
    return float(np.concatenate(ok).mean())


def test_demo_table_in_a_handful_of_strips(ik):
    """The demo table (1.16 × 0.56 m) splits into 2 rows of ≤ 3 rectangles, bases off the table facing it."""
    parts = plan_base_parts(DEMO, [0, 0, 1], 0.30, 0.16, ik=ik, obstacles=[DEMO_BOX], lane_extension_m=0.06)
    assert 4 <= len(parts) <= 6
    table = Polygon(DEMO_BOX.center_m[:2] + 0.5 * DEMO_BOX.size_m[:2] * np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]))
    sides = set()
    for p in parts:
        poly = Polygon(p.polygon_world_m[:, :2])
        assert poly.area == pytest.approx(poly.minimum_rotated_rectangle.area, rel=1e-6)  # a rectangle
        assert abs(p.lane_direction_world[1]) == pytest.approx(1.0)  # lanes along the table's long side (y)
        xy = p.T_world_base[:2, 3]
        assert shapely.Point(xy).distance(table) >= 0.30  # the base footprint is off the table
        sides.add(round(float(xy[0]), 2))
        to_centre = poly.centroid.x - xy[0]
        assert np.sign(p.T_world_base[0, 0]) == np.sign(to_centre)  # the base faces its part
    assert len(sides) == 2


def test_demo_parts_cover_with_overlapping_seams(ik):
    """The parts' union is the region, and every two touching parts overlap by the 3 cm seam."""
    parts = plan_base_parts(DEMO, [0, 0, 1], 0.30, 0.16, ik=ik, obstacles=[DEMO_BOX], lane_extension_m=0.06)
    polys = [Polygon(p.polygon_world_m[:, :2]) for p in parts]
    region = Polygon(DEMO[:, :2])
    assert shapely.union_all(polys).symmetric_difference(region).area < 1e-6
    for i in range(len(polys)):
        for j in range(i + 1, len(polys)):
            inter = polys[i].intersection(polys[j])
            if inter.area > 0:
                r = inter.minimum_rotated_rectangle
                c = shapely.get_coordinates(r)
                w = min(np.linalg.norm(c[1] - c[0]), np.linalg.norm(c[2] - c[1]))
                assert w == pytest.approx(0.03, abs=1e-6)


def test_demo_parts_reachable_with_lane_extension(ik):
    """Each part, grown by the lane extension at both lane ends, is reached by the lamp everywhere (2 cm grid)."""
    parts = plan_base_parts(DEMO, [0, 0, 1], 0.30, 0.16, ik=ik, obstacles=[DEMO_BOX], lane_extension_m=0.06)
    for p in parts[:3]:  # the far row mirrors the near one
        assert _grown_part_reachable(ik, p, 0.06) == 1.0


def test_check_part_failure_falls_back_then_reports(ik):
    """A verifier that rejects far bases pushes the layout elsewhere; one that rejects all names the reason."""

    def near_only(part):
        if part.T_world_base[0, 3] > 1.0:
            raise UnreachableError("test: far side refused")
        return "ok"

    with pytest.raises(UnreachableError, match="far side refused"):
        plan_base_parts(
            DEMO, [0, 0, 1], 0.30, 0.16, ik=ik, obstacles=[DEMO_BOX], lane_extension_m=0.06, check_part=near_only
        )
    small = np.array([[0.5, -0.3, 0.72], [0.7, -0.3, 0.72], [0.7, 0.3, 0.72], [0.5, 0.3, 0.72]])
    parts = plan_base_parts(
        small, [0, 0, 1], 0.30, 0.16, ik=ik, obstacles=[DEMO_BOX], lane_extension_m=0.06, check_part=near_only
    )
    assert all(p.verified == "ok" and p.T_world_base[0, 3] < 0.2 for p in parts)


def test_table_needs_several_parts_that_cover_it(ik):
    """With the conservative lane extension (footprint + run-up) a 1.2 × 0.6 m table still splits and is covered."""
    parts = plan_base_parts(TABLE, [0, 0, 1], 0.30, 0.16, ik=ik, obstacles=[TABLE_BOX], max_parts=16)
    assert len(parts) >= 2
    union = shapely.union_all([Polygon(p.polygon_world_m[:, :2]) for p in parts])
    assert union.buffer(1e-6).contains(Polygon(TABLE[:, :2]))
    for p in parts:
        x, y = p.T_world_base[0, 3], p.T_world_base[1, 3]
        assert not Polygon(TABLE[:, :2]).buffer(0.30).contains(shapely.Point(x, y))


def test_out_of_reach_height_raises(ik):
    """A surface at 1.8 m is out of reach from everywhere: UnreachableError says so."""
    high = TABLE.copy()
    high[:, 2] = 1.8
    with pytest.raises(UnreachableError, match="cannot reach"):
        plan_base_parts(high, [0, 0, 1], 0.30, 0.16, ik=ik)


def test_too_deep_region_raises(ik):
    """A 2 m deep floor-level-free region is out of reach from both sides: the error names the depth."""
    deep = np.array([[0.5, -0.6, 0.72], [2.5, -0.6, 0.72], [2.5, 0.6, 0.72], [0.5, 0.6, 0.72]])
    with pytest.raises(UnreachableError, match="out of reach"):
        plan_base_parts(deep, [0, 0, 1], 0.30, 0.16, ik=ik, lane_extension_m=0.06)


def test_no_free_floor_raises(ik):
    """With the floor blocked everywhere, the error names the missing free floor."""
    with pytest.raises(UnreachableError, match="no free floor"):
        plan_base_parts(TABLE, [0, 0, 1], 0.30, 0.16, ik=ik, floor_free=lambda x, y: False)
