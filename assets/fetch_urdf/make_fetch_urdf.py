"""Generate our own Fetch URDF (primitive geometry) with a UV lamp on the gripper: assets/fetch_urdf/fetch.urdf.

The kinematic numbers (joint origins, axes, limits) are the Fetch's published kinematics, typed in below;
the geometry (boxes and cylinders sized to the real robot's outline) and the lamp are ours. The script
reads no other file, so the generated URDF stands alone. Run it again after changing the lamp mount:

    python assets/fetch_urdf/make_fetch_urdf.py --lamp-face-offset-m 0.09 --lamp-length-m 0.16
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from xml.sax.saxutils import quoteattr

HERE = Path(__file__).resolve().parent
NEG0 = -6.123e-17  # the published roll of the base joints (a numerical zero, kept for exact agreement)

# name, type, parent, child, xyz, rpy, axis, (lower, upper) or None, velocity [m/s or rad/s], effort
JOINTS: list[tuple] = [
    ("r_wheel_joint", "continuous", "base_link", "r_wheel_link", (0.0012914, -0.18738, 0.055325), (NEG0, 0, 0),
     (0, 1, 0), None, 17.4, 8.85),
    ("l_wheel_joint", "continuous", "base_link", "l_wheel_link", (0.0012914, 0.18738, 0.055325), (NEG0, 0, 0),
     (0, 1, 0), None, 17.4, 8.85),
    ("torso_lift_joint", "prismatic", "base_link", "torso_lift_link", (-0.086875, 0, 0.37743), (NEG0, 0, 0),
     (0, 0, 1), (0.0, 0.38615), 0.1, 450.0),
    ("head_pan_joint", "revolute", "torso_lift_link", "head_pan_link", (0.053125, 0, 0.603001417713939), (0, 0, 0),
     (0, 0, 1), (-1.57, 1.57), 1.57, 0.32),
    ("head_tilt_joint", "revolute", "head_pan_link", "head_tilt_link", (0.14253, 0, 0.057999), (0, 0, 0),
     (0, 1, 0), (-0.76, 1.45), 1.57, 0.68),
    ("shoulder_pan_joint", "revolute", "torso_lift_link", "shoulder_pan_link", (0.119525, 0, 0.34858), (0, 0, 0),
     (0, 0, 1), (-1.6056, 1.6056), 1.256, 33.82),
    ("shoulder_lift_joint", "revolute", "shoulder_pan_link", "shoulder_lift_link", (0.117, 0, 0.0599999999999999),
     (0, 0, 0), (0, 1, 0), (-1.221, 1.518), 1.454, 131.76),
    ("upperarm_roll_joint", "continuous", "shoulder_lift_link", "upperarm_roll_link", (0.219, 0, 0), (0, 0, 0),
     (1, 0, 0), None, 1.571, 76.94),
    ("elbow_flex_joint", "revolute", "upperarm_roll_link", "elbow_flex_link", (0.133, 0, 0), (0, 0, 0),
     (0, 1, 0), (-2.251, 2.251), 1.521, 66.18),
    ("forearm_roll_joint", "continuous", "elbow_flex_link", "forearm_roll_link", (0.197, 0, 0), (0, 0, 0),
     (1, 0, 0), None, 1.571, 29.35),
    ("wrist_flex_joint", "revolute", "forearm_roll_link", "wrist_flex_link", (0.1245, 0, 0), (0, 0, 0),
     (0, 1, 0), (-2.16, 2.16), 2.268, 25.7),
    ("wrist_roll_joint", "continuous", "wrist_flex_link", "wrist_roll_link", (0.1385, 0, 0), (0, 0, 0),
     (1, 0, 0), None, 2.268, 7.36),
    ("gripper_axis", "fixed", "wrist_roll_link", "gripper_link", (0.16645, 0, 0), (0, 0, 0), None, None, 0, 0),
    ("r_gripper_finger_joint", "prismatic", "gripper_link", "r_gripper_finger_link", (0, 0.015425, 0), (0, 0, 0),
     (0, 1, 0), (0.0, 0.05), 0.05, 60),
    ("l_gripper_finger_joint", "prismatic", "gripper_link", "l_gripper_finger_link", (0, -0.015425, 0), (0, 0, 0),
     (0, -1, 0), (0.0, 0.05), 0.05, 60),
    ("bellows_joint", "prismatic", "torso_lift_link", "bellows_link", (0, 0, 0), (0, 0, 0),
     (0, 0, -1), (0.0, 0.4), 0.1, 5.0),
    ("bellows_joint2", "fixed", "torso_lift_link", "bellows_link2", (0, 0, 0), (0, 0, 0), None, None, 0, 0),
    ("estop_joint", "fixed", "base_link", "estop_link", (-0.12465, 0.23892, 0.31127), (1.5708, 0, 0), None, None, 0, 0),
    ("laser_joint", "fixed", "base_link", "laser_link", (0.235, 0, 0.2878), (3.14159265359, 0, 0), None, None, 0, 0),
    ("torso_fixed_joint", "fixed", "base_link", "torso_fixed_link", (-0.086875, 0, 0.377425), (NEG0, 0, 0),
     None, None, 0, 0),
    ("head_camera_joint", "fixed", "head_tilt_link", "head_camera_link", (0.055, 0, 0.0225), (0, 0, 0),
     None, None, 0, 0),
    ("head_camera_rgb_joint", "fixed", "head_camera_link", "head_camera_rgb_frame", (0, 0.02, 0), (0, 0, 0),
     None, None, 0, 0),
    ("head_camera_rgb_optical_joint", "fixed", "head_camera_rgb_frame", "head_camera_rgb_optical_frame", (0, 0, 0),
     (-1.57079632679, 0, -1.57079632679), None, None, 0, 0),
    ("head_camera_depth_joint", "fixed", "head_camera_link", "head_camera_depth_frame", (0, 0.045, 0), (0, 0, 0),
     None, None, 0, 0),
    ("head_camera_depth_optical_joint", "fixed", "head_camera_depth_frame", "head_camera_depth_optical_frame",
     (0, 0, 0), (-1.57079632679, 0, -1.57079632679), None, None, 0, 0),
]

HALF_PI = math.pi / 2
# Our geometry: per link a list of (kind, size, xyz, rpy, material). Box size = (x, y, z) [m];
# cylinder size = (radius, length) along the shape's local z. Sized to the robot's outline, not copied.
CYL_X = (0.0, HALF_PI, 0.0)  # a cylinder along the link's x axis
CYL_Y = (HALF_PI, 0.0, 0.0)  # along y
SHAPES: dict[str, list[tuple]] = {
    "base_link": [("cylinder", (0.27, 0.33), (-0.01, 0, 0.195), (0, 0, 0), "white")],
    "r_wheel_link": [("cylinder", (0.0613, 0.04), (0, 0, 0), CYL_Y, "dark")],
    "l_wheel_link": [("cylinder", (0.0613, 0.04), (0, 0, 0), CYL_Y, "dark")],
    "torso_lift_link": [("box", (0.20, 0.30, 0.62), (-0.01, 0, 0.30), (0, 0, 0), "white")],
    "head_pan_link": [("box", (0.20, 0.28, 0.06), (0.05, 0, 0.03), (0, 0, 0), "white")],
    "head_tilt_link": [("box", (0.10, 0.26, 0.08), (0.05, 0, 0.02), (0, 0, 0), "dark")],
    "shoulder_pan_link": [("cylinder", (0.065, 0.12), (0.0, 0, 0.04), (0, 0, 0), "blue"),
                          ("box", (0.13, 0.11, 0.10), (0.08, 0, 0.06), (0, 0, 0), "blue")],
    "shoulder_lift_link": [("cylinder", (0.055, 0.22), (0.11, 0, 0), CYL_X, "white")],
    "upperarm_roll_link": [("cylinder", (0.055, 0.13), (0.065, 0, 0), CYL_X, "blue")],
    "elbow_flex_link": [("cylinder", (0.055, 0.20), (0.10, 0, 0), CYL_X, "white")],
    "forearm_roll_link": [("cylinder", (0.05, 0.12), (0.062, 0, 0), CYL_X, "blue")],
    "wrist_flex_link": [("cylinder", (0.05, 0.14), (0.07, 0, 0), CYL_X, "white")],
    "wrist_roll_link": [("cylinder", (0.045, 0.06), (0.03, 0, 0), CYL_X, "blue")],
    "gripper_link": [("box", (0.13, 0.13, 0.065), (-0.085, 0, 0), (0, 0, 0), "dark")],
    "r_gripper_finger_link": [("box", (0.06, 0.014, 0.025), (-0.01, 0.007, 0), (0, 0, 0), "dark")],
    "l_gripper_finger_link": [("box", (0.06, 0.014, 0.025), (-0.01, -0.007, 0), (0, 0, 0), "dark")],
    "bellows_link": [("box", (0.17, 0.25, 0.13), (0.0, 0, -0.07), (0, 0, 0), "dark")],
    "bellows_link2": [],
    "estop_link": [("cylinder", (0.02, 0.02), (0, 0, 0), (0, 0, 0), "red")],
    "laser_link": [("cylinder", (0.03, 0.05), (0, 0, 0), (0, 0, 0), "dark")],
    "torso_fixed_link": [("box", (0.20, 0.32, 0.04), (0.0, 0, -0.02), (0, 0, 0), "white")],
}
MATERIALS = {
    "white": (0.92, 0.92, 0.92, 1.0),
    "dark": (0.25, 0.25, 0.27, 1.0),
    "blue": (0.16, 0.36, 0.68, 1.0),
    "red": (0.8, 0.1, 0.1, 1.0),
    "lamp": (0.35, 0.35, 0.4, 1.0),
    "uv": (0.55, 0.25, 0.95, 1.0),
}


def _f(v: float) -> str:
    return repr(float(v)) if v != 0 else "0"


def _v(vals: tuple) -> str:
    return " ".join(_f(x) for x in vals)


def _geometry(kind: str, size: tuple) -> str:
    if kind == "box":
        return f'<box size="{_v(size)}"/>'
    return f'<cylinder radius="{_f(size[0])}" length="{_f(size[1])}"/>'


def _link(name: str, shapes: list[tuple]) -> str:
    parts = [f"  <link name={quoteattr(name)}>"]
    for kind, size, xyz, rpy, mat in shapes:
        geo = _geometry(kind, size)
        org = f'<origin xyz="{_v(xyz)}" rpy="{_v(rpy)}"/>'
        parts.append(f'    <visual>{org}<geometry>{geo}</geometry><material name="{mat}"/></visual>')
        parts.append(f"    <collision>{org}<geometry>{geo}</geometry></collision>")
    parts.append("  </link>")
    return "\n".join(parts)


def _joint(j: tuple, mimic: str = "") -> str:
    name, kind, parent, child, xyz, rpy, axis, lim, vel, effort = j
    out = [f'  <joint name="{name}" type="{kind}">', f'    <origin xyz="{_v(xyz)}" rpy="{_v(rpy)}"/>',
           f'    <parent link="{parent}"/>', f'    <child link="{child}"/>']
    if axis is not None:
        out.append(f'    <axis xyz="{_v(axis)}"/>')
    if kind in ("revolute", "prismatic"):
        out.append(f'    <limit lower="{_f(lim[0])}" upper="{_f(lim[1])}" velocity="{_f(vel)}" effort="{_f(effort)}"/>')
    elif kind == "continuous":
        out.append(f'    <limit velocity="{_f(vel)}" effort="{_f(effort)}"/>')
    if mimic:
        out.append(mimic)
    out.append("  </joint>")
    return "\n".join(out)


def make_urdf(*, lamp_face_offset_m: float = 0.085, lamp_length_m: float = 0.15, lamp_radius_m: float = 0.022) -> str:
    """The URDF text.

    Args:
        lamp_face_offset_m: Distance from the gripper_link origin, along the gripper's +x, to the centre of
            the lamp's emitting face [m] (the fingertips reach about 0.02 m; default puts the face ~6 cm beyond).
        lamp_length_m: Length of the lamp body behind the face [m].
        lamp_radius_m: Radius of the lamp body [m].
    """
    if not (lamp_face_offset_m > 0 and lamp_length_m > 0 and lamp_radius_m > 0):
        raise ValueError("lamp offset, length and radius must be > 0 m")
    lines = ['<?xml version="1.0"?>',
             "<!-- Generated by assets/fetch_urdf/make_fetch_urdf.py: our own Fetch model (primitive geometry) with",
             f"     a UV lamp. Lamp frame uv_lamp_link: origin = centre of the emitting face, {lamp_face_offset_m} m",
             "     along gripper_link +x; +z = optical axis = gripper +x; body of length",
             f"     {lamp_length_m} m behind the face. bellows_joint mimics torso_lift_joint x 0.5. -->",
             '<robot name="fetch">']
    for mat, rgba in MATERIALS.items():
        lines.append(f'  <material name="{mat}"><color rgba="{_v(rgba)}"/></material>')
    for name, shapes in SHAPES.items():
        lines.append(_link(name, shapes))
    for j in JOINTS:
        mimic = '    <mimic joint="torso_lift_joint" multiplier="0.5" offset="0"/>' if j[0] == "bellows_joint" else ""
        lines.append(_link(j[3], []) if j[3] not in SHAPES else "")
        lines.append(_joint(j, mimic))
    lamp_shapes = [
        ("cylinder", (lamp_radius_m, lamp_length_m), (0, 0, -lamp_length_m / 2), (0, 0, 0), "lamp"),
        ("cylinder", (lamp_radius_m * 0.85, 0.002), (0, 0, -0.001), (0, 0, 0), "uv"),
    ]
    lines.append(_link("uv_lamp_link", lamp_shapes))
    lamp_joint = ("uv_lamp_joint", "fixed", "gripper_link", "uv_lamp_link", (lamp_face_offset_m, 0, 0),
                  (0, HALF_PI, 0), None, None, 0, 0)
    lines.append(_joint(lamp_joint))
    lines.append("</robot>")
    return "\n".join(line for line in lines if line) + "\n"


def main() -> None:
    """Write fetch.urdf beside this script (or to --out)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lamp-face-offset-m", type=float, default=0.085)
    ap.add_argument("--lamp-length-m", type=float, default=0.15)
    ap.add_argument("--lamp-radius-m", type=float, default=0.022)
    ap.add_argument("--out", type=Path, default=HERE / "fetch.urdf")
    args = ap.parse_args()
    args.out.write_text(make_urdf(lamp_face_offset_m=args.lamp_face_offset_m, lamp_length_m=args.lamp_length_m,
                                  lamp_radius_m=args.lamp_radius_m))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
