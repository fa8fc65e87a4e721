"""Write ``ur5e_2f140.urdf`` from the UR5e DH table (run once; the URDF is committed).

Run ``python envs/assets/make_urdf.py`` from the repository root to regenerate it.
"""

from __future__ import annotations

import math
from pathlib import Path

from sb3_toss.envs.kinematics import DH_A as A  # noqa: E402
from sb3_toss.envs.kinematics import DH_ALPHA as ALPHA
from sb3_toss.envs.kinematics import DH_D as D
from sb3_toss.envs.kinematics import (
    FINGER_LENGTH,
    GRASP_DEPTH,
    GRIP_FORCE_MAX,
    GRIPPER_BODY,
    GRIPPER_SPEED,
    GRIPPER_STROKE,
)
from sb3_toss.envs.kinematics import JOINT_EFFORT as EFFORT
from sb3_toss.envs.kinematics import JOINT_LIMITS as LIMITS
from sb3_toss.envs.kinematics import LINK_COM as COM
from sb3_toss.envs.kinematics import LINK_INERTIA as INERTIA
from sb3_toss.envs.kinematics import LINK_MASS as MASS
from sb3_toss.envs.kinematics import MAX_JOINT_SPEED as VELOCITY

RADIUS = (0.060, 0.055, 0.045, 0.040, 0.040, 0.035)

STROKE_HALF = GRIPPER_STROKE / 2
FINGER_SPEED = GRIPPER_SPEED / 2  # the closing speed is shared by the two fingers
BODY_LEN, FINGER_LEN, GRASP_Z = GRIPPER_BODY, FINGER_LENGTH, GRASP_DEPTH


def _rot_x(a: float, v: tuple[float, float, float]) -> tuple[float, float, float]:
    x, y, z = v
    return (x, y * math.cos(a) - z * math.sin(a), y * math.sin(a) + z * math.cos(a))


def _fmt(v) -> str:
    return " ".join(f"{x:.6g}" for x in v)


def _inertial(mass, xyz, rpy, ixx, iyy, izz) -> str:
    return (
        f'    <inertial><origin xyz="{_fmt(xyz)}" rpy="{_fmt(rpy)}"/><mass value="{mass}"/>'
        f'<inertia ixx="{ixx}" ixy="0" ixz="0" iyy="{iyy}" iyz="0" izz="{izz}"/></inertial>\n'
    )


def _cylinder(p0, p1, radius) -> str:
    """Collision + visual cylinder between two points lying on the x or z axis of a link."""
    dx, dz = p1[0] - p0[0], p1[2] - p0[2]
    length = max(math.hypot(dx, dz), 2 * radius)
    mid = ((p0[0] + p1[0]) / 2, 0.0, (p0[2] + p1[2]) / 2)
    rpy = (0.0, math.pi / 2, 0.0) if abs(dx) > abs(dz) else (0.0, 0.0, 0.0)
    geo = f'<geometry><cylinder radius="{radius}" length="{length:.6g}"/></geometry>'
    org = f'<origin xyz="{_fmt(mid)}" rpy="{_fmt(rpy)}"/>'
    return (
        f'    <visual>{org}{geo}<material name="ur_grey"/></visual>\n'
        f"    <collision>{org}{geo}</collision>\n"
    )


def _box(xyz, size, material="pad_black", visual=True) -> str:
    geo = f'<geometry><box size="{_fmt(size)}"/></geometry>'
    org = f'<origin xyz="{_fmt(xyz)}" rpy="0 0 0"/>'
    vis = f'    <visual>{org}{geo}<material name="{material}"/></visual>\n' if visual else ""
    return vis + f"    <collision>{org}{geo}</collision>\n"


