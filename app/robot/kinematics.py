"""Fetch kinematics on Pinocchio: our URDF, the planner's 8 joints, FK for any frame, the lamp and the head camera."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from app.exceptions import InputError

FloatArray = npt.NDArray[np.float64]

DEFAULT_URDF = Path(__file__).resolve().parents[2] / "assets" / "fetch_urdf" / "fetch.urdf"
"""Our own Fetch URDF (primitive geometry, UV lamp on the gripper)."""

PLANNER_JOINTS: tuple[str, ...] = (
    "torso_lift_joint",
    "shoulder_pan_joint",
    "shoulder_lift_joint",
    "upperarm_roll_joint",
    "elbow_flex_joint",
    "forearm_roll_joint",
    "wrist_flex_joint",
    "wrist_roll_joint",
)
"""The joints the planner moves, in the order of every q vector of shape (8,) in app/robot."""
HEAD_JOINTS: tuple[str, ...] = ("head_pan_joint", "head_tilt_joint")
LAMP_FRAME = "uv_lamp_link"
"""Lamp frame: origin at the centre of the emitting face, +z = optical axis (= gripper_link +x)."""
HEAD_CAMERA_FRAME = "head_camera_depth_optical_frame"
BELLOWS_JOINT = "bellows_joint"
BELLOWS_RATIO = 0.5
"""The bellows follows the torso at half its travel (the URDF's <mimic>, which Pinocchio loads as a free joint)."""

INITIAL_POSE: FloatArray = np.array([0.30, 0.0, -1.02, 0.0, 0.86, 0.0, 1.74, 0.0])
"""'Initial pose' button: torso up 0.3 m, lamp 0.65 m ahead at 1.05 m, pointing down. Shape (8,) [m, rad]."""
TUCK_POSE: FloatArray = np.array([0.0, 1.32, 1.40, -0.20, 1.72, 0.0, 1.66, 0.0])
"""'Tuck arm' button: the Fetch's stowed arm (inside the base footprint), torso down. Shape (8,) [m, rad]."""
INITIAL_POSE.setflags(write=False)
TUCK_POSE.setflags(write=False)


class FetchKinematics:
    """Forward kinematics of our Fetch URDF for the planner's joints (torso + 7 arm joints) and the head.

    Pinocchio represents continuous joints by (cos θ, sin θ); here every q is plain angles and lengths in
    the order of ``PLANNER_JOINTS`` [m, rad]. The bellows is set to half the torso travel.
    """

    def __init__(self, urdf_path: Path | str = DEFAULT_URDF, *, lamp_face_offset_m: float | None = None) -> None:
        """Load the URDF.

        Args:
            urdf_path: URDF file (default: ours in assets/fetch_urdf).
            lamp_face_offset_m: Override the distance from gripper_link to the lamp's emitting face along the
                gripper's +x [m]; None keeps the URDF's.
        """
        self.urdf_path = Path(urdf_path)
        if not self.urdf_path.is_file():
            raise InputError(f"URDF '{self.urdf_path}' does not exist")
        self.model: pin.Model = pin.buildModelFromUrdf(str(self.urdf_path))
        if lamp_face_offset_m is not None:
            if not lamp_face_offset_m > 0:
                raise InputError(f"lamp_face_offset_m = {lamp_face_offset_m} m; must be > 0")
            fid = self.model.getFrameId(LAMP_FRAME)
            gripper = self.model.frames[self.model.getFrameId("gripper_link")]
            # Frame placements are relative to the parent *joint*, so compose with gripper_link's.
            T_gripper_lamp = pin.SE3(pin.utils.rotate("y", np.pi / 2), np.array([lamp_face_offset_m, 0.0, 0.0]))
            self.model.frames[fid].placement = gripper.placement * T_gripper_lamp
        self.data = self.model.createData()
        names = list(self.model.names)
        missing = [j for j in (*PLANNER_JOINTS, *HEAD_JOINTS) if j not in names]
        if missing:
            raise InputError(f"URDF '{self.urdf_path}' lacks joints {missing}")
        jids = [self.model.getJointId(j) for j in PLANNER_JOINTS]
        self.idx_q = np.array([self.model.idx_qs[j] for j in jids])
        self.idx_v = np.array([self.model.idx_vs[j] for j in jids])
        self.continuous = np.array([self.model.nqs[j] == 2 for j in jids])
        """Which planner joints are continuous (no position limit). Shape (8,)."""
        lo = np.array([self.model.lowerPositionLimit[i] for i in self.idx_q])
        hi = np.array([self.model.upperPositionLimit[i] for i in self.idx_q])
        self.lower = np.where(self.continuous, -np.inf, lo)
        """Lower position limits [m, rad], −inf for continuous joints. Shape (8,)."""
        self.upper = np.where(self.continuous, np.inf, hi)
        """Upper position limits [m, rad], +inf for continuous joints. Shape (8,)."""
        self.velocity_limit = np.array([self.model.velocityLimit[i] for i in self.idx_v])
        """Velocity limits from the URDF [m/s, rad/s]. Shape (8,)."""
        self._head_idx_q = np.array([self.model.idx_qs[self.model.getJointId(j)] for j in HEAD_JOINTS])
        self._bellows_idx_q = (
            self.model.idx_qs[self.model.getJointId(BELLOWS_JOINT)] if BELLOWS_JOINT in names else None
        )
        self.q_neutral = pin.neutral(self.model)
        self.lamp_frame_id = self.frame_id(LAMP_FRAME)
        self.head_camera_frame_id = self.frame_id(HEAD_CAMERA_FRAME)

    @property
    def nq(self) -> int:
        """Number of planner joints (8)."""
        return len(PLANNER_JOINTS)

    def frame_id(self, frame: str) -> int:
        """Pinocchio frame index of a link or frame name."""
        if not self.model.existFrame(frame):
            known = [f.name for f in self.model.frames]
            raise InputError(f"frame '{frame}' not in the URDF; known frames: {known}")
        return int(self.model.getFrameId(frame))

    def pin_q(self, q: npt.ArrayLike, head_pan_tilt_rad: npt.ArrayLike = (0.0, 0.0)) -> FloatArray:
        """Planner q (8,) [+ head pan/tilt] → Pinocchio's full configuration vector (nq,)."""
        q = np.asarray(q, dtype=np.float64).reshape(-1)
        if q.shape != (self.nq,):
            raise InputError(f"q must have shape ({self.nq},) in the order {PLANNER_JOINTS}; got {q.shape}")
        out = self.q_neutral.copy()
        cont = self.continuous
        out[self.idx_q[~cont]] = q[~cont]
        out[self.idx_q[cont]] = np.cos(q[cont])
        out[self.idx_q[cont] + 1] = np.sin(q[cont])
        out[self._head_idx_q] = np.asarray(head_pan_tilt_rad, dtype=np.float64).reshape(2)
        if self._bellows_idx_q is not None:
            out[self._bellows_idx_q] = BELLOWS_RATIO * q[0]
        return out

    def fk(
        self, q: npt.ArrayLike, frame: str = LAMP_FRAME, *, head_pan_tilt_rad: npt.ArrayLike = (0.0, 0.0)
    ) -> FloatArray:
        """T_base_frame (4, 4) of any link or frame at planner configuration q (8,)."""
        fid = self.frame_id(frame)
        pin.forwardKinematics(self.model, self.data, self.pin_q(q, head_pan_tilt_rad))
        return np.array(pin.updateFramePlacement(self.model, self.data, fid).homogeneous)

    def fk_batch(self, qs: npt.ArrayLike, frame: str = LAMP_FRAME) -> FloatArray:
        """Ts_base_frame (T, 4, 4) for configurations qs (T, 8) (head at 0, 0)."""
        qs = np.asarray(qs, dtype=np.float64).reshape(-1, self.nq)
        fid = self.frame_id(frame)
        out = np.empty((qs.shape[0], 4, 4))
        for k, qk in enumerate(self._pin_qs(qs)):
            pin.forwardKinematics(self.model, self.data, qk)
            out[k] = pin.updateFramePlacement(self.model, self.data, fid).homogeneous
        return out

    def _pin_qs(self, qs: FloatArray) -> FloatArray:
        """:meth:`pin_q` of many configurations (T, 8) at once, head at (0, 0): shape (T, nq) (one numpy pass)."""
        out = np.tile(self.q_neutral, (qs.shape[0], 1))
        cont = self.continuous
        out[:, self.idx_q[~cont]] = qs[:, ~cont]
        out[:, self.idx_q[cont]] = np.cos(qs[:, cont])
        out[:, self.idx_q[cont] + 1] = np.sin(qs[:, cont])
        out[:, self._head_idx_q] = 0.0
        if self._bellows_idx_q is not None:
            out[:, self._bellows_idx_q] = BELLOWS_RATIO * qs[:, 0]
        return out

    def lamp_poses(self, qs: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Lamp face centres (T, 3) [m] and optical axes (T, 3) in the base frame for qs (T, 8)."""
        Ts = self.fk_batch(qs, LAMP_FRAME)
        return Ts[:, :3, 3].copy(), Ts[:, :3, 2].copy()

    def T_base_head_camera(self, head_pan_tilt_rad: npt.ArrayLike, torso_m: float = 0.0) -> FloatArray:
        """T_base_camera (4, 4) of head_camera_depth_optical_frame (z forward, y down) for a head pan/tilt [rad]."""
        q = np.zeros(self.nq)
        q[0] = torso_m
        return self.fk(q, HEAD_CAMERA_FRAME, head_pan_tilt_rad=head_pan_tilt_rad)

    def all_link_poses(self, q: npt.ArrayLike, head_pan_tilt_rad: npt.ArrayLike = (0.0, 0.0)) -> dict[str, FloatArray]:
        """T_base_link (4, 4) of every frame in the model, by name (for drawing)."""
        pin.framesForwardKinematics(self.model, self.data, self.pin_q(q, head_pan_tilt_rad))
        return {f.name: np.array(self.data.oMf[i].homogeneous) for i, f in enumerate(self.model.frames)}

    def viewer_cfg(self, q: npt.ArrayLike, head_pan_tilt_rad: npt.ArrayLike = (0.0, 0.0)) -> dict[str, float]:
        """Joint values by name for a URDF viewer (yourdfpy / ViserUrdf): planner joints, head, bellows."""
        q = np.asarray(q, dtype=np.float64).reshape(self.nq)
        cfg = {name: float(v) for name, v in zip(PLANNER_JOINTS, q, strict=True)}
        cfg.update({name: float(v) for name, v in zip(HEAD_JOINTS, np.asarray(head_pan_tilt_rad), strict=True)})
        cfg[BELLOWS_JOINT] = BELLOWS_RATIO * float(q[0])
        return cfg

    def clip_to_limits(self, q: npt.ArrayLike) -> FloatArray:
        """Clip q (8,) into the position limits (continuous joints untouched)."""
        return np.clip(np.asarray(q, dtype=np.float64), self.lower, self.upper)
