"""Lamp-path IK: damped least squares on Pinocchio for torso + 7 arm joints, roll about the lamp axis free."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Literal

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from app.exceptions import InputError, UnreachableError
from app.robot.kinematics import INITIAL_POSE, LAMP_FRAME, PLANNER_JOINTS, FetchKinematics

FloatArray = npt.NDArray[np.float64]
Reason = Literal["ok", "reach", "joint_limit", "collision"]


@dataclasses.dataclass(frozen=True, kw_only=True)
class IkParams:
    """Solver settings of the damped-least-squares lamp IK."""

    position_tol_m: float = 1e-4
    """Converged when the lamp face is this close to the target [m] (the requirement is 1 mm)."""
    axis_tol_rad: float = 1e-3
    """… and the optical axis this close to the target axis [rad] (the requirement is 0.5° = 8.7e-3 rad)."""
    max_iterations: int = 40
    """Iterations per warm-started waypoint."""
    cold_iterations: int = 150
    """Iterations per seed when starting cold (first waypoint, or after a failure)."""
    damping: float = 1e-3
    """DLS damping λ [m]; small, because the targets are reachable most of the time."""
    axis_weight_m: float = 0.3
    """Length that converts an axis error [rad] into a position-like error [m] in the stacked task."""
    posture_gain: float = 0.3
    """Null-space pull of the limited joints towards mid-range on a cold start (lamp roll, torso, elbow free)."""
    path_posture_gain: float = 0.01
    """The same pull along a warm-started path: small, and applied the same number of times per waypoint,
    so the null-space drift is smooth along the path (a jagged q(s) would force the timing to slow down)."""
    settle_iterations: int = 60
    """After a cold start converges, this many more iterations let the null space settle at mid-range, so the
    warm-started path that follows starts without a fast reconfiguration."""
    min_path_iterations: int = 2
    """Iterations done at every warm-started waypoint even if it converges earlier (uniform drift)."""
    max_step: float = 0.35
    """Largest joint step per iteration [rad or m-equivalent]."""
    limit_margin: float = 1e-3
    """Joints stay this far inside their position limits [rad, m]."""
    n_random_seeds: int = 12
    """Extra random seeds tried on a cold start."""
    lock_torso_on_path: bool = False
    """Along a warm-started path the torso stays at the height found for the path's first waypoint (it is slow,
    0.1 m/s, and moving it mid-lane would cap the lamp speed); it moves freely on cold starts."""
    torso_weight: float = 0.15
    """Relative step weight of the torso in the weighted DLS (the torso is slow, 0.1 m/s: prefer the arm)."""

    def __post_init__(self) -> None:
        for name in ("position_tol_m", "axis_tol_rad", "damping", "axis_weight_m", "max_step"):
            if not getattr(self, name) > 0:
                raise InputError(f"IkParams.{name} = {getattr(self, name)}; must be > 0")
        if self.max_iterations < 1 or self.cold_iterations < 1 or self.n_random_seeds < 0:
            raise InputError("IkParams iteration and seed counts must be ≥ 1 (seeds ≥ 0)")


@dataclasses.dataclass(frozen=True, kw_only=True)
class IkResult:
    """Per-waypoint IK outcome. Failed waypoints keep the best q found and say why they failed."""

    q: FloatArray
    """Joint solution per waypoint in PLANNER_JOINTS order, shape (W, 8) [m, rad]."""
    success: npt.NDArray[np.bool_]
    """Whether each waypoint met the tolerances, within limits and collision-free, shape (W,)."""
    reason: tuple[Reason, ...]
    """'ok', or why it failed: 'reach' (out of the workspace), 'joint_limit', 'collision'."""
    position_error_m: FloatArray
    """Distance from the lamp face to the target, shape (W,) [m]."""
    axis_error_rad: FloatArray
    """Angle between the lamp axis and the target axis, shape (W,) [rad]."""

    @property
    def reachable_fraction(self) -> float:
        """Fraction of waypoints solved."""
        return float(np.mean(self.success)) if self.success.size else 1.0

    def failures(self) -> dict[str, list[int]]:
        """Failed waypoint indices grouped by reason."""
        out: dict[str, list[int]] = {}
        for i, r in enumerate(self.reason):
            if r != "ok":
                out.setdefault(r, []).append(i)
        return out

    def summary(self) -> str:
        """One line: how much is reachable, and which waypoints fail for which reason."""
        parts = [f"{len(v)} by {k} (first at waypoint {v[0]})" for k, v in self.failures().items()]
        head = f"{100 * self.reachable_fraction:.1f} % of {self.success.size} lamp waypoints reachable"
        return head + ("; unreachable: " + ", ".join(parts) if parts else "")

    def raise_if_failed(self, what: str = "lamp path") -> None:
        """Raise UnreachableError naming the failing waypoints and reasons, if any failed."""
        if not np.all(self.success):
            raise UnreachableError(f"{what}: {self.summary()}")


class LampIk:
    """Damped-least-squares IK of the lamp frame (position + optical axis) on a reduced Pinocchio model."""

    def __init__(
        self,
        kin: FetchKinematics,
        *,
        params: IkParams | None = None,
        collision: Callable[[FloatArray], bool] | None = None,
    ) -> None:
        """Build the reduced model (planner joints only).

        Args:
            kin: The robot's kinematics.
            params: Solver settings.
            collision: Optional ``in_collision(q (8,)) -> bool``; a colliding solution fails with 'collision'.
        """
        self.kin = kin
        self.params = params or IkParams()
        self.collision = collision
        model = kin.model
        lock = [j for j in range(1, model.njoints) if model.names[j] not in PLANNER_JOINTS]
        self.model = pin.buildReducedModel(model, lock, kin.pin_q(np.zeros(kin.nq)))
        self.data = self.model.createData()
        self.fid = self.model.getFrameId(LAMP_FRAME)
        jids = [self.model.getJointId(j) for j in PLANNER_JOINTS]
        self._iq = np.array([self.model.idx_qs[j] for j in jids])
        self._iv = np.array([self.model.idx_vs[j] for j in jids])
        self._cont = kin.continuous.copy()
        self._lim = ~self._cont
        m = self.params.limit_margin
        self._lo = np.where(self._cont, -np.inf, kin.lower + m)
        self._hi = np.where(self._cont, np.inf, kin.upper - m)
        lo_f = np.where(self._cont, 0.0, kin.lower)
        hi_f = np.where(self._cont, 1.0, kin.upper)
        self._mid = np.where(self._cont, 0.0, 0.5 * (lo_f + hi_f))
        rng = hi_f - lo_f
        self._posture_w = np.where(self._cont, 0.0, 1.0 / rng**2)
        self._qbuf = pin.neutral(self.model)
        self._barrier_m = np.where(self._cont, 0.0, 0.1 * rng)
        self._joint_w = np.ones(8)
        self._joint_w[0] = self.params.torso_weight
        self._init_reach_model()

    def _init_reach_model(self) -> None:
        """Geometry for the quick 'beyond reach' test: shoulder-lift centres and the arm's stretched length."""
        m = self.kin.model
        jp = {m.names[j]: m.jointPlacements[j].translation for j in range(1, m.njoints)}
        lamp_frame = m.frames[self.kin.lamp_frame_id]
        # The lamp axis (= wrist-roll x) passes through the wrist-flex centre: that centre sits this far behind
        # the face.
        gripper = m.frames[m.getFrameId("gripper_link")]
        self._wrist_to_face_m = float(jp["wrist_roll_joint"][0] + gripper.placement.translation[0]) + float(
            (gripper.placement.inverse() * lamp_frame.placement).translation[0]
        )
        self._arm_length_m = float(
            sum(np.linalg.norm(jp[j]) for j in ("upperarm_roll_joint", "elbow_flex_joint", "forearm_roll_joint"))
            + np.linalg.norm(jp["wrist_flex_joint"])
        )
        torso = np.linspace(self.kin.lower[0], self.kin.upper[0], 8)
        pan = np.linspace(self.kin.lower[1], self.kin.upper[1], 25)
        base = jp["torso_lift_joint"] + jp["shoulder_pan_joint"]
        off = jp["shoulder_lift_joint"]
        T, P = np.meshgrid(torso, pan, indexing="ij")
        self._shoulders = np.stack(
            [
                base[0] + off[0] * np.cos(P) - off[1] * np.sin(P),
                base[1] + off[0] * np.sin(P) + off[1] * np.cos(P),
                base[2] + off[2] + T,
            ],
            axis=-1,
        ).reshape(-1, 3)

    def beyond_reach(self, position_m: FloatArray, axis: FloatArray) -> bool:
        """True when the wrist centre the target needs is farther from every shoulder position than the arm's length."""
        wrist = position_m - axis * self._wrist_to_face_m
        d = np.linalg.norm(self._shoulders - wrist, axis=1).min()
        return bool(d > self._arm_length_m)

    def _pin_q(self, q: FloatArray) -> FloatArray:
        out = self._qbuf
        c = self._cont
        out[self._iq[~c]] = q[~c]
        out[self._iq[c]] = np.cos(q[c])
        out[self._iq[c] + 1] = np.sin(q[c])
        return out

    def lamp_pose(self, q: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Lamp face centre (3,) and axis (3,) in the base frame."""
        pin.forwardKinematics(self.model, self.data, self._pin_q(q))
        T = pin.updateFramePlacement(self.model, self.data, self.fid)
        return T.translation.copy(), T.rotation[:, 2].copy()

    def _iterate(
        self,
        q: FloatArray,
        p_t: FloatArray,
        a_t: FloatArray,
        n_iter: int,
        *,
        warm: bool = False,
        settle: bool = False,
        lock_torso: bool = False,
    ) -> tuple[FloatArray, float, float, bool]:
        """Run DLS from q. Returns q, position error [m], axis error [rad], whether a limit blocked the task."""
        prm = self.params
        w = prm.axis_weight_m
        q = q.copy()
        blocked = False
        err_p = err_a = np.inf
        history: list[float] = []
        gain = prm.path_posture_gain if warm else prm.posture_gain
        n_min = n_iter if settle else (prm.min_path_iterations if warm else 0)
        for it in range(n_iter):
            J6 = pin.computeFrameJacobian(self.model, self.data, self._pin_q(q), self.fid, pin.LOCAL_WORLD_ALIGNED)
            T = self.data.oMf[self.fid]
            R = T.rotation
            e_p = p_t - T.translation
            z = R[:, 2]
            c = np.array([z[1] * a_t[2] - z[2] * a_t[1], z[2] * a_t[0] - z[0] * a_t[2], z[0] * a_t[1] - z[1] * a_t[0]])
            s = float(np.sqrt(c @ c))
            ang = float(np.arctan2(s, float(z @ a_t)))
            err_p, err_a = float(np.sqrt(e_p @ e_p)), ang
            if it >= n_min and err_p < prm.position_tol_m and err_a < prm.axis_tol_rad:
                return q, err_p, err_a, False
            history.append(err_p + w * err_a)
            if not math.isfinite(history[-1]):
                break  # a non-finite configuration: no step can recover it
            if not settle and it >= 12 and history[-1] > 0.97 * history[-11]:
                break  # stalled (out of reach or against a limit): stop early, the caller classifies it
            rot_err = c * (ang / s) if s > 1e-12 else (R[:, 0] * ang if ang > 1.0 else np.zeros(3))
            J = J6[:, self._iv]
            B = R[:, :2].T  # rows: lamp x and y; rotation about lamp z is free
            A = np.vstack([J[:3], w * (B @ J[3:])])
            b = np.concatenate([e_p, w * (B @ rot_err)])
            free = np.ones(8, dtype=bool)
            if lock_torso:
                free[0] = False
            dq, blocked = self._clamped_step(q, A, b, gain, free)
            q = np.clip(q + dq * free, self._lo, self._hi)
        return q, err_p, err_a, blocked

    def _clamped_step(
        self, q: FloatArray, A: FloatArray, b: FloatArray, gain: float, free: npt.NDArray[np.bool_]
    ) -> tuple[FloatArray, bool]:
        """One weighted DLS step for the task A dq = b plus a posture pull, clamping joints that would pass a limit.

        ``free`` (the joints allowed to move) is updated in place. Returns dq and whether a limit was hit.
        """
        prm = self.params
        lam2 = prm.damping**2
        dq = np.zeros(8)
        hit_any = False
        for _pass in range(3):
            d = self._joint_w * free  # weighted, clamped columns: dq = D (A D)^+ b
            Af = A * d
            G = Af @ Af.T + lam2 * np.eye(5)
            Ainv = Af.T @ np.linalg.inv(G)
            dq = d * (Ainv @ b)
            # Pull to mid-range, much harder near a limit (a barrier): clamping at a limit kinks q(s).
            near = np.minimum(q - self._lo, self._hi - q)
            barrier = 1.0 + (self._barrier_m / np.maximum(near, 1e-3)) ** 2
            posture = gain * self._posture_w * barrier * (self._mid - q) * free
            dq += posture - d * (Ainv @ (A @ posture))
            step = np.max(np.abs(dq))
            if step > prm.max_step:
                dq *= prm.max_step / step
            q_new = q + dq
            hit = self._lim & free & ((q_new < self._lo) | (q_new > self._hi))
            if not np.any(hit):
                break
            hit_any = True
            free &= ~hit  # clamp the joints that hit a limit and re-solve with the others
        return dq, hit_any

    def _seeds(self, q_warm: FloatArray | None) -> list[FloatArray]:
        seeds = [] if q_warm is None else [q_warm]
        seeds.append(np.asarray(INITIAL_POSE, dtype=np.float64))
        rng = np.random.default_rng(0)
        lo = np.where(self._cont, -np.pi, self.kin.lower)
        hi = np.where(self._cont, np.pi, self.kin.upper)
        seeds += list(rng.uniform(lo, hi, size=(self.params.n_random_seeds, 8)))
        return seeds

    def solve_one(
        self, position_m: npt.ArrayLike, axis: npt.ArrayLike, q_warm: FloatArray | None = None, *, cold: bool = False
    ) -> tuple[FloatArray, Reason, float, float]:
        """Solve one lamp target (base frame). Returns q (8,), reason, position error [m], axis error [rad]."""
        p_t = np.asarray(position_m, dtype=np.float64).reshape(3)
        a_t = np.asarray(axis, dtype=np.float64).reshape(3)
        if not (np.all(np.isfinite(p_t)) and np.all(np.isfinite(a_t)) and np.linalg.norm(a_t) > 0):
            raise InputError(f"lamp target {p_t.tolist()} along {a_t.tolist()} is not finite: nothing to solve")
        a_t = a_t / np.linalg.norm(a_t)
        prm = self.params
        if self.beyond_reach(p_t, a_t):
            q0 = np.asarray(INITIAL_POSE if q_warm is None else q_warm, dtype=np.float64)
            p0, a0 = self.lamp_pose(q0)
            return q0, "reach", float(np.linalg.norm(p0 - p_t)), float(np.arccos(np.clip(a0 @ a_t, -1, 1)))
        best: tuple[FloatArray, float, float, bool] | None = None
        seeds = [q_warm] if (q_warm is not None and not cold) else self._seeds(q_warm)
        n_iter = prm.max_iterations if len(seeds) == 1 else prm.cold_iterations
        if len(seeds) == 1 and prm.lock_torso_on_path:
            q, ep, ea, _ = self._iterate(
                np.asarray(seeds[0], dtype=np.float64), p_t, a_t, n_iter, warm=True, lock_torso=True
            )
            if ep < prm.position_tol_m and ea < prm.axis_tol_rad and not (self.collision and self.collision(q)):
                return q, "ok", ep, ea
        for seed in seeds:
            q, ep, ea, blocked = self._iterate(
                np.asarray(seed, dtype=np.float64), p_t, a_t, n_iter, warm=len(seeds) == 1
            )
            ok = ep < prm.position_tol_m and ea < prm.axis_tol_rad
            if ok and self.collision is not None and self.collision(q):
                if best is None or best[1] > ep:
                    best = (q, ep, ea, True)
                continue
            if ok:
                if len(seeds) > 1:
                    q, ep, ea = self._settle(q, ep, ea, p_t, a_t)
                return q, "ok", ep, ea
            if best is None or ep + w_axis(ea, prm) < best[1] + w_axis(best[2], prm):
                best = (q, ep, ea, blocked)
        if len(seeds) == 1:  # a warm start failed: try cold before giving up
            return self.solve_one(p_t, a_t, q_warm, cold=True)
        hom = self._homotopy(p_t, a_t)
        if hom is not None:
            return hom
        assert best is not None
        return self._failure(*best)

    def _settle(
        self, q: FloatArray, ep: float, ea: float, p_t: FloatArray, a_t: FloatArray
    ) -> tuple[FloatArray, float, float]:
        """Polish a cold-start solution with the settle iterations; keep the result if it is still in tolerance."""
        prm = self.params
        q2, ep2, ea2, _ = self._iterate(q, p_t, a_t, prm.settle_iterations, settle=True)
        if ep2 < prm.position_tol_m and ea2 < prm.axis_tol_rad:
            return q2, ep2, ea2
        return q, ep, ea

    def _failure(self, q: FloatArray, ep: float, ea: float, blocked: bool) -> tuple[FloatArray, Reason, float, float]:
        """Why the best failed seed failed: in tolerance but colliding, held by a joint limit, or out of reach."""
        if ep < self.params.position_tol_m and ea < self.params.axis_tol_rad:
            return q, "collision", ep, ea
        return q, ("joint_limit" if blocked else "reach"), ep, ea

    def _homotopy(self, p_t: FloatArray, a_t: FloatArray) -> tuple[FloatArray, Reason, float, float] | None:
        """Cold start by continuation: solve an easy target straight ahead of the shoulder, then walk to p_t.

        Random seeds often stall against the wrist-flex limit at the edge of the workspace, where the
        continuous solution coming from the middle exists (the reach map finds it that way).
        """
        prm = self.params
        start = np.array([np.clip(p_t[0], 0.45, 0.6), 0.0, p_t[2]])
        if np.linalg.norm(start - p_t) < 0.03:
            return None
        q = None
        for seed in self._seeds(None):
            q, ep, ea, _ = self._iterate(np.asarray(seed, dtype=np.float64), start, a_t, prm.cold_iterations)
            if ep < prm.position_tol_m and ea < prm.axis_tol_rad:
                q, _, _, _ = self._iterate(q, start, a_t, prm.settle_iterations, settle=True)
                break
        else:
            return None
        n = int(np.ceil(np.linalg.norm(p_t - start) / 0.02))
        for u in np.linspace(0.0, 1.0, n + 1)[1:]:
            q, ep, ea, _ = self._iterate(q, start + u * (p_t - start), a_t, prm.max_iterations, warm=True)
            if not (ep < 10 * prm.position_tol_m and ea < 10 * prm.axis_tol_rad):
                return None
        q, ep, ea, _ = self._iterate(q, p_t, a_t, prm.max_iterations, warm=True)
        if not (ep < prm.position_tol_m and ea < prm.axis_tol_rad):
            return None
        if self.collision is not None and self.collision(q):
            return q, "collision", ep, ea
        return q, "ok", ep, ea

    def solve_path(
        self,
        positions_m: npt.ArrayLike,
        axes: npt.ArrayLike,
        *,
        q_start: npt.ArrayLike | None = None,
        fail_fast: bool = False,
    ) -> IkResult:
        """Solve a sequence of lamp targets in the base frame, warm-starting each from the previous solution.

        Args:
            positions_m: Lamp face centres, shape (W, 3) [m], base frame.
            axes: Optical axes (pointing at the surface), shape (W, 3), base frame.
            q_start: Configuration to start from (default: cold start with several seeds).
            fail_fast: Stop at the first waypoint without a solution; the ones after it are not solved and
                carry its reason (a caller that only asks whether the whole path is reachable: each cold solve
                after a failure costs seconds).

        Returns:
            IkResult with one entry per waypoint; no waypoint is skipped unless ``fail_fast``.
        """
        P = np.asarray(positions_m, dtype=np.float64)
        Ax = np.asarray(axes, dtype=np.float64)
        if P.ndim != 2 or P.shape[1] != 3 or Ax.shape != P.shape:
            raise InputError(f"positions and axes must both have shape (W, 3); got {P.shape} and {Ax.shape}")
        W = P.shape[0]
        qs = np.zeros((W, 8))
        ok = np.zeros(W, dtype=bool)
        reasons: list[Reason] = []
        ep = np.zeros(W)
        ea = np.zeros(W)
        q_prev = None if q_start is None else np.asarray(q_start, dtype=np.float64).reshape(8)
        cold = q_start is None
        for i in range(W):
            q, r, ep[i], ea[i] = self.solve_one(P[i], Ax[i], q_prev, cold=cold)
            qs[i], ok[i] = q, r == "ok"
            reasons.append(r)
            if r == "ok":
                q_prev, cold = q, False
            elif fail_fast:
                qs[i + 1 :] = q
                reasons += [r] * (W - i - 1)
                ep[i + 1 :], ea[i + 1 :] = ep[i], ea[i]
                break
            else:
                cold = True  # don't warm-start from a failed solution
        return IkResult(q=qs, success=ok, reason=tuple(reasons), position_error_m=ep, axis_error_rad=ea)


def w_axis(angle_rad: float, params: IkParams) -> float:
    """Axis error expressed as an equivalent distance [m], to rank failed seeds."""
    return angle_rad * params.axis_weight_m
