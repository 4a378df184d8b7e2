"""A plan's work on the other core: results handed back, errors raised in the order they were before."""

from __future__ import annotations

import threading
from types import SimpleNamespace

import numpy as np
import pytest

import app.job.plan as plan_module
from app.exceptions import CloudError, UnreachableError
from app.job import JobRequest, plan_job
from app.job import robot_plan as robot_plan_module
from app.job.background import Background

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
