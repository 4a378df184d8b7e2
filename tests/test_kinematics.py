"""Forward kinematics of our URDF against the official Fetch description, and the quaternion convention."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from app.exceptions import InputError
from app.geometry import rotation_to_wxyz, wxyz_from_xyzw
from app.robot.kinematics import (
    HEAD_JOINTS,
    INITIAL_POSE,
    PLANNER_JOINTS,
    TUCK_POSE,
    FetchKinematics,
)


def _ref_q(model: pin.Model, values: dict[str, float]) -> np.ndarray:
    q = pin.neutral(model)
    for name, v in values.items():
        jid = model.getJointId(name)
        i = model.idx_qs[jid]
        if model.nqs[jid] == 2:
            q[i], q[i + 1] = np.cos(v), np.sin(v)
        else:
            q[i] = v
    return q


@pytest.mark.parametrize("frame", ["gripper_link", "head_camera_depth_optical_frame"])
def test_fk_matches_reference_urdf(shared_dir, frame):
    """T_base_frame equals the official URDF's at 200 random configurations (< 1e-6 m, < 1e-6 rad)."""
    # Kinematics only: buildModelFromUrdf never opens the reference's meshes.
    ref = pin.buildModelFromUrdf(str(shared_dir / "reference" / "fetch.urdf"))
    ref_data = ref.createData()
    kin = FetchKinematics()
    rng = np.random.default_rng(0)
    lo = np.where(kin.continuous, -np.pi, kin.lower)
    hi = np.where(kin.continuous, np.pi, kin.upper)
    fid_ref = ref.getFrameId(frame)
    worst_m, worst_rad = 0.0, 0.0
    for _ in range(200):
        q = rng.uniform(lo, hi)
        head = rng.uniform([-1.57, -0.76], [1.57, 1.45])
        values = dict(zip(PLANNER_JOINTS, q, strict=True)) | dict(zip(HEAD_JOINTS, head, strict=True))
        pin.forwardKinematics(ref, ref_data, _ref_q(ref, values))
        T_ref = pin.updateFramePlacement(ref, ref_data, fid_ref)
        T_ours = pin.SE3(kin.fk(q, frame, head_pan_tilt_rad=head))
        worst_m = max(worst_m, float(np.linalg.norm(T_ours.translation - T_ref.translation)))
        worst_rad = max(worst_rad, float(np.linalg.norm(pin.log3(T_ref.rotation.T @ T_ours.rotation))))
    assert worst_m < 1e-6
    assert worst_rad < 1e-6


def test_joint_limits_match_reference(shared_dir):
    """Position and velocity limits of the planner's joints equal the official ones."""
    ref = pin.buildModelFromUrdf(str(shared_dir / "reference" / "fetch.urdf"))
    kin = FetchKinematics()
    for k, name in enumerate(PLANNER_JOINTS):
        jid = ref.getJointId(name)
        assert ref.velocityLimit[ref.idx_vs[jid]] == pytest.approx(kin.velocity_limit[k], abs=1e-12)
        if not kin.continuous[k]:
            assert ref.lowerPositionLimit[ref.idx_qs[jid]] == pytest.approx(kin.lower[k], abs=1e-12)
            assert ref.upperPositionLimit[ref.idx_qs[jid]] == pytest.approx(kin.upper[k], abs=1e-12)


def test_wxyz_from_xyzw_rotation_about_z():
    """A rotation by θ about z is (cos θ/2, 0, 0, sin θ/2) in wxyz, whatever Pinocchio's storage order."""
    theta = 0.7
    R = np.array([[np.cos(theta), -np.sin(theta), 0], [np.sin(theta), np.cos(theta), 0], [0, 0, 1]])
    np.testing.assert_allclose(rotation_to_wxyz(R), [np.cos(theta / 2), 0, 0, np.sin(theta / 2)], atol=1e-12)
    np.testing.assert_allclose(wxyz_from_xyzw([1.0, 2.0, 3.0, 4.0]), [4.0, 1.0, 2.0, 3.0])
    np.testing.assert_allclose(wxyz_from_xyzw(np.array([[0.0, 0, 0, 1], [0, 1, 0, 0]])), [[1, 0, 0, 0], [0, 0, 1, 0]])
    with pytest.raises(InputError, match="4 components"):
        wxyz_from_xyzw([1.0, 2.0, 3.0])


def test_named_poses_within_limits_and_lamp_down():
    """The 'initial pose' and 'tuck' presets respect the limits; the initial pose points the lamp down."""
    kin = FetchKinematics()
    for q in (INITIAL_POSE, TUCK_POSE):
        assert np.all(q >= kin.lower)
        assert np.all(q <= kin.upper)
    T = kin.fk(INITIAL_POSE)
    assert T[2, 2] < -0.999
    assert T[2, 3] > 0.95  # above a 0.72 m table plus working height


def test_head_camera_optical_axes():
    """At pan = tilt = 0 the camera looks along base +x (optical z) with image y pointing down."""
    T = FetchKinematics().T_base_head_camera((0.0, 0.0))
    np.testing.assert_allclose(T[:3, 2], [1, 0, 0], atol=1e-9)
    np.testing.assert_allclose(T[:3, 1], [0, 0, -1], atol=1e-9)


def test_unknown_frame_names_the_choices():
    """Asking for a misspelled frame raises InputError listing the known frames."""
    with pytest.raises(InputError, match="gripper_link"):
        FetchKinematics().fk(np.zeros(8), "gripperlink")


def test_batch_fk_equals_single():
    """fk_batch gives the same transforms as fk one by one."""
    kin = FetchKinematics()
    qs = np.random.default_rng(1).uniform(-1, 1, size=(5, 8))
    qs[:, 0] = 0.2
    Ts = kin.fk_batch(qs)
    for q, T in zip(qs, Ts, strict=True):
        np.testing.assert_allclose(T, kin.fk(q), atol=1e-14)
