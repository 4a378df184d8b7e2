"""Shadow passes (issue 13): a tilted pass's dose at the box's foot against exact shadows; unreachable points shown."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest

from app.dose.accumulator import DoseAccumulator
from app.dose.irradiance import irradiance_w_per_m2
from app.dose.surface import SurfaceSamples
from app.dose.verdict import judge
from app.formats.lamp_files import load_lamp
from app.job.plan import JobPlan
from app.job.scene import Scene, load_scene
from app.planning.shadow_passes import plan_shadow_passes
from tests.exact_demo import exact_raycasting_scene

UP = np.array([0.0, 0.0, 1.0])


@pytest.fixture(scope="module")
def demo() -> Scene:
    """The demo scene as the head camera sees it, with its mesh occluder."""
    return load_scene("demo")


def _samples(points: np.ndarray) -> SurfaceSamples:
    return SurfaceSamples(points_m=points, normals=np.tile(UP, (len(points), 1)), area_m2=np.full(len(points), 2.5e-5))


def test_tilted_pass_at_box_foot_matches_exact_line_integral(demo: Scene) -> None:
    """A planned tilted pass's dose at the box's front foot (accumulator) is within 5 % of ∫E ds / v, exact shadows."""
    p = demo.demo.params  # type: ignore[attr-defined]
    z = demo.demo.table_top_z_m  # type: ignore[attr-defined]
    x_wall = p.box_xy_m[0] - p.box_size_m[0] / 2
    ys = np.linspace(p.box_xy_m[1] - 0.03, p.box_xy_m[1] + 0.03, 5)
    pts = np.array([[x_wall - d, y, z] for d in (0.01, 0.02) for y in ys])
    surf = _samples(pts)
    lamp = load_lamp("seed-flashlight")
    plan = plan_shadow_passes(lamp, surf, np.zeros(len(pts)), 79.7, occluder=demo.occluder, up=UP)
    assert plan.passes
    assert not np.any(plan.unreachable)
    first = plan.passes[0]
    assert first.waypoints.axes[0][2] > -0.95, "the pass is tilted"
    acc = DoseAccumulator(lamp, surf, occluder=demo.occluder)
    acc.add_path(first.lamp_path())
    # Truth: 1 mm steps along the pass, exact mesh shadows, the irradiance function without any occluder.
    rc = exact_raycasting_scene(demo)
    w = first.waypoints
    length = float(np.linalg.norm(w.positions_m[1] - w.positions_m[0]))
    n = int(np.ceil(length / 0.001))
    lamps = w.positions_m[0] + ((np.arange(n) + 0.5) / n)[:, None] * (w.positions_m[1] - w.positions_m[0])
    e = irradiance_w_per_m2(lamp, lamps, np.tile(w.axes[0], (n, 1)), pts, surf.normals)
    for k in range(len(pts)):
        o = pts[k] + 1e-6 * UP
        rays = np.hstack([np.tile(o, (n, 1)), lamps - o]).astype(np.float32)
        lit = ~(rc.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy() < 1.0)  # pyright: ignore[reportCallIssue]
        e[:, k] *= lit
    truth = e.sum(axis=0) * (length / n) / w.speed_m_per_s[0]
    served = np.isin(np.arange(len(pts)), first.served)
    assert np.all(truth[served] > 0)
    np.testing.assert_allclose(acc.dose_j_per_m2[served], truth[served], rtol=0.05)


def test_inside_of_mug_is_reported_unreachable_not_hidden(demo: Scene) -> None:
    """Samples on the mug's inner bottom get a pass or are unreachable by light, counted apart with their area."""
    p = demo.demo.params  # type: ignore[attr-defined]
    z = demo.demo.table_top_z_m + 0.008  # the mug's inner bottom
    mx, my = p.mug_xy_m
    a = np.linspace(0, 2 * np.pi, 8, endpoint=False)
    inner = np.c_[mx + 0.02 * np.cos(a), my + 0.02 * np.sin(a), np.full(8, z)]
    open_table = np.array([[0.55, 0.0, demo.demo.table_top_z_m]])  # type: ignore[attr-defined]
    surf = _samples(np.vstack([inner, open_table]))
    dose = np.r_[np.zeros(8), 100.0]
    plan = plan_shadow_passes(load_lamp("seed-flashlight"), surf, dose, 79.7, occluder=demo.occluder, up=UP)
    served = np.zeros(len(dose), dtype=bool)
    for sp in plan.passes:
        served[sp.served] = True
    # Every inner sample is either given a pass (seen through the opening from high up) or reported.
    assert np.all(plan.unreachable[:8] | served[:8])
    assert not plan.unreachable[8]
    lost = int(plan.unreachable[:8].sum())
    # At least one inner sample is seen by no lamp pose (the mug's wall hides it). From the start pose alone
    # ≥ 2 were (the inside behind the camera-side wall was unseen, counted solid); with the survey round the
    # table (app/job/scene.py DEMO_SURVEY_POSES) the inside is seen from every side: measured 1 of 8.
    assert lost >= 1, "the inner bottom near the wall is seen by no lamp pose (the wall hides it)"
    import dataclasses

    v = judge(dataclasses.replace(surf, unreachable=plan.unreachable), np.where(served, 100.0, dose), 79.7)
    assert v.passed
    assert v.to_dict()["unreachable_by_light_cells"] == lost
    assert v.unreachable_area_m2 == pytest.approx(lost * 2.5e-5)
    assert not judge(surf, np.where(served, 100.0, dose), 79.7).passed  # without the split they fail


