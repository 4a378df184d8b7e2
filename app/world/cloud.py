"""A point cloud in a named frame: points, optional colours."""

from __future__ import annotations

import dataclasses

import numpy as np
import numpy.typing as npt

from app.exceptions import CloudError, InputError

FloatArray = npt.NDArray[np.float64]


@dataclasses.dataclass(frozen=True, kw_only=True)
class Cloud:
    """An unorganized point cloud: finite points only, colours optional."""

    points_m: FloatArray
    """Shape (N, 3) [m], finite."""
    colors_rgb: npt.NDArray[np.uint8] | None = None
    """Shape (N, 3), 0–255, or None."""
    frame: str = "world"
    """Name of the frame the points are expressed in ("world", "camera", ...)."""
    source: str = ""
    """Where the cloud came from (file name or "demo camera"), for error messages."""

    def __post_init__(self) -> None:
        """Validate the fields."""
        p = np.array(self.points_m, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3:
            raise InputError(f"cloud points must have shape (N, 3); got {p.shape}")
        if not np.all(np.isfinite(p)):
            raise CloudError(f"cloud {self.source or '(unnamed)'} holds non-finite points; drop them first")
        p.setflags(write=False)
        object.__setattr__(self, "points_m", p)
        if self.colors_rgb is not None:
            c = np.array(self.colors_rgb, dtype=np.uint8)
            if c.shape != p.shape:
                raise InputError(f"cloud colours must have shape {p.shape}; got {c.shape}")
            c.setflags(write=False)
            object.__setattr__(self, "colors_rgb", c)

    def __len__(self) -> int:
        """Number of points."""
        return int(self.points_m.shape[0])

    def transformed(self, T_new_old: npt.ArrayLike, *, frame: str) -> Cloud:
        """The same cloud expressed in another frame: p_new = T_new_old · p_old.

        Args:
            T_new_old: Homogeneous transform, shape (4, 4).
            frame: Name of the new frame.
        """
        T = np.asarray(T_new_old, dtype=np.float64)
        if T.shape != (4, 4):
            raise InputError(f"a transform must be a 4x4 matrix; got shape {T.shape}")
        p = self.points_m @ T[:3, :3].T + T[:3, 3]
        return dataclasses.replace(self, points_m=p, frame=frame)

    def subset(self, mask_or_index: npt.ArrayLike) -> Cloud:
        """The cloud restricted to the points a boolean mask or an index array selects."""
        sel = np.asarray(mask_or_index)
        colors = None if self.colors_rgb is None else self.colors_rgb[sel]
        return dataclasses.replace(self, points_m=self.points_m[sel], colors_rgb=colors)

    @staticmethod
    def concatenate(clouds: list[Cloud]) -> Cloud:
        """Join clouds that share a frame (colours kept only when every cloud has them)."""
        if not clouds:
            raise CloudError("no clouds to concatenate")
        frames = {c.frame for c in clouds}
        if len(frames) != 1:
            raise InputError(f"cannot join clouds in different frames: {sorted(frames)}")
        colors = None
        if all(c.colors_rgb is not None for c in clouds):
            colors = np.concatenate([c.colors_rgb for c in clouds if c.colors_rgb is not None])
        return Cloud(
            points_m=np.concatenate([c.points_m for c in clouds]),
            colors_rgb=colors,
            frame=clouds[0].frame,
            source=" + ".join(sorted({c.source for c in clouds})),
        )
