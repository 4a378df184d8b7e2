"""The one irradiance function: what a lamp pose puts on surface points with normals.

Everything that needs irradiance (the paper's kernel, the optimiser's cross-track profile, the
predicted and the executed dose maps, the simulated UV sensors) calls :func:`irradiance_w_per_m2`.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
import numpy.typing as npt

from app.dose.beam_kernel import irradiance_matrix
from app.dose.lamp import Lamp

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


class Occluder(Protocol):
    """Answers which points each lamp position sees directly (a world model's ray caster)."""

    def visible(self, lamp_positions_m: FloatArray, points_m: FloatArray) -> BoolArray:
        """Whether the straight segment from each lamp position to each point is free.

        Args:
            lamp_positions_m: Shape (M, 3) [m], world frame.
            points_m: Shape (K, 3) [m], world frame.

        Returns:
            Shape (M, K): True where point k is lit by (not shadowed from) lamp position m.
        """
        ...


def prepare_occluder(occluder: Occluder | None, points_m: FloatArray) -> None:
    """Let an occluder that keeps per-point tables (a ``prepare`` method) make them for these points at once.

    An occluder without one is asked nothing; either way its answers do not change, only when they are paid.
    """
    prepare = getattr(occluder, "prepare", None)
    if prepare is not None:
        prepare(points_m)


def irradiance_w_per_m2(
    lamp: Lamp,
    lamp_positions_m: npt.ArrayLike,
    lamp_axes: npt.ArrayLike,
    points_m: npt.ArrayLike,
    normals: npt.ArrayLike | None = None,
    *,
    occluder: Occluder | None = None,
) -> FloatArray:
    """Irradiance that each lamp pose puts on each point [W/m²].

    The measured profile gives E⊥(r, h), the irradiance on a plane perpendicular to the optical axis
    at axial distance h and radius r. A surface with normal n (pointing out of the surface, towards
    the lamp) sees it scaled by the ratio of the cosines of incidence, cos(n) / cos(axis-plane) =
    (−d̂·n)/(d̂·a), where d̂ is the unit ray from the lamp to the point: a perpendicular surface
    (n = −a) gets E⊥, a tilted one less, a back-facing one nothing. The element maths is
    :func:`app.dose.beam_kernel.irradiance_at`, which the accumulator's kernel calls too.

    Args:
        lamp: The lamp model.
        lamp_positions_m: Centre of the emitting face, shape (M, 3) [m].
        lamp_axes: Optical axis (light travels along it), shape (M, 3), normalised here.
        points_m: Surface points, shape (N, 3) [m].
        normals: Unit outward normals, shape (N, 3); None means each point faces the lamp squarely.
        occluder: When given, points it reports shadowed get nothing.

    Returns:
        Irradiance, shape (M, N) [W/m²], before the lamp's power factor.
    """
    p = np.ascontiguousarray(lamp_positions_m, dtype=np.float64).reshape(-1, 3)
    a = np.asarray(lamp_axes, dtype=np.float64).reshape(-1, 3)
    a = np.ascontiguousarray(a / np.linalg.norm(a, axis=1, keepdims=True))
    x = np.ascontiguousarray(points_m, dtype=np.float64).reshape(-1, 3)
    use_normal = normals is not None
    n = np.ascontiguousarray(normals, dtype=np.float64).reshape(-1, 3) if use_normal else np.zeros_like(x)
    e = irradiance_matrix(*lamp.beam_tables, p, a, x, n, use_normal)
    if occluder is not None:
        e = np.where(occluder.visible(p, x), e, 0.0)
    return e


def irradiance_square_to_plane_w_per_m2(
    lamp: Lamp, height_m: float, xx: npt.NDArray[np.floating], yy: npt.NDArray[np.floating]
) -> FloatArray:
    """Irradiance [W/m²] at plane points (xx, yy) [m] under a lamp height_m above the origin, square to it."""
    pts = np.column_stack([xx.ravel(), yy.ravel(), np.zeros(xx.size)])
    up = np.tile([0.0, 0.0, 1.0], (pts.shape[0], 1))
    e = irradiance_w_per_m2(lamp, np.array([[0.0, 0.0, height_m]]), np.array([[0.0, 0.0, -1.0]]), pts, up)
    return e.reshape(xx.shape)
