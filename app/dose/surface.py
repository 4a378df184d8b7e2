"""Surface samples: the points that receive dose, with normals and the area each one stands for."""

from __future__ import annotations

import dataclasses

import numpy as np
import numpy.typing as npt

from app.exceptions import InputError

FloatArray = npt.NDArray[np.float64]


@dataclasses.dataclass(frozen=True, kw_only=True)
class SurfaceSamples:
    """Points on a surface (world frame) that accumulate dose.

    A plane grid also carries its layout (``grid_shape``, ``T_world_grid``, ``cell_m``) so a dose map
    can be drawn as an image; ``inside`` marks the cells whose centre lies in the region polygon.
    """

    points_m: FloatArray
    """Shape (N, 3) [m], world frame."""
    normals: FloatArray
    """Unit outward normals (towards the lamp side), shape (N, 3)."""
    area_m2: FloatArray
    """Area each sample stands for, shape (N,) [m²]."""
    inside: npt.NDArray[np.bool_] | None = None
    """Which samples belong to the region (the verdict's cells), shape (N,); None means all."""
    grid_shape: tuple[int, int] | None = None
    """(rows, cols) when the samples are a plane grid in row-major order (row = plane v, col = plane u)."""
    T_world_grid: FloatArray | None = None
    """For a grid: the plane frame whose x, y axes are the grid's u, v axes, origin at cell (0, 0)'s centre."""
    cell_m: float | None = None
    """For a grid: the cell size [m]."""
    unreachable: npt.NDArray[np.bool_] | None = None
    """Samples no reachable lamp pose lights (under an overhang, inside a mug), shape (N,): reported apart
    by the verdict, not failed; None means none."""

    def __post_init__(self) -> None:
        p = np.array(self.points_m, dtype=np.float64)
        n = np.array(self.normals, dtype=np.float64)
        a = np.array(self.area_m2, dtype=np.float64).reshape(-1)
        if p.ndim != 2 or p.shape[1] != 3 or n.shape != p.shape or a.shape[0] != p.shape[0]:
            raise InputError(
                f"surface samples need points (N,3), normals (N,3) and areas (N,); got {p.shape}, {n.shape}, {a.shape}"
            )
        if p.shape[0] == 0:
            raise InputError("surface samples are empty: the region holds no surface points")
        norms = np.linalg.norm(n, axis=1, keepdims=True)
        if np.any(norms < 1e-9):
            raise InputError("a surface normal has zero length")
        n = n / norms
        inside = None if self.inside is None else np.array(self.inside, dtype=bool).reshape(-1)
        if inside is not None and inside.shape[0] != p.shape[0]:
            raise InputError(f"inside mask has {inside.shape[0]} entries for {p.shape[0]} samples")
        unreach = None if self.unreachable is None else np.array(self.unreachable, dtype=bool).reshape(-1)
        if unreach is not None and unreach.shape[0] != p.shape[0]:
            raise InputError(f"unreachable mask has {unreach.shape[0]} entries for {p.shape[0]} samples")
        object.__setattr__(self, "unreachable", unreach)
        for arr in (p, n, a) + ((inside,) if inside is not None else ()) + ((unreach,) if unreach is not None else ()):
            arr.setflags(write=False)
        object.__setattr__(self, "points_m", p)
        object.__setattr__(self, "normals", n)
        object.__setattr__(self, "area_m2", a)
        object.__setattr__(self, "inside", inside)

    @property
    def count(self) -> int:
        """Number of samples."""
        return int(self.points_m.shape[0])

    @property
    def region_mask(self) -> npt.NDArray[np.bool_]:
        """The samples the verdict is about (all of them when no mask is set)."""
        return np.ones(self.count, dtype=bool) if self.inside is None else self.inside
