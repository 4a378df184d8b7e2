"""Dose maps on the region grid and the real surface, and the accumulators that fill them."""

from __future__ import annotations

import dataclasses
import functools
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from app.background import run_shared
from app.compiled import parallel_thread_safe
from app.dose.accumulator import DoseAccumulator
from app.dose.irradiance import Occluder
from app.dose.lamp import Lamp
from app.dose.surface import SurfaceSamples
from app.dose.verdict import Verdict, judge
from app.lamp_path import LampPath
from app.planning.region import Region

if TYPE_CHECKING:
    from app.job.scene import Scene

FloatArray = npt.NDArray[np.float64]


@dataclasses.dataclass(frozen=True, kw_only=True)
class DoseMaps:
    """A dose map on the region grid and, when a world model exists, on the real surface points."""

    grid: SurfaceSamples
    grid_dose_j_per_m2: FloatArray
    grid_verdict: Verdict
    surface: SurfaceSamples | None = None
    surface_dose_j_per_m2: FloatArray | None = None
    surface_verdict: Verdict | None = None

    @property
    def verdict(self) -> Verdict:
        """The verdict that counts: on the real surface when it is known, else on the plane grid."""
        return self.surface_verdict if self.surface_verdict is not None else self.grid_verdict


SUPPORT_BAND_M = 0.02
"""Real-surface points within this of the fitted plane belong to the marked surface (the verdict's);
points higher up are objects standing on it: dosed and shown, reported apart."""


def surface_samples_3d(scene: Scene, region: Region) -> SurfaceSamples | None:
    """The cloud's points over the region; the verdict mask holds those of the marked surface itself."""
    from app.planning.surface_samples_3d import surface_samples_on_cloud

    samples = surface_samples_on_cloud(scene.cloud, region, viewpoint_m=scene.viewpoint_m)
    height = region.plane.to_plane(samples.points_m)[:, 2]
    facing = samples.normals @ region.plane.normal > np.cos(np.deg2rad(30.0))  # not the foot of an object's wall
    return dataclasses.replace(samples, inside=(np.abs(height) <= SUPPORT_BAND_M) & facing)


def dose_maps(
    lamp: Lamp,
    grid: SurfaceSamples,
    surface: SurfaceSamples | None,
    required_dose_j_per_m2: float,
    *,
    occluder: Occluder | None,
    apply_decay: bool,
    paths: list[LampPath],
    prior: DoseMaps | None = None,
) -> tuple[DoseMaps, DoseAccumulator, DoseAccumulator | None]:
    """The dose maps of lamp paths (on top of a prior run's dose), and the accumulators that hold them."""
    acc_grid, acc_surf = accumulators(lamp, grid, surface, occluder=occluder, apply_decay=apply_decay, prior=prior)
    if acc_surf is None or not parallel_thread_safe():
        for p in paths:
            acc_grid.add_path(p)
            if acc_surf is not None:
                acc_surf.add_path(p)
    else:
        # The grid's map and blocks of the real surface's (with its shadow tests) fill on both cores. A sample's
        # dose is summed in the same order whichever thread takes its block, and the occluder is asked the same
        # questions of it in the same order: the same maps bit for bit (DoseAccumulator.parts).
        blocks = acc_surf.parts(SURFACE_BLOCKS)
        run_shared([functools.partial(_add_paths, acc, paths) for acc in (acc_grid, *blocks)], name="uvbot-dose")
    return maps_from(acc_grid, acc_surf, required_dose_j_per_m2), acc_grid, acc_surf


SURFACE_BLOCKS = 2
"""Blocks the real surface's dose map is cut into, for the two threads to share with the grid's map."""


def _add_paths(acc: DoseAccumulator, paths: list[LampPath]) -> None:
    """Integrate the lamp paths in turn, each a stream of its own."""
    for p in paths:
        acc.add_path(p)


def accumulators(
    lamp: Lamp,
    grid: SurfaceSamples,
    surface: SurfaceSamples | None,
    *,
    occluder: Occluder | None,
    apply_decay: bool,
    prior: DoseMaps | None,
) -> tuple[DoseAccumulator, DoseAccumulator | None]:
    """Fresh accumulators for the region grid and the real surface, starting from a prior run's dose."""
    acc_grid = DoseAccumulator(
        lamp, grid, apply_decay=apply_decay, initial_dose_j_per_m2=None if prior is None else prior.grid_dose_j_per_m2
    )
    acc_surf = None
    if surface is not None:
        acc_surf = DoseAccumulator(
            lamp,
            surface,
            occluder=occluder,
            apply_decay=apply_decay,
            initial_dose_j_per_m2=None if prior is None else prior.surface_dose_j_per_m2,
        )
    return acc_grid, acc_surf


def maps_from(acc_grid: DoseAccumulator, acc_surf: DoseAccumulator | None, required_dose_j_per_m2: float) -> DoseMaps:
    """Snapshot accumulators into dose maps with verdicts."""
    g = acc_grid.dose_j_per_m2
    out = DoseMaps(
        grid=acc_grid.surface, grid_dose_j_per_m2=g, grid_verdict=judge(acc_grid.surface, g, required_dose_j_per_m2)
    )
    if acc_surf is not None:
        s = acc_surf.dose_j_per_m2
        out = dataclasses.replace(
            out,
            surface=acc_surf.surface,
            surface_dose_j_per_m2=s,
            surface_verdict=judge(acc_surf.surface, s, required_dose_j_per_m2),
        )
    return out


@dataclasses.dataclass(frozen=True, kw_only=True)
class ExecutionResult:
    """What the executed motion delivered."""

    executed: DoseMaps
    duration_s: float
    """Duration of the executed motion (robot time) [s]."""
    stopped_early: bool
    executed_path: LampPath
    notes: tuple[str, ...] = ()
