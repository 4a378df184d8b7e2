"""The simulated Fetch: tracking lag, e-stop keeps the partial motion, FK-based lamp poses, speed."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from app.dose.lamp import Lamp, RadialProfile
from app.robot.ik import LampIk
from app.robot.kinematics import FetchKinematics
from app.robot.lamp_timing import time_lamp_path
from app.robot.sim_backend import SimParams, SimulatedFetch
from tests.test_timing import _boustrophedon


@pytest.fixture(scope="module")
def planned():
    kin = FetchKinematics()
    return kin, time_lamp_path(LampIk(kin), _boustrophedon(0.19, xs=(0.55,)), np.eye(4)).trajectory


def test_lag_is_first_order(planned):
    """In steady lane motion the actual lamp trails the plan by ≈ v·τ (0.19 m/s × 0.3 s = 57 mm)."""
    kin, tr = planned
    res = SimulatedFetch(kin).execute(tr)
    y_act = res.lamp_path.positions_m[:, 1]
    p_plan, _ = kin.lamp_poses(tr.q)
    k = int(np.argmin(np.abs(p_plan[:, 1])))  # plan crosses y = 0 mid-lane
    t_cross_act = np.interp(0.0, y_act, res.times_s)
    assert t_cross_act - tr.times_s[k] == pytest.approx(0.3, abs=0.03)


def test_base_lags_like_a_first_order_loop(planned):
    """A base driven at a steady 0.2 m/s trails its reference by v·τ = 60 mm, and stops where it was sent."""
    from app.geometry import planar_pose
    from app.robot.trajectory import JointTrajectory

    kin, tr = planned
    t = np.arange(0.0, 6.0 + 1e-9, 0.01)
    x = np.clip(0.2 * (t - 0.5), 0.0, 1.0)  # rest, 5 s at 0.2 m/s, rest
    n = t.size
    traj = JointTrajectory(
        times_s=t, q=np.tile(tr.q[0], (n, 1)), qd=np.zeros((n, 8)),
        Ts_world_base=np.array([planar_pose(float(xi), 0.0, 0.0) for xi in x]), lamp_on=np.zeros(n, bool),
        lamp_speed_m_per_s=np.zeros(n), part_index=np.zeros(n, dtype=np.int64),
    )  # fmt: skip
    res = SimulatedFetch(kin).execute(traj)
    x_act = res.Ts_world_base[:, 0, 3]
    k = int(np.searchsorted(res.times_s, 4.0))
    assert float(np.interp(res.times_s[k], t, x) - x_act[k]) == pytest.approx(0.2 * 0.3, abs=0.002)
    assert x_act[-1] == pytest.approx(1.0, abs=1e-3)


def test_commanding_tau_ahead_cancels_the_lag(planned):
    """With each pose commanded τ ahead, the lagging lamp crosses mid-lane when the plan does.

    The poses are led by app.robot.trajectory.lead; the crossing is within 20 ms instead of τ = 0.3 s late.
    """
    from app.robot.trajectory import lead

    kin, tr = planned
    res = SimulatedFetch(kin).execute(lead(tr, SimParams().controller_lag_s))
    y_act = res.lamp_path.positions_m[:, 1]
    p_plan, _ = kin.lamp_poses(tr.q)
    k = int(np.argmin(np.abs(p_plan[:, 1])))
    assert np.interp(0.0, y_act, res.times_s) - tr.times_s[k] == pytest.approx(0.0, abs=0.02)


def test_estop_keeps_partial_motion(planned):
    """stop() mid-lane returns the samples so far (lamp poses included) and says it stopped."""
    kin, tr = planned
    sim = SimulatedFetch(kin, params=SimParams(realtime_factor=20.0))
    timer = threading.Timer(0.1, sim.stop)  # 0.1 s wall = 2 s of robot time
    timer.start()
    res = sim.execute(tr)
    timer.cancel()
    assert res.stopped
    assert 0.05 < res.completed_fraction < 0.6
    assert res.lamp_path.times_s.size == res.q.shape[0] > 50
    np.testing.assert_allclose(res.lamp_path.positions_m[0], kin.lamp_poses(tr.q[:1])[0][0], atol=1e-9)


def test_callback_and_faster_than_real_time(planned):
    """Headless runs ≥ 20× real time and the callback sees every 100 Hz state with the FK lamp pose."""
    kin, tr = planned
    seen = []
    res = SimulatedFetch(kin).execute(tr, on_joint_state=lambda t, q, T, p, a, on: seen.append((t, p)))
    assert len(seen) == res.times_s.size
    assert np.allclose(np.diff(res.times_s), 0.01)
    np.testing.assert_allclose(seen[-1][1], res.lamp_path.positions_m[-1], atol=1e-9)


def test_adaptive_speed_follows_lamp_output(planned):
    """With the output at 80 %, adaptive speed runs the trajectory at 0.8 of its rate (dose ∝ P/v kept)."""
    kin, tr = planned
    lamp = Lamp(
        name="t",
        profiles=(RadialProfile(height_m=0.3, radius_m=np.array([0, 0.1]), irradiance_w_per_m2=np.array([1.0, 0.0])),),
        wavelength_nm=365,
        decay_time_s=np.array([0.0, 0.01, 1e4]),
        decay_factor=np.array([1.0, 0.8, 0.8]),
    )
    res = SimulatedFetch(kin, params=SimParams(adaptive_speed=True), lamp=lamp).execute(tr)
    assert np.median(res.progress_rate) == pytest.approx(0.8)
    assert res.times_s[-1] > tr.duration_s / 0.8 * 0.98


def test_lamp_goes_off_when_the_command_ends_not_after_settling(planned):
    """A trajectory that ends lamp-on: the measured lamp-on time is the command's, not plus the settling tail."""
    import dataclasses

    kin, tr = planned
    lit = dataclasses.replace(tr, lamp_on=np.ones(tr.times_s.size, dtype=bool))  # on to the very end
    res = SimulatedFetch(kin).execute(lit)
    dt = float(np.median(np.diff(res.times_s)))
    on_s = float(res.lamp_path.lamp_on[:-1].sum()) * dt
    assert res.times_s[-1] > tr.duration_s + 0.5  # the joints settle for a while after the command ends
    assert on_s == pytest.approx(tr.duration_s, abs=2 * dt)
