"""Shadow passes: tilted lamp passes that dose the points a straight-down plan leaves in an object's shadow.

Pure geometry and dose: the candidates are straight lamp lines at a standoff from the shadowed points,
the lamp tilted towards them from one azimuth (the open side), their dose the line integral of the one
irradiance function with the occluder's shadows; speeds follow from dose = ∫E ds / v.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np
import numpy.typing as npt

from app.dose.irradiance import Occluder, irradiance_w_per_m2
from app.dose.lamp import Lamp
from app.dose.surface import SurfaceSamples
from app.exceptions import InputError
from app.lamp_path import LampPath, LampWaypoints
from app.world.obstacles import ObstacleBox

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


@dataclasses.dataclass(frozen=True, kw_only=True)
class ShadowPassParams:
    """How shadow passes are searched."""

    standoff_m: tuple[float, ...] = (0.22, 0.30)
    """Distances of the lamp from the shadowed points' centre [m]."""
    elevations_rad: tuple[float, ...] = tuple(np.deg2rad([35.0, 50.0, 65.0]))
    """Elevations of the lamp above the surface, seen from the points [rad]."""
    n_azimuths: int = 16
    """Azimuths tried around the points."""
    step_m: float = 0.005
    """Spacing of the lamp samples along a pass for its line integral [m]."""
    overrun_m: float = 0.06
    """A pass runs this far beyond the extent of the points it doses, each end [m]."""
    min_speed_m_per_s: float = 0.01
    """Slowest pass [m/s]; samples that would need slower get several passes."""
    max_speed_m_per_s: float = 0.25
    """Fastest pass [m/s]."""
    clearance_m: float = 0.06
    """Least distance from the lamp to an obstacle box [m]."""
    min_height_m: float = 0.08
    """Least height of the lamp above the points [m]."""
    cluster_m: float = 0.04
    """Shadowed points closer than this form one group, planned together [m]."""
    max_passes_per_group: int = 24


@dataclasses.dataclass(frozen=True, kw_only=True)
class ShadowPass:
    """One straight tilted pass at constant speed."""

    waypoints: LampWaypoints
    """Two waypoints, one axis, the pass's speed."""
    served: npt.NDArray[np.int64]
    """Indices (into the surface) of the points this pass was planned for."""

    @property
    def duration_s(self) -> float:
        """Lamp-on time of the pass [s]."""
        p = self.waypoints.positions_m
        return float(np.linalg.norm(p[-1] - p[0]) / self.waypoints.speed_m_per_s[0])

    def lamp_path(self, *, t0_s: float = 0.0, step_m: float = 0.004) -> LampPath:
        """The pass as a timed lamp path (constant speed, no ramps: the Cartesian planner's model)."""
        p, a = self.waypoints.positions_m, self.waypoints.axes[0]
        n = max(2, int(np.ceil(np.linalg.norm(p[-1] - p[0]) / step_m)) + 1)
        s = np.linspace(0.0, 1.0, n)
        pos = p[0] + s[:, None] * (p[-1] - p[0])
        return LampPath(times_s=t0_s + s * self.duration_s, positions_m=pos, axes=np.tile(a, (n, 1)))


@dataclasses.dataclass(frozen=True, kw_only=True)
class ShadowPlan:
    """The passes and what no pass can light."""

    passes: tuple[ShadowPass, ...]
    unreachable: BoolArray
    """Samples that no candidate lamp pose lights (shadowed from every side, e.g. inside a mug), shape (N,)."""
    notes: tuple[str, ...] = ()

    @property
    def duration_s(self) -> float:
        """Lamp-on time of all passes [s]."""
        return float(sum(p.duration_s for p in self.passes))


def _groups(points_m: FloatArray, cell_m: float) -> npt.NDArray[np.int64]:
    """Connected groups of points on a grid of ``cell_m`` cells (8-neighbourhood), one label per point."""
    from scipy.ndimage import label

    ij = np.floor(points_m[:, :2] / cell_m).astype(np.int64)
    ij -= ij.min(axis=0) - 1
    grid = np.zeros(tuple(ij.max(axis=0) + 2), dtype=bool)
    grid[ij[:, 0], ij[:, 1]] = True
    labels = np.asarray(label(grid, structure=np.ones((3, 3)))[0], dtype=np.int64)  # pyright: ignore[reportIndexIssue]
    return labels[ij[:, 0], ij[:, 1]] - 1


def _clear(positions_m: FloatArray, boxes: list[ObstacleBox], clearance_m: float) -> bool:
    for b in boxes:
        gap = np.maximum(np.abs(positions_m - b.center_m) - b.size_m / 2, 0.0)
        if np.any(np.linalg.norm(gap, axis=1) < clearance_m):
            return False
    return True


