"""Our Fetch URDF: stands alone, loads in yourdfpy and Pinocchio, lamp and bellows as documented."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest
import yourdfpy

from app.robot.kinematics import DEFAULT_URDF, LAMP_FRAME, FetchKinematics


def _load_generator():
    spec = importlib.util.spec_from_file_location("make_fetch_urdf", DEFAULT_URDF.parent / "make_fetch_urdf.py")
    assert spec is not None
    assert spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_urdf_has_no_meshes_or_package_paths():
    """The committed URDF references no mesh file and no ROS package: it is self-contained."""
    text = DEFAULT_URDF.read_text()
    assert "package://" not in text
    assert "<mesh" not in text


def test_generator_reproduces_committed_urdf():
    """Running make_fetch_urdf.py with its defaults gives exactly the committed fetch.urdf."""
    assert _load_generator().make_urdf() == DEFAULT_URDF.read_text()


def test_yourdfpy_loads_with_mimic_bellows():
    """The yourdfpy package loads the file; the bellows is a mimic joint (not actuated) following the torso ×0.5."""
    urdf = yourdfpy.URDF.load(str(DEFAULT_URDF), load_meshes=False, build_scene_graph=True)
    assert "bellows_joint" not in urdf.actuated_joint_names
    assert "torso_lift_joint" in urdf.actuated_joint_names
    mimic = urdf.joint_map["bellows_joint"].mimic
    assert mimic is not None
    assert mimic.joint == "torso_lift_joint"
    assert mimic.multiplier == pytest.approx(0.5)
    assert LAMP_FRAME in urdf.link_map


def test_lamp_axis_is_gripper_forward_and_face_beyond_fingers():
    """Lamp +z equals gripper +x at every configuration; the face is 0.085 m ahead of gripper_link."""
    kin = FetchKinematics()
    rng = np.random.default_rng(0)
    lo = np.where(kin.continuous, -np.pi, kin.lower)
    hi = np.where(kin.continuous, np.pi, kin.upper)
    for q in rng.uniform(lo, hi, size=(20, kin.nq)):
        T_g = kin.fk(q, "gripper_link")
        T_l = kin.fk(q, LAMP_FRAME)
        np.testing.assert_allclose(T_l[:3, 2], T_g[:3, 0], atol=1e-12)
        np.testing.assert_allclose(T_l[:3, 3], T_g[:3, 3] + 0.085 * T_g[:3, 0], atol=1e-12)
        finger_tip_x = (T_g[:3, :3].T @ (kin.fk(q, "r_gripper_finger_link")[:3, 3] - T_g[:3, 3]))[0] + 0.02
        assert 0.02 < 0.085 - finger_tip_x < 0.10


def test_lamp_offset_override():
    """A lamp_face_offset_m override moves the face along the gripper's x by exactly that amount."""
    kin = FetchKinematics(lamp_face_offset_m=0.12)
    q = np.zeros(kin.nq)
    T_g = kin.fk(q, "gripper_link")
    np.testing.assert_allclose(kin.fk(q, LAMP_FRAME)[:3, 3], T_g[:3, 3] + 0.12 * T_g[:3, 0], atol=1e-12)


def test_bellows_follows_half_the_torso_in_pinocchio():
    """With the torso up by d, the bellows link rises by d/2 in the base frame (the mimic, made by hand)."""
    kin = FetchKinematics()
    q0, q1 = np.zeros(kin.nq), np.zeros(kin.nq)
    q1[0] = 0.3
    z0 = kin.fk(q0, "bellows_link")[2, 3]
    z1 = kin.fk(q1, "bellows_link")[2, 3]
    assert z1 - z0 == pytest.approx(0.15, abs=1e-12)
