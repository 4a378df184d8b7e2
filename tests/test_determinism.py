"""Reproducible runs (issue 16): the same inputs give the same plan, dose maps and report, bit for bit."""

from __future__ import annotations

import io
import json
import math
from pathlib import Path

import numpy as np
import pytest

from app.io.report import build_report, write_report
from app.job import JobRequest, execute_job, plan_job
from app.job.scene import load_scene
from app.world.surface_helpers import auto_corners, find_horizontal_surface, ransac_plane

VARYING = ("created_utc", "planning_time_s")
"""Report fields that say when and how long, not what: the only ones allowed to differ."""


@pytest.fixture(scope="module")
def table_scene(tmp_path_factory: pytest.TempPathFactory):
    """A scanned 0.8 × 0.8 m table top at z = 0.72 m with 1 mm noise."""
    rng = np.random.default_rng(0)
    xy = rng.uniform([0.3, -0.4], [1.1, 0.4], (60_000, 2))
    path = tmp_path_factory.mktemp("cloud") / "table.npz"
    np.savez(path, points=np.column_stack([xy, 0.72 + rng.normal(0, 0.001, len(xy))]))
    return load_scene(str(path))


SMALL_PATCH = np.array([[0.5, -0.1, 0.72], [0.7, -0.1, 0.72], [0.7, 0.1, 0.72], [0.5, 0.1, 0.72]])


def _run(
    scene, out: Path, corners: np.ndarray | None = None, *, cell_m: float = 0.005, real_surface_dose: bool = True
) -> dict:
    corners = auto_corners(scene.cloud) if corners is None else corners
    request = JobRequest(
        corners_world_m=corners, reduction_percent=99.9, pathogen="ebola", cell_m=cell_m,
        real_surface_dose=real_surface_dose,
    )  # fmt: skip
    plan = plan_job(scene, request)
    result = execute_job(plan, time_scale=math.inf, scene=scene).wait()
    report = write_report(out, plan, result, build_report(plan, result), images=False)
    return {k: v for k, v in report.items() if k not in VARYING}


def _arrays(path: Path) -> dict[str, np.ndarray]:
    with np.load(io.BytesIO(path.read_bytes())) as npz:
        return {k: npz[k] for k in npz.files}


def test_plan_execute_twice_gives_equal_reports_and_maps(table_scene, tmp_path: Path) -> None:
    """Two `plan --execute` runs of the same request: equal reports (every figure) and bit-equal dose maps."""
    first = _run(table_scene, tmp_path / "a", SMALL_PATCH, cell_m=0.01)
    second = _run(table_scene, tmp_path / "b", SMALL_PATCH, cell_m=0.01)
    _assert_same(first, second, tmp_path)


def test_demo_job_with_auto_corners_is_reproducible(tmp_path: Path) -> None:
    """The issue's case: `plan --scene demo --corners auto --pathogen ebola --reduction 99.9 --execute` twice.

    Five such runs gave three results (the two sides in either order, executed minimum 1.757, 1.781 or
    2.439 J/m²) before auto-corners' RANSAC was seeded. Judged on the plane grid (no real-surface map, so
    no shadow passes: those take minutes on the demo table) to keep the test short.
    """
    scene = load_scene("demo")
    first = _run(scene, tmp_path / "a", real_surface_dose=False)
    _assert_same(first, _run(scene, tmp_path / "b", real_surface_dose=False), tmp_path)


def _assert_same(first: dict, second: dict, tmp_path: Path) -> None:
    assert json.dumps(first, sort_keys=True) == json.dumps(second, sort_keys=True)
    for name in ("dose_predicted.npz", "dose_executed.npz"):
        a, b = _arrays(tmp_path / "a" / name), _arrays(tmp_path / "b" / name)
        assert a.keys() == b.keys()
        for key in a:
            np.testing.assert_array_equal(a[key], b[key], err_msg=f"{name}:{key}")


def test_ransac_plane_is_the_same_every_call() -> None:
    """The seeded RANSAC gives the same plane bit for bit (Open3D's multi-threaded one moved by µm per call)."""
    rng = np.random.default_rng(3)
    pts = np.column_stack([rng.uniform(-1, 1, (5000, 2)), rng.normal(0, 0.003, 5000)])
    pts[:500, 2] += rng.uniform(0.05, 0.5, 500)  # outliers above the plane
    planes = [ransac_plane(pts) for _ in range(3)]
    for n, d in planes[1:]:
        np.testing.assert_array_equal(n, planes[0][0])
        assert d == planes[0][1]
    assert abs(planes[0][0][2]) == pytest.approx(1.0, abs=1e-3)


def test_auto_corners_are_the_same_every_call(table_scene) -> None:
    """`--corners auto` finds the same corners bit for bit on every call (they moved by µm before)."""
    first = find_horizontal_surface(table_scene.cloud).corners_m
    np.testing.assert_array_equal(find_horizontal_surface(table_scene.cloud).corners_m, first)