def _arm_clear_of_objects_m(plan: JobPlan, demo: Scene) -> float:
    """Least distance [m] from the arm's link origins (elbow outwards) and the lamp to the demo's true objects.

    The objects are the scene's own meshes' boxes (the mug, the box and the table top); the motion is the whole
    job's, lamp off and on.
    """
    from app.robot.fetch import kinematics

    kin = kinematics()
    tr = plan.robot.trajectory
    idx = np.arange(0, tr.times_s.size, 5)
    truth = [demo.demo.object(n).bounds_m for n in ("mug", "box", "table_top")]  # type: ignore[attr-defined]
    least = np.inf
    for frame in ("elbow_flex_link", "forearm_roll_link", "wrist_flex_link", "wrist_roll_link", "gripper_link",
                  "uv_lamp_link"):  # fmt: skip
        T = np.einsum("tij,tjk->tik", tr.Ts_world_base[idx], kin.fk_batch(tr.q[idx], frame))
        p = T[:, :3, 3]
        for lo, hi in truth:
            gap = np.maximum(np.maximum(lo - p, p - hi), 0.0)
            least = min(least, float(np.linalg.norm(gap, axis=1).min()))
    return least


def test_demo_table_passes_executed_on_the_simulated_fetch(demo: Scene) -> None:
    """The demo table with its mug and box: PASS on its real surface, executed (shadow passes flown by the arm)."""
    import math

    from app.job import JobRequest, execute_job, plan_job
    from app.world.surface_helpers import auto_corners

    request = JobRequest(corners_world_m=auto_corners(demo.cloud), pathogen="ebola", reduction_percent=99.9)
    plan = plan_job(demo, request)
    assert any("shadow passes" in n for n in plan.notes)
    # The arm never enters the true objects (the scene's meshes, not the cloud's boxes the planner used): the
    # lamp-off moves between passes are checked too (unchecked they passed through the table: 0.0 m).
    assert _arm_clear_of_objects_m(plan, demo) > 0.03
    # Every pass flown once, where the base is anyway: the passes beside the lanes' first side before it drives
    # round the table's end, the others after the lanes on the second side — one change of side in the whole
    # job (each round used to add its own drive round the table: 3).
    tr = plan.robot.trajectory  # type: ignore[union-attr]
    x_m = tr.Ts_world_base[:, 0, 3]
    table_x_m = demo.demo.object("table_top").bounds_m[:, 0]  # type: ignore[attr-defined]
    side = np.where(x_m < table_x_m[0], -1, np.where(x_m > table_x_m[1], 1, 0))
    beside = side[side != 0]
    assert int(np.sum(beside[1:] != beside[:-1])) == 1
    lanes = len(plan.robot.parts)  # type: ignore[union-attr]
    starts = np.flatnonzero(np.diff(tr.lamp_on.astype(int)) == 1) + 1
    passes = [int(tr.part_index[i]) for i in starts if tr.part_index[i] >= lanes]
    assert len(passes) == len(set(passes))  # a part index of its own each
    result = execute_job(plan, time_scale=math.inf, scene=demo).wait()
    v = result.executed.surface_verdict
    assert v is not None
    assert v.passed, v.to_dict()
    assert v.min_dose_j_per_m2 >= plan.required_dose_j_per_m2
    lost = result.executed.surface.unreachable  # type: ignore[union-attr]
    # What no flyable pass lights is reported apart (its area in the verdict, the mask on the samples). On the
    # survey scan every real-surface sample of the demo table is now dosed: a pass the arm cannot fly is
    # re-planned with another geometry (the mug's inside is reported in the test above, with samples of its
    # own). From one pose the scan's blind space behind the objects was ~470 cm².
    assert lost is not None
    area_m2 = float(np.sum(result.executed.surface.area_m2[lost & result.executed.surface.region_mask]))  # type: ignore[union-attr]
    assert v.unreachable_area_m2 == pytest.approx(area_m2, abs=1e-9)
    assert v.unreachable_area_m2 < 0.002
    # The hold before each pass's lamp goes on (SETTLE_S) is short: the arm must still be where the pass starts
    # when the controller lags half as much again as the executor compensates (0.45 s against 0.3 s).
    from app.robot.fetch import kinematics
    from app.robot.sim_backend import SimParams, SimulatedFetch

    slow = SimulatedFetch(kinematics(), params=SimParams(controller_lag_s=0.45))
    lagged = execute_job(plan, time_scale=math.inf, scene=demo, backend=slow).wait().executed.surface_verdict
    assert lagged is not None
    assert lagged.passed, lagged.to_dict()
    assert lagged.min_dose_j_per_m2 >= plan.required_dose_j_per_m2


def test_shadow_passes_can_be_turned_off_and_the_shadows_then_fail(demo: Scene) -> None:
    """shadow_passes=False (CLI --no-shadow-passes, the app's checkbox): lanes only, object feet stay below D_req."""
    from app.job import JobRequest, plan_job
    from app.world.surface_helpers import auto_corners

    corners = auto_corners(demo.cloud)
    plan = plan_job(demo, JobRequest(corners_world_m=corners, reduction_percent=99.9, pathogen="ebola",
                                     shadow_passes=False))  # fmt: skip
    assert not any("shadow passes" in n for n in plan.notes)
    v = plan.predicted.surface_verdict
    assert v is not None
    assert not v.passed  # the feet of the mug and the box are in the lanes' shadow
    # The objects' feet and the scan's blind space behind them, counted dark (docs/world.md: ~560 cm²), not the
    # open table (0.65 m²).
    assert 0.002 < v.failing_area_m2 < 0.08
    assert plan.predicted.grid_verdict.passed  # the plane grid (no shadows) is covered by the lanes alone
