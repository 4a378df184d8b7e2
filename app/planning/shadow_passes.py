"""Shadow passes: tilted lamp passes that dose the points a straight-down plan leaves in an object's shadow.

Pure geometry and dose. Candidates are straight lamp lines beside the shadowed points, the lamp tilted towards
them from one azimuth at a standoff and elevation (axis fixed along a line), cut into short segments; each
segment's mean irradiance at every shadowed point comes from the one irradiance function with the occluder's
shadows. Dose is linear in the time spent on each segment, so a linear program (HiGHS) gives the least lamp
time that brings every point its deficit; a few of its lines are kept (each pass also costs a transfer), the
robot's check drops those the arm cannot fly, and each kept line is flown at its own speed per segment.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np
import numpy.typing as npt

from app.dose.irradiance import Occluder, irradiance_w_per_m2
from app.dose.lamp import Lamp
from app.dose.surface import SurfaceSamples
from app.lamp_path import LampPath, LampWaypoints
from app.world.obstacles import ObstacleBox

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


@dataclasses.dataclass(frozen=True, kw_only=True)
class ShadowPassParams:
    """How shadow passes are searched."""

    standoff_m: tuple[float, ...] = (0.18,)
    """Distances of the lamp from the aim point [m] (irradiance grows as 1/r²: close where clearance allows)."""
    elevations_rad: tuple[float, ...] = tuple(np.deg2rad([30.0, 50.0, 70.0, 90.0]))
    """Elevations of the lamp above the surface, seen from the aim point [rad]."""
    n_azimuths: int = 12
    """Azimuths tried around each aim point."""
    aim_cell_m: float = 0.08
    """The shadowed points are binned in cells this wide; each cell's centroid is an aim point [m]."""
    half_length_m: float = 0.14
    """A candidate line runs this far either side of its aim point [m]."""
    segment_m: float = 0.02
    """Length of the segments whose times the linear program sets [m]."""
    step_m: float = 0.004
    """Spacing of the lamp samples along a line for its integral [m] (the accumulator's sub-step)."""
    min_speed_m_per_s: float = 0.004
    """Slowest segment [m/s]."""
    max_speed_m_per_s: float = 0.25
    """Fastest segment [m/s]."""
    clearance_m: float = 0.06
    """Least distance from the lamp to an obstacle box [m]."""
    min_height_m: float = 0.08
    """Least height of the lamp above the aim point [m]."""
    pass_cost_s: float = 4.0
    """What one more pass costs besides its lamp time (its transfer) [s]: a line that saves less is dropped."""
    max_fly_rounds: int = 3
    """Linear programs re-solved after the robot's check dropped lines."""
    max_dwell_s: float = 10.0
    """A point whose deficit the best candidate segment would take longer than this to give counts as
    unreachable by light (lit faintly, through a slit or at grazing incidence) [s]."""


@dataclasses.dataclass(frozen=True, kw_only=True)
class ShadowPass:
    """One straight tilted pass, the lamp's axis fixed, a speed per segment."""

    waypoints: LampWaypoints
    """Waypoints along one line, one axis, each segment's speed."""
    served: npt.NDArray[np.int64]
    """Indices (into the surface) of the points this pass was planned for."""

    @property
    def duration_s(self) -> float:
        """Lamp-on time of the pass at its commanded speeds [s]."""
        seg = np.linalg.norm(np.diff(self.waypoints.positions_m, axis=0), axis=1)
        return float(np.sum(seg / self.waypoints.speed_m_per_s))

    def lamp_path(self, *, t0_s: float = 0.0, step_m: float = 0.004) -> LampPath:
        """The pass as a timed lamp path (each segment at its speed, no ramps: the Cartesian planner's model)."""
        w = self.waypoints
        pos, times = [w.positions_m[:1]], [np.array([t0_s])]
        t = t0_s
        for k in range(w.positions_m.shape[0] - 1):
            a, b = w.positions_m[k], w.positions_m[k + 1]
            n = max(1, int(np.ceil(np.linalg.norm(b - a) / step_m)))
            u = np.linspace(0.0, 1.0, n + 1)[1:]
            pos.append(a + u[:, None] * (b - a))
            times.append(t + u * float(np.linalg.norm(b - a) / w.speed_m_per_s[k]))
            t = float(times[-1][-1])
        p = np.vstack(pos)
        return LampPath(times_s=np.concatenate(times), positions_m=p, axes=np.tile(w.axes[0], (p.shape[0], 1)))


