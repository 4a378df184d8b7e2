"""The base's route between two floor poses: the shortest way around obstacle boxes (visibility graph)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from app.exceptions import UnreachableError
from app.geometry import planar_pose
from app.world.obstacles import ObstacleBox

FloatArray = npt.NDArray[np.float64]


def base_route(
    T_from: FloatArray, T_to: FloatArray, boxes: Sequence[ObstacleBox], *, radius_m: float = 0.33
) -> list[tuple[FloatArray, FloatArray]]:
    """Legs of the base drive between two poses: the shortest way around the boxes (grown by the base radius)."""
    import heapq

    from shapely.geometry import LineString, Point, box

    a, b = T_from[:2, 3], T_to[:2, 3]
    grown = [
        box(*(o.center_m[:2] - o.size_m[:2] / 2 - radius_m), *(o.center_m[:2] + o.size_m[:2] / 2 + radius_m))
        for o in boxes
    ]  # type: ignore[attr-defined]
    inner = [g.buffer(-1e-6) for g in grown]
    nodes = [a, b] + [np.asarray(c) for g in grown for c in np.asarray(g.exterior.coords)[:4]]
    nodes = [
        p for i, p in enumerate(nodes) if i < 2 or not any(g.contains(Point(float(p[0]), float(p[1]))) for g in inner)
    ]

    def clear(p: FloatArray, q: FloatArray) -> bool:
        seg = LineString([p, q])
        return not any(seg.intersects(g) for g in inner)

    dist = {0: 0.0}
    prev: dict[int, int] = {}
    heap = [(0.0, 0)]
    while heap:
        d, i = heapq.heappop(heap)
        if i == 1:
            break
        if d > dist.get(i, np.inf):
            continue
        for j in range(len(nodes)):
            if j != i and clear(nodes[i], nodes[j]):
                nd = d + float(np.linalg.norm(nodes[j] - nodes[i]))
                if nd < dist.get(j, np.inf):
                    dist[j], prev[j] = nd, i
                    heapq.heappush(heap, (nd, j))
    if 1 not in dist:
        raise UnreachableError("the base cannot drive between two parts: no route around the table")
    route = [1]
    while route[-1] != 0:
        route.append(prev[route[-1]])
    yaw_to = math.atan2(T_to[1, 0], T_to[0, 0])
    poses = [T_from] + [planar_pose(float(nodes[i][0]), float(nodes[i][1]), yaw_to) for i in route[::-1][1:-1]] + [T_to]
    return [(poses[i], poses[i + 1]) for i in range(len(poses) - 1)]


def base_clear(xy_m: npt.ArrayLike, boxes: Sequence[ObstacleBox], *, radius_m: float = 0.33) -> npt.NDArray[np.bool_]:
    """Whether the base at each floor point (N, 2) [m] stays clear of the boxes.

    The boxes are grown by the base's radius, as :func:`base_route` routes around them.
    """
    xy = np.asarray(xy_m, dtype=np.float64).reshape(-1, 2)
    free = np.ones(xy.shape[0], dtype=bool)
    for o in boxes:
        lo, hi = o.center_m[:2] - o.size_m[:2] / 2 - radius_m, o.center_m[:2] + o.size_m[:2] / 2 + radius_m
        free &= ~np.all((xy > lo) & (xy < hi), axis=1)
    return free
