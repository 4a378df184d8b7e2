"""Lamp paths: the geometric waypoint sequence a plan asks for, and a timed stream of lamp poses."""

from __future__ import annotations

import dataclasses

import numpy as np
import numpy.typing as npt

from app.exceptions import InputError

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


def _frozen(a: npt.ArrayLike, shape_tail: tuple[int, ...], name: str, dtype: type = np.float64) -> np.ndarray:
    arr = np.array(a, dtype=dtype)
    if arr.ndim != 1 + len(shape_tail) or arr.shape[1:] != shape_tail:
        raise InputError(f"{name} must have shape (N, {', '.join(map(str, shape_tail))}); got {arr.shape}")
    arr.setflags(write=False)
    return arr


@dataclasses.dataclass(frozen=True, kw_only=True)
class LampWaypoints:
    """The lamp's geometric path in the world frame: straight segments between waypoints.

    Segment i runs from waypoint i to i+1 at ``speed_m_per_s[i]``; ``on_surface[i]`` marks the
    segments over the region (constant speed required) as opposed to run-up and turn-around.
    """

    positions_m: FloatArray
    """Centre of the lamp's emitting face, shape (W, 3) [m], world frame."""
    axes: FloatArray
    """Optical axis at each waypoint (unit, pointing at the surface), shape (W, 3)."""
    speed_m_per_s: FloatArray
    """Commanded lamp speed along each segment, shape (W-1,) [m/s]."""
    on_surface: BoolArray
    """Whether each segment is a lane over the region, shape (W-1,)."""

    def __post_init__(self) -> None:
        p = _frozen(self.positions_m, (3,), "positions_m")
        a = np.array(self.axes, dtype=np.float64)
        a = a / np.linalg.norm(a, axis=1, keepdims=True)
        a = _frozen(a, (3,), "axes")
        if a.shape != p.shape or p.shape[0] < 2:
            raise InputError(f"a lamp path needs ≥ 2 waypoints with one axis each; got {p.shape[0]} and {a.shape[0]}")
        v = np.array(self.speed_m_per_s, dtype=np.float64).reshape(-1)
        s = np.array(self.on_surface, dtype=bool).reshape(-1)
        if v.shape[0] != p.shape[0] - 1 or s.shape[0] != p.shape[0] - 1:
            raise InputError(f"need one speed and one on_surface flag per segment ({p.shape[0] - 1})")
        if np.any(~(v > 0)):
            raise InputError(f"segment speeds must be > 0 m/s; got min {v.min()}")
        v.setflags(write=False)
        s.setflags(write=False)
        for name, val in (("positions_m", p), ("axes", a), ("speed_m_per_s", v), ("on_surface", s)):
            object.__setattr__(self, name, val)

    @property
    def length_m(self) -> float:
        """Total path length [m]."""
        return float(np.linalg.norm(np.diff(self.positions_m, axis=0), axis=1).sum())


@dataclasses.dataclass(frozen=True, kw_only=True)
class LampPath:
    """A timed stream of lamp poses in the world frame (planned, or measured from joint states).

    The lamp is round, so a pose is its position and optical axis; roll about the axis is free.
    """

    times_s: FloatArray
    """Sample times, non-decreasing, shape (T,) [s]."""
    positions_m: FloatArray
    """Centre of the emitting face at each time, shape (T, 3) [m]."""
    axes: FloatArray
    """Unit optical axis at each time, shape (T, 3)."""
    lamp_on: BoolArray | None = None
    """Whether the lamp emits over [t_k, t_k+1), shape (T,); None means always on."""

    def __post_init__(self) -> None:
        t = np.array(self.times_s, dtype=np.float64).reshape(-1)
        p = _frozen(self.positions_m, (3,), "positions_m")
        a = np.array(self.axes, dtype=np.float64)
        a = _frozen(a / np.linalg.norm(a, axis=1, keepdims=True), (3,), "axes")
        if not (t.shape[0] == p.shape[0] == a.shape[0]):
            raise InputError(f"times, positions and axes differ in length: {t.shape[0]}, {p.shape[0]}, {a.shape[0]}")
        if t.size > 1 and np.any(np.diff(t) < 0):
            raise InputError("lamp path times must not decrease")
        t.setflags(write=False)
        object.__setattr__(self, "times_s", t)
        object.__setattr__(self, "positions_m", p)
        object.__setattr__(self, "axes", a)
        if self.lamp_on is not None:
            on = np.array(self.lamp_on, dtype=bool).reshape(-1)
            if on.shape != t.shape:
                raise InputError(f"lamp_on must have shape {t.shape}; got {on.shape}")
            on.setflags(write=False)
            object.__setattr__(self, "lamp_on", on)

    @property
    def duration_s(self) -> float:
        """Time from the first to the last sample [s]."""
        return float(self.times_s[-1] - self.times_s[0]) if self.times_s.size else 0.0

    @staticmethod
    def concatenate(paths: list[LampPath]) -> LampPath:
        """Join paths in time order (each later path must start at or after the previous one ends)."""
        if not paths:
            raise InputError("no lamp paths to concatenate")
        on = [p.lamp_on if p.lamp_on is not None else np.ones(p.times_s.shape, bool) for p in paths]
        return LampPath(
            times_s=np.concatenate([p.times_s for p in paths]),
            positions_m=np.concatenate([p.positions_m for p in paths]),
            axes=np.concatenate([p.axes for p in paths]),
            lamp_on=np.concatenate(on),
        )