def build() -> str:
    out = [
        '<?xml version="1.0"?>\n',
        "<!-- UR5e-like arm with a Robotiq 2F-140-like gripper, written by make_urdf.py.\n",
        "     Kinematics, masses, centres of mass and inertias: Universal Robots, 'DH parameters\n",
        "     for calculations of kinematics and dynamics' (UR5e). Limits: UR5e technical\n",
        "     specification (180 deg/s, +-360 deg, elbow +-180 deg, 150/150/150/28/28/28 N m).\n",
        "     Gripper: Robotiq 2F-140 product sheet (stroke 140 mm, grip force 10-125 N, about\n",
        "     1 kg). Collision shapes are primitives. Joint i sits at (a[i-1], 0, d[i-1]) with\n",
        "     rpy (alpha[i-1], 0, 0) in link i-1; tool0 is d6 past joint 6. -->\n",
        '<robot name="ur5e_2f140">\n',
        '  <material name="ur_grey"><color rgba="0.7 0.72 0.75 1"/></material>\n',
        '  <material name="ur_blue"><color rgba="0.2 0.45 0.8 1"/></material>\n',
        '  <material name="pad_black"><color rgba="0.1 0.1 0.1 1"/></material>\n',
        '  <link name="base_link">\n',
        _inertial(4.0, (0, 0, 0.03), (0, 0, 0), 0.0044, 0.0044, 0.0072),
        _cylinder((0, 0, 0.0), (0, 0, 0.09), 0.075),
        "  </link>\n",
    ]
    parent = "base_link"
    for i in range(6):
        name = f"link{i + 1}"
        # The inertial data are given in the DH frame i, which sits at (a_i, 0, d_i) rotated
        # by alpha_i about x relative to this URDF link frame.
        com = _rot_x(ALPHA[i], COM[i])
        com = (com[0] + A[i], com[1], com[2] + D[i])
        if i == 0:
            origin, rpy = (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
        else:
            origin, rpy = (A[i - 1], 0.0, D[i - 1]), (ALPHA[i - 1], 0.0, 0.0)
        lim = LIMITS[i]
        out.append(
            f'  <joint name="joint{i + 1}" type="revolute">\n'
            f'    <parent link="{parent}"/><child link="{name}"/>\n'
            f'    <origin xyz="{_fmt(origin)}" rpy="{_fmt(rpy)}"/><axis xyz="0 0 1"/>\n'
            f'    <limit lower="{-lim:.6f}" upper="{lim:.6f}" effort="{EFFORT[i]}" '
            f'velocity="{VELOCITY:.6f}"/>\n'
            "  </joint>\n"
        )
        out.append(f'  <link name="{name}">\n')
        out.append(_inertial(MASS[i], com, (ALPHA[i], 0, 0), *INERTIA[i]))
        out.append(_cylinder((0, 0, 0), (A[i], 0, D[i]), RADIUS[i]))
        out.append("  </link>\n")
        parent = name
    out.append(
        '  <joint name="tool0_joint" type="fixed"><parent link="link6"/><child link="tool0"/>'
        f'<origin xyz="0 0 {D[5]}" rpy="0 0 0"/></joint>\n'
        '  <link name="tool0">\n'
        + _inertial(0.001, (0, 0, 0), (0, 0, 0), 1e-6, 1e-6, 1e-6)
        + "  </link>\n"
    )
    # Gripper housing on tool0, fingers closing along the tool y axis.
    out.append(
        '  <joint name="gripper_joint" type="fixed"><parent link="tool0"/>'
        '<child link="gripper_base"/><origin xyz="0 0 0" rpy="0 0 0"/></joint>\n'
        '  <link name="gripper_base">\n'
        + _inertial(0.7, (0, 0, 0.06), (0, 0, 0), 0.0012, 0.0012, 0.0008)
        + _box((0, 0, BODY_LEN / 2), (0.07, 0.16, BODY_LEN), material="pad_black")
        + "  </link>\n"
    )
    for side, sign in (("left", 1.0), ("right", -1.0)):
        out.append(
            f'  <joint name="finger_{side}_joint" type="prismatic">\n'
            '    <parent link="gripper_base"/>'
            f'<child link="finger_{side}"/>\n'
            f'    <origin xyz="0 0 {BODY_LEN}" rpy="0 0 0"/><axis xyz="0 {sign:g} 0"/>\n'
            f'    <limit lower="0" upper="{STROKE_HALF}" effort="{GRIP_FORCE_MAX}" '
            f'velocity="{FINGER_SPEED}"/>\n'
            "  </joint>\n"
            f'  <link name="finger_{side}">\n'
            + _inertial(0.15, (0, sign * 0.008, FINGER_LEN / 2), (0, 0, 0), 1.3e-4, 1.3e-4, 2e-5)
            + _box((0, sign * 0.008, FINGER_LEN / 2), (0.027, 0.016, FINGER_LEN))
            + "  </link>\n"
        )
    out.append(
        '  <joint name="grasp_joint" type="fixed"><parent link="gripper_base"/>'
        f'<child link="grasp_center"/><origin xyz="0 0 {GRASP_Z}" rpy="0 0 0"/></joint>\n'
        '  <link name="grasp_center">\n'
        + _inertial(0.001, (0, 0, 0), (0, 0, 0), 1e-6, 1e-6, 1e-6)
        + "  </link>\n"
    )
    out.append("</robot>\n")
    return "".join(out)


if __name__ == "__main__":
    path = Path(__file__).with_name("ur5e_2f140.urdf")
    path.write_text(build())
    print(f"wrote {path.name}")
