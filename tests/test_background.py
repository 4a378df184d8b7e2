"""A plan's work on the other core: results handed back, errors raised in the order they were before."""

from __future__ import annotations

import threading
import time
from types import SimpleNamespace

import numpy as np
import pytest

import app.job.plan as plan_module
from app.background import Background
from app.exceptions import CloudError, UnreachableError
from app.job import JobRequest, plan_job
from app.job import robot_plan as robot_plan_module

CORNERS = np.array([[0.50, -0.2, 0.72], [0.70, -0.2, 0.72], [0.70, 0.2, 0.72], [0.50, 0.2, 0.72]])


def test_background_returns_or_raises_on_another_thread() -> None:
    job = Background(lambda a, b: a + b, 2, 3, name="t")
    assert job.result() == 5
    assert not job.failed()
    seen: list[threading.Thread] = []

    def boom() -> None:
        seen.append(threading.current_thread())
        raise CloudError("no points")

    bad = Background(boom)
    assert bad.failed()
    with pytest.raises(CloudError, match="no points"):
        bad.result()
    assert not seen[0].daemon  # the process ends after it: native code is not cut off at exit
    assert seen[0] is not threading.current_thread()


class _Scene:
    """A scene whose surface is flat under the corners (for the probe and the grid), and nothing else."""

    occluder = None
    cloud = SimpleNamespace(points_m=np.zeros((0, 3)))
    viewpoint_m = None

    def prefetch_occluder(self) -> None:
        pass

    def built_occluder(self) -> None:
        return None

    def surface_offset(self, points_m: np.ndarray, direction: np.ndarray) -> np.ndarray:
        return np.zeros(len(points_m))


def test_plan_raises_the_surfaces_error_before_the_robots(monkeypatch: pytest.MonkeyPatch) -> None:
    """Before, the real surface's samples were made before the robot side: their error still comes first."""

    def no_surface(scene, region):
        raise CloudError("no cloud point lies over the region")

    def no_robot(*args, **kwargs):
        raise UnreachableError("no base pose reaches the region")

    monkeypatch.setattr(plan_module, "surface_samples_3d", no_surface)
    monkeypatch.setattr(robot_plan_module, "plan_robot", no_robot)
    request = JobRequest(corners_world_m=CORNERS, reduction_percent=99.9, pathogen="ebola", use_robot=False)
    with pytest.raises(CloudError, match="no cloud point"):
        plan_job(_Scene(), request)  # type: ignore[arg-type]
    monkeypatch.setattr(plan_module, "surface_samples_3d", lambda scene, region: None)
    with pytest.raises(UnreachableError, match="no base pose"):
        plan_job(_Scene(), request)  # type: ignore[arg-type]


def test_dose_maps_beside_each_other_or_in_turn_are_the_same(monkeypatch: pytest.MonkeyPatch) -> None:
    """The real surface's map filled beside the grid's equals the one filled in turn, bit for bit.

    In turn: where parallel kernels may not run from two threads at once (``parallel_thread_safe`` false).
    """
    import app.job.maps as maps_module
    from app.job.maps import dose_maps

    plan = plan_job(
        None, JobRequest(corners_world_m=CORNERS, reduction_percent=99.9, pathogen="ebola", use_robot=False)
    )
    grid = plan.predicted.grid
    args = (plan.lamp, grid, grid, plan.required_dose_j_per_m2)
    paths = [plan.planned_path, plan.planned_path]
    beside, _, _ = dose_maps(*args, occluder=None, apply_decay=False, paths=paths)
    monkeypatch.setattr(maps_module, "parallel_thread_safe", lambda: False)
    in_turn, _, _ = dose_maps(*args, occluder=None, apply_decay=False, paths=paths)
    assert beside.surface_dose_j_per_m2 is not None
    assert in_turn.surface_dose_j_per_m2 is not None
    assert np.array_equal(beside.grid_dose_j_per_m2, in_turn.grid_dose_j_per_m2)
    assert np.array_equal(beside.surface_dose_j_per_m2, in_turn.surface_dose_j_per_m2)
    assert np.array_equal(beside.surface_dose_j_per_m2, beside.grid_dose_j_per_m2)


def _shadowed_table():
    """A 0.6 m table lattice (4 mm) with a 10 cm square 10 cm above it, its mesh occluder, and a lamp lane."""
    from app.dose.surface import SurfaceSamples
    from app.formats.lamp_files import load_lamp
    from app.lamp_path import LampPath
    from app.world.mesh_occluder import MeshOccluder

    g = np.arange(-0.3, 0.3 + 1e-9, 0.004)
    x, y = np.meshgrid(g, g)
    pts = np.c_[x.ravel(), y.ravel(), np.full(x.size, 0.72)]
    surface = SurfaceSamples(points_m=pts, normals=np.tile([0.0, 0.0, 1.0], (pts.shape[0], 1)),
                             area_m2=np.full(pts.shape[0], 0.004**2))  # fmt: skip
    xy = np.array([[-0.4, -0.4], [0.4, -0.4], [0.4, 0.4], [-0.4, 0.4]])
    sq = 0.5 * xy / 4
    v = np.vstack([np.column_stack([xy, np.full(4, 0.72)]), np.column_stack([sq, np.full(4, 0.82)])])
    f = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]], dtype=np.int32)
    t = np.linspace(0.0, 6.0, 61)
    path = LampPath(times_s=t, positions_m=np.c_[-0.3 + 0.1 * t, np.full(t.size, 0.03), np.full(t.size, 1.02)],
                    axes=np.tile([0.0, 0.0, -1.0], (t.size, 1)), lamp_on=np.ones(t.size, bool))  # fmt: skip
    return load_lamp("seed-flashlight"), surface, (v, f), path, MeshOccluder


def test_surface_blocks_on_two_threads_give_the_whole_map_bit_for_bit() -> None:
    """The real surface's map cut into blocks, shared by two threads, equals the one accumulator's, shadows and all.

    Each sample's dose is summed in the same order and its shadow tests asked in the same order whichever
    block and thread it falls in; any number of blocks.
    """
    from app.background import run_shared
    from app.dose.accumulator import DoseAccumulator

    lamp, surface, (v, f), path, MeshOccluder = _shadowed_table()
    whole = DoseAccumulator(lamp, surface, occluder=MeshOccluder(v, f))
    whole.add_path(path)
    ref = whole.dose_j_per_m2
    centre = np.argmin(np.linalg.norm(surface.points_m[:, :2] - [0.0, -0.1], axis=1))  # behind the square
    assert ref[centre] < 0.8 * np.median(ref[ref > 0])  # the square shadows the table
    for n in (1, 2, 3, 7):
        acc = DoseAccumulator(lamp, surface, occluder=MeshOccluder(v, f))
        run_shared([lambda b=b: b.add_path(path) for b in acc.parts(n)], name="test-dose")
        assert np.array_equal(acc.dose_j_per_m2, ref), n


def test_shared_tasks_stop_at_the_first_error() -> None:
    """A task's error is raised to the caller; no task begins after it (the others already running finish)."""
    from app.background import run_shared

    begun: list[int] = []
    lock = threading.Lock()

    def task(i: int) -> None:
        with lock:
            begun.append(i)
        if i == 1:
            raise CloudError("task 1 failed")
        time.sleep(0.01)  # the others take a while: the error comes while they run

    with pytest.raises(CloudError, match="task 1 failed"):
        run_shared([lambda i=i: task(i) for i in range(20)], name="test-shared")
    assert len(begun) <= 3  # task 1, and at most the one each thread had begun beside it
    assert 1 in begun