def _line_integral(
    lamp: Lamp, line_m: FloatArray, axis: FloatArray, pts: FloatArray, normals: FloatArray, occluder: Occluder | None,
    step_m: float,
) -> FloatArray:  # fmt: skip
    """∫E ds over the lamp line (two end points) at each point [W/m² · m]: the dose at 1 m/s."""
    length = float(np.linalg.norm(line_m[1] - line_m[0]))
    n = max(2, int(np.ceil(length / step_m)) + 1)
    s = (np.arange(n) + 0.5) / n
    pos = line_m[0] + s[:, None] * (line_m[1] - line_m[0])
    e = irradiance_w_per_m2(lamp, pos, np.tile(axis, (n, 1)), pts, normals, occluder=occluder)
    return e.sum(axis=0) * (length / n)


Line = tuple[FloatArray, FloatArray, FloatArray, FloatArray]
"""A candidate pass: its two end points, the lamp's axis, the direction along it, ∫E ds at each point."""


def _candidate_lines(
    lamp: Lamp,
    pts: FloatArray,
    nrm: FloatArray,
    occluder: Occluder | None,
    up: FloatArray,
    plane_axes: tuple[FloatArray, FloatArray],
    boxes: list[ObstacleBox],
    prm: ShadowPassParams,
    reachable: Callable[[FloatArray, FloatArray], bool] | None,
) -> list[Line]:
    """Candidate lines round a group of points, each with its integral at the points.

    At each standoff, elevation and azimuth round the group's centre: the lamp aimed at it, clear of the boxes
    and held by the robot when ``reachable`` says so.
    """
    centre = pts.mean(axis=0)
    e1, e2 = plane_axes
    cands = []
    for r in prm.standoff_m:
        for beta in prm.elevations_rad:
            for phi in np.linspace(0.0, 2 * np.pi, prm.n_azimuths, endpoint=False):
                out = np.cos(phi) * e1 + np.sin(phi) * e2
                across = np.cross(up, out)
                lamp_c = centre + r * (np.cos(beta) * out + np.sin(beta) * up)
                axis = (centre - lamp_c) / r
                ext = (pts - centre) @ across
                half = 0.5 * (ext.max() - ext.min()) + prm.overrun_m
                mid = lamp_c + 0.5 * (ext.max() + ext.min()) * across
                line = np.array([mid - half * across, mid + half * across])
                samples = line[0] + np.linspace(0, 1, 9)[:, None] * (line[1] - line[0])
                low = np.min((samples - centre) @ up) < prm.min_height_m
                if low or not _clear(samples, boxes, prm.clearance_m):
                    continue
                if reachable is not None and not reachable(line, axis):
                    continue
                cands.append((line, axis, across, _line_integral(lamp, line, axis, pts, nrm, occluder, prm.step_m)))
    return cands


def _best_line(
    cands: list[Line], todo: npt.NDArray[np.bool_], need: FloatArray, prm: ShadowPassParams
) -> tuple[FloatArray, FloatArray, FloatArray, npt.NDArray[np.bool_]] | None:
    """The line bringing the most samples to their target per second of lamp time, and the samples it serves.

    Each sample's own speed brings it to its target (the pass then runs at ≤ that); a line serves its samples
    down to some speed: most samples per second of lamp time wins. None when every line needs a speed below
    the slowest.
    """
    best = None
    for line, axis, across, integral in cands:
        v_own = np.where(todo, integral / np.maximum(need, 1e-12), 0.0)
        v_sorted = np.sort(v_own[v_own >= prm.min_speed_m_per_s])[::-1]
        if v_sorted.size == 0:
            continue
        rate = np.arange(1, v_sorted.size + 1) * np.minimum(v_sorted, prm.max_speed_m_per_s)
        j = int(np.argmax(rate))
        score = float(rate[j] / np.linalg.norm(line[1] - line[0]))
        if best is None or score > best[0]:
            best = (score, line, axis, across, todo & (v_own >= v_sorted[j]))
    return None if best is None else best[1:]


def _trimmed_pass(
    lamp: Lamp,
    line: FloatArray,
    axis: FloatArray,
    across: FloatArray,
    ok: npt.NDArray[np.bool_],
    pts: FloatArray,
    nrm: FloatArray,
    occluder: Occluder | None,
    prm: ShadowPassParams,
) -> tuple[FloatArray, FloatArray, FloatArray, npt.NDArray[np.bool_]] | None:
    """The line trimmed to the points it serves (their extent along it, plus the overrun), and what it gives.

    (End points, axis, ∫E ds at each point, the served points); the whole line when the trimmed one misses
    them; None when both do.
    """
    ext = (pts[ok] - line[0]) @ across
    trimmed = np.array([line[0] + (ext.min() - prm.overrun_m) * across, line[0] + (ext.max() + prm.overrun_m) * across])
    for candidate in (trimmed, line):
        integral = _line_integral(lamp, candidate, axis, pts, nrm, occluder, prm.step_m)
        served = ok & (integral > 0)
        if np.any(served):
            return candidate, axis, integral, served
    return None