@dataclasses.dataclass(frozen=True, kw_only=True)
class ShadowPlan:
    """The passes and what no pass can light."""

    passes: tuple[ShadowPass, ...]
    unreachable: BoolArray
    """Samples that no flyable candidate lamp pose lights (e.g. inside a mug), shape (N,)."""
    notes: tuple[str, ...] = ()

    @property
    def duration_s(self) -> float:
        """Lamp-on time of all passes [s]."""
        return float(sum(p.duration_s for p in self.passes))


@dataclasses.dataclass(frozen=True, kw_only=True)
class _Line:
    """A candidate: samples along one line, one axis, cut into segments."""

    start_m: FloatArray
    direction: FloatArray
    """Unit direction along the line."""
    axis: FloatArray
    seg_edges_m: FloatArray
    """Arc length of the segments' edges from ``start_m``, shape (K+1,) [m]."""
    first_var: int
    """Index of this line's first segment among all segments."""


def _aim_points(points_m: FloatArray, cell_m: float) -> FloatArray:
    """Centroids of the points in each occupied cell of a grid of ``cell_m`` (x, y), in a fixed order."""
    ij = np.floor(points_m[:, :2] / cell_m).astype(np.int64)
    keys, inv = np.unique(ij, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    out = np.zeros((keys.shape[0], 3))
    np.add.at(out, inv, points_m)
    return out / np.bincount(inv, minlength=keys.shape[0])[:, None]


def _clear(positions_m: FloatArray, boxes: list[ObstacleBox], clearance_m: float) -> BoolArray:
    """Which positions are at least ``clearance_m`` from every box, shape (S,)."""
    ok = np.ones(positions_m.shape[0], dtype=bool)
    for b in boxes:
        gap = np.maximum(np.abs(positions_m - b.center_m) - b.size_m / 2, 0.0)
        ok &= np.linalg.norm(gap, axis=1) >= clearance_m
    return ok


def _runs(ok: BoolArray) -> list[tuple[int, int]]:
    """Maximal runs [i, j) of True."""
    d = np.diff(np.concatenate([[0], ok.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist(), strict=True))


def _candidate_lines(
    aims: FloatArray,
    up: FloatArray,
    prm: ShadowPassParams,
    boxes: list[ObstacleBox],
    reachable: Callable[[FloatArray, FloatArray], BoolArray] | None,
) -> list[tuple[FloatArray, FloatArray, FloatArray]]:
    """(start, end, axis) of every candidate line: the valid runs (height, clearance, reach) of each sample line."""
    e1 = np.cross(up, [1.0, 0.0, 0.0] if abs(up[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(up, e1)
    n = int(np.ceil(2 * prm.half_length_m / prm.step_m))
    s = (np.arange(n + 1) / n - 0.5) * 2 * prm.half_length_m
    min_len = 2 * prm.segment_m
    out = []
    for c in aims:
        for r in prm.standoff_m:
            for beta in prm.elevations_rad:
                for phi in np.linspace(0.0, 2 * np.pi, prm.n_azimuths, endpoint=False):
                    toward = np.cos(phi) * e1 + np.sin(phi) * e2
                    across = np.cross(up, toward)
                    lamp_c = c + r * (np.cos(beta) * toward + np.sin(beta) * up)
                    axis = (c - lamp_c) / r
                    pos = lamp_c + s[:, None] * across
                    ok = (pos - c) @ up >= prm.min_height_m
                    ok &= _clear(pos, boxes, prm.clearance_m)
                    if reachable is not None and np.any(ok):
                        ok &= reachable(pos, np.tile(axis, (pos.shape[0], 1)))
                    for i, j in _runs(ok):
                        if s[j - 1] - s[i] >= min_len:
                            out.append((pos[i], pos[j - 1], axis))
    return out


def _rates(
    lamp: Lamp, lines: list[_Line], pts: FloatArray, nrm: FloatArray, occluder: Occluder | None, step_m: float
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64], FloatArray]:
    """Mean irradiance of each segment at each point [W/m²], as sparse (point, segment, value) triplets."""
    rows, cols, vals = [], [], []
    for ln in lines:
        edges = ln.seg_edges_m
        n = max(1, int(np.ceil((edges[-1] - edges[0]) / step_m)))
        s = edges[0] + (np.arange(n) + 0.5) * (edges[-1] - edges[0]) / n
        pos = ln.start_m + s[:, None] * ln.direction
        axes = np.tile(ln.axis, (n, 1))
        e = irradiance_w_per_m2(lamp, pos, axes, pts, nrm)  # unshadowed first: only lit pairs are ray cast
        lit = np.flatnonzero(np.any(e > 0, axis=0))
        if lit.size == 0:
            continue
        live = np.flatnonzero(np.any(e[:, lit] > 0, axis=1))
        e_lit = np.zeros((n, lit.size))
        e_lit[live] = irradiance_w_per_m2(lamp, pos[live], axes[live], pts[lit], nrm[lit], occluder=occluder)
        seg = np.clip(np.searchsorted(edges, s, side="right") - 1, 0, edges.size - 2)
        per_seg = np.zeros((edges.size - 1, lit.size))
        np.add.at(per_seg, seg, e_lit)
        per_seg /= np.bincount(seg, minlength=edges.size - 1)[:, None]
        k, i = np.nonzero(per_seg > 0)
        rows.append(lit[i])
        cols.append(ln.first_var + k)
        vals.append(per_seg[k, i])
    if not rows:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0)
    return np.concatenate(rows), np.concatenate(cols), np.concatenate(vals)


def _solve(
    rate: object, hi_s: FloatArray, *, shortfall_cost_s: float, pass_cost_s: float = 0.0,
    owner: npt.NDArray[np.int64] | None = None,
) -> tuple[FloatArray, FloatArray] | None:  # fmt: skip
    """Min Σt (+ pass_cost·Σy) + W·Σu s.t. rate·t + u ≥ 1, 0 ≤ t ≤ hi (≤ hi·y of t's line), u ≥ 0.

    The rows of ``rate`` are already divided by each point's need. With ``owner`` (each segment's line) a
    mixed-integer programme: y_j ∈ {0, 1} says whether line j is flown at all.

    Returns:
        The segment times [s] and the points' shortfalls (fractions of their need), or None.
    """
    import scipy.sparse as sp
    from scipy.optimize import Bounds, LinearConstraint, milp

    n_pts, n_var = rate.shape  # type: ignore[attr-defined]
    n_lines = 0 if owner is None else int(owner.max()) + 1
    cost = np.concatenate([np.ones(n_var), np.full(n_pts, shortfall_cost_s), np.full(n_lines, pass_cost_s)])
    blocks = [sp.hstack([rate, sp.identity(n_pts), sp.csr_matrix((n_pts, n_lines))])]  # type: ignore[list-item]
    lo_c, hi_c = [np.ones(n_pts)], [np.full(n_pts, np.inf)]
    if owner is not None:  # t_k − hi_k·y_line(k) ≤ 0
        link = sp.csr_matrix((-hi_s, (np.arange(n_var), owner)), shape=(n_var, n_lines))
        blocks.append(sp.hstack([sp.identity(n_var), sp.csr_matrix((n_var, n_pts)), link]))
        lo_c.append(np.full(n_var, -np.inf))
        hi_c.append(np.zeros(n_var))
    upper = np.concatenate([hi_s, np.ones(n_pts), np.ones(n_lines)])
    integrality = np.concatenate([np.zeros(n_var + n_pts), np.ones(n_lines)])
    res = milp(cost, constraints=LinearConstraint(sp.vstack(blocks, format="csr"), np.concatenate(lo_c),
                                                  np.concatenate(hi_c)),
               bounds=Bounds(np.zeros(cost.size), upper), integrality=integrality,
               options={"node_limit": 2000, "mip_rel_gap": 0.02})  # fmt: skip
    if res.x is None:
        return None
    return res.x[:n_var], res.x[n_var : n_var + n_pts]


def _segmented(
    raw: list[tuple[FloatArray, FloatArray, FloatArray]], segment_m: float
) -> tuple[list[_Line], npt.NDArray[np.int64], FloatArray]:
    """The candidate lines cut into segments; each segment's line and length [m]."""
    lines: list[_Line] = []
    n_var = 0
    for a, b, axis in raw:
        length = float(np.linalg.norm(b - a))
        k = max(1, round(length / segment_m))
        lines.append(_Line(start_m=a, direction=(b - a) / length, axis=axis,
                           seg_edges_m=np.linspace(0, length, k + 1), first_var=n_var))  # fmt: skip
        n_var += k
    if not lines:
        return lines, np.zeros(0, np.int64), np.zeros(0)
    owner = np.concatenate([np.full(ln.seg_edges_m.size - 1, j, dtype=np.int64) for j, ln in enumerate(lines)])
    return lines, owner, np.concatenate([np.diff(ln.seg_edges_m) for ln in lines])


def _flyable(
    rate: object,
    hi_s: FloatArray,
    lines: list[_Line],
    owner: npt.NDArray[np.int64],
    prm: ShadowPassParams,
    fly: Callable[[LampWaypoints], bool] | None,
) -> tuple[set[int], int]:
    """The lines the programme picks, checked by the robot (failures dropped and the programme re-solved).

    Returns the lines that fly and how many the robot refused.
    """
    allowed = np.ones(len(lines), dtype=bool)
    verified: set[int] = set()
    dropped = 0
    for _ in range(prm.max_fly_rounds):
        cols_ok = np.flatnonzero(allowed[owner])
        if cols_ok.size == 0:
            break
        ids = np.unique(owner[cols_ok])
        sol = _solve(rate[:, cols_ok], hi_s[cols_ok], shortfall_cost_s=prm.max_dwell_s,  # type: ignore[index]
                     pass_cost_s=prm.pass_cost_s, owner=np.searchsorted(ids, owner[cols_ok]))  # fmt: skip
        if sol is None:
            break
        used = {int(j) for j in np.unique(owner[cols_ok[sol[0] > 1e-4]])} - verified
        if not used:
            break
        for j in sorted(used):
            full = _waypoints(lines[j], None, np.full(lines[j].seg_edges_m.size - 1, prm.max_speed_m_per_s))
            if fly is None or fly(full):
                verified.add(j)
            else:
                allowed[j] = False
                dropped += 1
    return verified, dropped


def plan_shadow_passes(
    lamp: Lamp,
    surface: SurfaceSamples,
    dose_j_per_m2: FloatArray,
    required_dose_j_per_m2: float,
    *,
    occluder: Occluder | None,
    up: FloatArray,
    boxes: list[ObstacleBox] = (),  # type: ignore[assignment]
    margin: float = 1.1,
    params: ShadowPassParams | None = None,
    reachable: Callable[[FloatArray, FloatArray], BoolArray] | None = None,
    fly: Callable[[LampWaypoints], bool] | None = None,
) -> ShadowPlan:
    """Tilted passes bringing every region sample below D_req to ≥ D_req × margin where a flyable pose can.

    Candidate lines around aim points (centroids of the under-dosed samples binned in ``aim_cell_m`` cells)
    at every standoff, elevation and azimuth, kept where the lamp is high enough, clear of the boxes and (by
    ``reachable``) maybe in the arm's reach; the linear program picks segment times; the lines it uses are
    checked by ``fly`` (the robot's IK and collision test; a failing line is dropped and the programme
    solved again); lines that save less than ``pass_cost_s`` are dropped last. Samples that no remaining
    line lights at all are unreachable by light (as are those ``surface`` marks so).

    Args:
        lamp: The lamp model.
        surface: The samples (their region mask is the verdict's).
        dose_j_per_m2: The dose the plan already gives each sample, shape (N,).
        required_dose_j_per_m2: D_req.
        occluder: The world model's shadow test.
        up: The surface's normal (the marked plane's), shape (3,).
        boxes: Obstacles the lamp keeps ``clearance_m`` from.
        margin: Passes aim at D_req × margin (more than the lanes' 1.05: a pass's dose lies in penumbrae, where
            the accumulator's sub-steps and this search's line samples differ by a few percent).
        params: Search settings.
        reachable: ``reachable(positions (S, 3), axes (S, 3)) -> (S,)``: a quick, optimistic reach test.
        fly: ``fly(waypoints) -> bool``: whether the robot can fly a pass (None: every pass).
    """
    import scipy.sparse as sp

    prm = params or ShadowPassParams()
    up = np.asarray(up, dtype=np.float64) / np.linalg.norm(up)
    dose = np.asarray(dose_j_per_m2, dtype=np.float64)
    known = np.zeros(surface.count, dtype=bool) if surface.unreachable is None else surface.unreachable
    under = np.flatnonzero(surface.region_mask & (dose < required_dose_j_per_m2) & ~known)
    unreachable = known.copy()
    if under.size == 0:
        return ShadowPlan(passes=(), unreachable=unreachable)
    pts, nrm = surface.points_m[under], surface.normals[under]
    need = required_dose_j_per_m2 * margin - dose[under]
    raw = _candidate_lines(_aim_points(pts, prm.aim_cell_m), up, prm, list(boxes), reachable)
    lines, owner, length_m = _segmented(raw, prm.segment_m)
    n_var = length_m.size
    rows, cols, vals = _rates(lamp, lines, pts, nrm, occluder, prm.step_m)
    # A point lit only faintly by every candidate (through a slit, at grazing incidence) would hold the lamp
    # for minutes: it counts as unreachable by light, and the programme does not chase it.
    best = np.zeros(under.size)
    np.maximum.at(best, rows, vals)
    faint = need > best * prm.max_dwell_s
    keep = ~faint[rows]
    rows, cols, vals = rows[keep], cols[keep], vals[keep]
    rate = sp.csr_matrix((vals / need[rows], (rows, cols)), shape=(under.size, n_var))
    rate = rate.tocsc()
    hi_all = length_m / prm.min_speed_m_per_s
    verified, dropped = _flyable(rate, hi_all, lines, owner, prm, fly)
    # The flown set: every pass more must save more lamp time than it costs (its transfer).
    chosen = np.array(sorted(verified), dtype=np.int64)
    passes: list[ShadowPass] = []
    short = 0
    lit_any = np.zeros(under.size, dtype=bool)
    if chosen.size:
        cols = np.flatnonzero(np.isin(owner, chosen))
        sub = rate[:, cols]
        lit_any[np.unique(sub.nonzero()[0])] = True
        sol = _solve(sub, hi_all[cols], shortfall_cost_s=prm.max_dwell_s, pass_cost_s=prm.pass_cost_s,
                     owner=np.searchsorted(chosen, owner[cols]))  # fmt: skip
        if sol is not None:
            t = np.zeros(n_var)
            t[cols] = sol[0]
            # Lit, but only so faintly by the poses the arm can fly that its deficit would cost more than
            # max_dwell_s of lamp time: unreachable by light as well (counted in the note).
            short_mask = lit_any & (sol[1] > 1e-6)
            short = int(np.sum(short_mask))
            lit_any &= ~short_mask
            passes = _passes(t, rate, lines, chosen, length_m, prm, under)
    unreachable[under[~lit_any]] = True
    n_faint = int(np.sum(faint))
    notes = (
        f"shadow passes: {len(passes)} tilted pass(es), {sum(p.duration_s for p in passes):.1f} s lamp-on, for"
        f" {under.size} samples below D_req after the lanes ({len(lines)} candidate lines, {dropped} the robot"
        f" cannot fly); {int(unreachable.sum())} unreachable by light"
        + (f" ({n_faint} of them lit only faintly: > {prm.max_dwell_s:.0f} s at the best pose)" if n_faint else "")
        + (f" ({short} lit only faintly by the poses the arm can fly)" if short else ""),
    )
    return ShadowPlan(passes=tuple(passes), unreachable=unreachable, notes=notes)


def _passes(
    t: FloatArray,
    rate: object,
    lines: list[_Line],
    chosen: npt.NDArray[np.int64],
    length_m: FloatArray,
    prm: ShadowPassParams,
    under: npt.NDArray[np.int64],
) -> list[ShadowPass]:
    """The chosen lines trimmed to the segments the programme uses (gaps at the top speed), each at its speeds."""
    out = []
    for j in chosen:
        ln = lines[j]
        segs = np.arange(ln.first_var, ln.first_var + ln.seg_edges_m.size - 1)
        on = np.flatnonzero(t[segs] > 1e-4)
        if on.size == 0:
            continue
        segs = segs[on.min() : on.max() + 1]
        v = np.clip(length_m[segs] / np.maximum(t[segs], 1e-12), prm.min_speed_m_per_s, prm.max_speed_m_per_s)
        served = np.unique(rate[:, segs].nonzero()[0])  # type: ignore[index]
        rng = (int(segs[0] - ln.first_var), int(segs[-1] - ln.first_var) + 1)
        out.append(ShadowPass(waypoints=_waypoints(ln, rng, v), served=under[served]))
    return out


def _waypoints(line: _Line, rng: tuple[int, int] | None, speeds_m_per_s: FloatArray) -> LampWaypoints:
    """The segments rng[0] … rng[1]−1 of a line (None: all) as waypoints at the given speeds."""
    s = line.seg_edges_m if rng is None else line.seg_edges_m[rng[0] : rng[1] + 1]
    pos = line.start_m + s[:, None] * line.direction
    return LampWaypoints(positions_m=pos, axes=np.tile(line.axis, (s.size, 1)),
                         speed_m_per_s=np.asarray(speeds_m_per_s, dtype=np.float64),
                         on_surface=np.ones(s.size - 1, dtype=bool))  # fmt: skip
