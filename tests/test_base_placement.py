"""Base placement: the parts cover the region from free floor, and impossible regions say why."""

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
TABLE_BOX = ObstacleBox(center_m=[1.2, 0.0, 0.36], size_m=[0.6, 1.2, 0.72])


@pytest.fixture(scope="module")
def ik() -> LampIk:
    return LampIk(FetchKinematics())


def test_demo_table_needs_several_parts_that_cover_it(ik):
    """The 1.2 × 0.6 m table is split into ≥ 2 parts; together they cover it; every base stands off the table."""
    parts = plan_base_parts(TABLE, [0, 0, 1], 0.30, 0.16, ik=ik, obstacles=[TABLE_BOX])
    assert len(parts) >= 2
    union = shapely.union_all([Polygon(p.polygon_world_m[:, :2]) for p in parts])
    assert union.buffer(0.02).contains(Polygon(TABLE[:, :2]).buffer(-0.02))
    for p in parts:
        x, y = p.T_world_base[0, 3], p.T_world_base[1, 3]
        assert not Polygon(TABLE[:, :2]).buffer(0.30).contains(shapely.Point(x, y))
        # The part vertices are reachable with the lamp 0.30 m above, pointing down (up to the grid resolution).
        T_bw = np.linalg.inv(p.T_world_base)
        pts = p.polygon_world_m + [0, 0, 0.30]
        pb = pts @ T_bw[:3, :3].T + T_bw[:3, 3]
        res = ik.solve_path(pb, np.tile([0, 0, -1.0], (len(pb), 1)))
        assert res.reachable_fraction >= 0.9, res.summary()  # the reach map is a 4 cm grid: edges may be off by 2 cm


def test_out_of_reach_height_raises(ik):
    """A surface at 1.8 m is out of reach from everywhere: UnreachableError says so."""
    high = TABLE.copy()
    high[:, 2] = 1.8
    with pytest.raises(UnreachableError, match="cannot reach"):
        plan_base_parts(high, [0, 0, 1], 0.30, 0.16, ik=ik)


def test_no_free_floor_raises(ik):
    """With the floor blocked everywhere, the error names the missing free floor."""
    with pytest.raises(UnreachableError, match="no free floor"):
        plan_base_parts(TABLE, [0, 0, 1], 0.30, 0.16, ik=ik, floor_free=lambda x, y: False)