def plan_shadow_passes(
    lamp: Lamp,
    surface: SurfaceSamples,
    dose_j_per_m2: FloatArray,
    required_dose_j_per_m2: float,
    *,
    occluder: Occluder | None,
    up: FloatArray,
    boxes: list[ObstacleBox] = (),  # type: ignore[assignment]
    margin: float = 1.15,
    params: ShadowPassParams | None = None,
    finish: bool = False,
    short_margin: float = 1.0,
    reachable: Callable[[FloatArray, FloatArray], bool] | None = None,
) -> ShadowPlan:
    """Tilted passes bringing every region sample below D_req to ≥ D_req × margin, where any pose can.

    For each group of under-dosed samples: lamp lines at each standoff, elevation and azimuth around the
    group's centre (the lamp's axis on the centre, the line across the azimuth, lamp clear of the boxes), each
    line's integral ∫E ds at every sample of the group (shadows by the occluder). Greedily the line that
    brings the most remaining samples to their deficit at a speed ≥ the minimum is taken, trimmed to those
    samples, at the speed the most demanding of them needs; its dose is added to all, until no line helps.
    Samples that no candidate line lights at all are unreachable by light (as are those ``surface`` marks so).

    Args:
        lamp: The lamp model.
        surface: The samples (their region mask is the verdict's).
        dose_j_per_m2: The dose the plan already gives each sample, shape (N,).
        required_dose_j_per_m2: D_req.
        occluder: The world model's shadow test.
        up: The surface's normal (the marked plane's), shape (3,).
        boxes: Obstacles the lamp keeps ``clearance_m`` from.
        margin: Passes aim at D_req × margin (more than the lanes' 1.05: a pass's dose lies in penumbrae, where
            the accumulator's 4 mm sub-steps and this search's 5 mm line samples differ by up to ~12 %).
        params: Search settings.
        finish: Samples that need a pass slower than the slowest get repeated slowest passes (the last round);
            without it they are left for a later round.
        short_margin: Samples below D_req × this get passes (≥ 1: room for the executed motion's lag).
        reachable: Whether the robot can hold the lamp along a candidate line (two end points, world frame)
            with an axis: the others are not tried (None: every line is).
    """
    prm = params or ShadowPassParams()
    up = np.asarray(up, dtype=np.float64) / np.linalg.norm(up)
    dose = np.asarray(dose_j_per_m2, dtype=np.float64).copy()
    known = np.zeros(surface.count, dtype=bool) if surface.unreachable is None else surface.unreachable
    if short_margin < 1.0:
        raise InputError(f"the shadow passes' short margin must be ≥ 1; got {short_margin}")
    under = np.flatnonzero(surface.region_mask & (dose < required_dose_j_per_m2 * short_margin) & ~known)
    unreachable = known.copy()
    if under.size == 0:
        return ShadowPlan(passes=(), unreachable=unreachable)
    e1 = np.cross(up, [1.0, 0.0, 0.0] if abs(up[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(up, e1)
    passes: list[ShadowPass] = []
    target = required_dose_j_per_m2 * margin
    labels = _groups(surface.points_m[under], prm.cluster_m)
    for g in range(labels.max() + 1):
        idx = under[labels == g]
        pts, nrm = surface.points_m[idx], surface.normals[idx]
        cands = _candidate_lines(lamp, pts, nrm, occluder, up, (e1, e2), boxes, prm, reachable)
        lit_by_any = np.zeros(idx.size, dtype=bool)
        for c in cands:
            lit_by_any |= c[3] > 0
        unreachable[idx[~lit_by_any]] = True
        for _ in range(prm.max_passes_per_group):
            need = target - dose[idx]
            todo = (need > 0) & lit_by_any
            if not np.any(todo):
                break
            best = _best_line(cands, todo, need, prm)
            if best is None:  # the rest would need passes slower than the slowest
                if not finish:
                    break  # left for a later round, planned on the dose these passes give
                line, axis, across, integral = max(cands, key=lambda c: float(np.sum(todo & (c[3] > 0))))
                if not np.any(todo & (integral > 0)):
                    break
                best = (line, axis, across, todo & (integral > 0))  # at the slowest speed, again if need be
            timed = _trimmed_pass(lamp, *best, pts, nrm, occluder, prm)
            if timed is None:
                break
            trimmed, axis, integral, served = timed
            v = float(np.clip(np.min(integral[served] / need[served]), prm.min_speed_m_per_s, prm.max_speed_m_per_s))
            dose[idx] += integral / v
            waypoints = LampWaypoints(positions_m=trimmed, axes=np.tile(axis, (2, 1)), speed_m_per_s=np.array([v]),
                                      on_surface=np.array([True]))  # fmt: skip
            passes.append(ShadowPass(waypoints=waypoints, served=idx[served]))
    notes = (
        f"shadow passes: {len(passes)} tilted pass(es), {sum(p.duration_s for p in passes):.1f} s lamp-on, for"
        f" {under.size} samples below D_req after the lanes; {int(unreachable.sum())} unreachable by light",
    )
    return ShadowPlan(passes=tuple(passes), unreachable=unreachable, notes=notes)
