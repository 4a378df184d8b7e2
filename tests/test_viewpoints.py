"""Normals turned towards the camera that saw each point, with cameras on both sides of an object."""

from __future__ import annotations

import numpy as np
import pytest

from app.exceptions import InputError
from app.planning.region import make_region
from app.planning.surface_samples_3d import surface_samples_on_cloud
from app.world.viewpoints import distinct_eyes, normals_facing, seen_from

EYES_M = np.array([[-0.8, 0.0, 0.5], [0.8, 0.0, 0.5]])
"""One camera on each side of the box (a survey from both sides of a table)."""


def _scene() -> np.ndarray:
    """A table (z = 0, 0.6 m square, 5 mm lattice) with a 10 cm cube on it: table, top and the four sides."""
    g = np.arange(-0.3, 0.3001, 0.005)
    x, y = np.meshgrid(g, g)
    table = np.c_[x.ravel(), y.ravel(), np.zeros(x.size)]
    table = table[~np.all(np.abs(table[:, :2]) < 0.05, axis=1)]
    s = np.arange(-0.05, 0.0501, 0.005)
    a, b = np.meshgrid(s, s)
    a, b = a.ravel(), b.ravel()
    top = np.c_[a, b, np.full(a.size, 0.1)]
    sides = [np.c_[np.full(a.size, sx * 0.05), a, b + 0.05] for sx in (-1, 1)]
    sides += [np.c_[a, np.full(a.size, sy * 0.05), b + 0.05] for sy in (-1, 1)]
    return np.vstack([table, top, *sides])


def test_box_sides_face_the_camera_on_their_side() -> None:
    """The +x side faces +x, the −x side −x: a mean viewpoint (over the box) turned one of them inwards."""
    cloud = _scene()
    corners = np.array([[-0.28, -0.28, 0.0], [0.28, -0.28, 0.0], [0.28, 0.28, 0.0], [-0.28, 0.28, 0.0]])
    region = make_region(corners)
    surf = surface_samples_on_cloud(cloud, region, viewpoint_m=EYES_M)
    p, n = surf.points_m, surf.normals
    mid = (p[:, 2] > 0.02) & (p[:, 2] < 0.08) & (np.abs(p[:, 1]) < 0.03)
    plus, minus = mid & (p[:, 0] > 0.045), mid & (p[:, 0] < -0.045)
    assert plus.sum() >= 10
    assert minus.sum() >= 10
    assert np.all(n[plus, 0] > 0.9)
    assert np.all(n[minus, 0] < -0.9)
    table = (p[:, 2] < 0.005) & (np.abs(p[:, 0]) > 0.1)
    assert np.all(n[table, 2] > 0.9)
    mean = surface_samples_on_cloud(cloud, region, viewpoint_m=EYES_M.mean(axis=0))
    assert np.any(mean.normals[(mean.points_m[:, 0] > 0.045) & (mean.points_m[:, 2] > 0.02), 0] < -0.9)


def test_one_viewpoint_is_the_old_rule() -> None:
    """One position (or several within a few cm: the head pans of one pose): each normal faces it."""
    rng = np.random.default_rng(0)
    p = rng.uniform(-0.2, 0.2, (200, 3))
    n = rng.normal(size=(200, 3))
    eye = np.array([0.1, -0.5, 1.0])
    want = np.where(np.einsum("ij,ij->i", n, eye - p)[:, None] < 0, -n, n)
    np.testing.assert_array_equal(normals_facing(p, n, eye), want)
    pans = eye + np.array([[0.0, 0.0, 0.0], [0.04, 0.03, 0.0], [-0.04, 0.03, 0.0]])
    assert distinct_eyes(pans).shape == (1, 3)
    np.testing.assert_array_equal(normals_facing(p, n, pans, p), want)


def test_seen_from_hides_the_far_side() -> None:
    """The cube's +x side is hidden from the −x camera by its −x side, and seen by the +x camera."""
    cloud = _scene()
    far = np.array([[0.05, 0.0, 0.05]])
    assert seen_from(far, EYES_M, cloud).tolist() == [[False, True]]
    assert seen_from(np.array([[-0.2, 0.0, 0.0]]), EYES_M, cloud).tolist() == [[True, True]]


def test_bad_viewpoint_is_refused() -> None:
    """A viewpoint is a position (3,) or positions (V, 3)."""
    with pytest.raises(InputError):
        normals_facing(np.zeros((1, 3)), np.ones((1, 3)), np.zeros(2))
