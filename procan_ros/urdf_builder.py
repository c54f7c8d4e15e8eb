"""Generate ``urdf/procan.urdf`` and ``urdf/cubesat_1u.urdf`` from ``config/robot.yaml``.

How the modified (Craig) DH table maps onto URDF
------------------------------------------------
Row k of the table, ``T = RotX(alpha_{k-1}) TransX(a_{k-1}) TransZ(d_k) RotZ(theta_k)``, becomes
the revolute joint ``jk`` from ``link{k-1}`` (``base_link`` for k = 1) to ``link{k}`` with

    origin xyz = (a_{k-1}, -d_k sin(alpha_{k-1}), d_k cos(alpha_{k-1})),  rpy = (alpha_{k-1}, 0, 0),
    axis = +z,

so the URDF frame of ``link{k}`` *is* DH frame k and joint angle q_k is theta_k. The last row
(J6 to end effector) is the fixed frame ``tool``. At q = 0 the arm lies straight along
+x of ``base_link``.

Inertia (the study does not tabulate it)
----------------------------------------
* Arm links: a thin-walled box (the study's 1.5 mm aluminium sheet) spanning from the link's
  joint to the next joint (``|Δ| + width`` on each axis), with the link's tabulated mass spread
  evenly over the shell's surface; each face is a thin plate, moved to the box centre with the
  parallel-axis theorem. (A 0.05 m shell of 1.5 mm Al over L2 weighs ~0.25 kg, close to the
  tabulated 0.201 kg, so the masses are shell-like.)
* Base: a uniform solid box (bus, batteries, ballast) of ``base.size_m``; a different base
  mass scales the same tensor by mass, so Pinocchio and PyBullet read the same text.
* Fixed frames (tool, tcp, camera_optical, laser) carry a 1e-5 kg point-like inertial at their
  origin: PyBullet would give an inertial-less link 1 kg. Pinocchio merges them into link6.
"""
from __future__ import annotations

import math
from typing import Iterable, List, Tuple

import numpy as np

from procan_ros.robot_config import JOINT_NAMES, RobotConfig, check_mass

FRAME_MASS_KG = 1e-5
FRAME_INERTIA = 1e-9
OPTICAL_RPY = (-math.pi / 2, 0.0, -math.pi / 2)  # z forward (= link6 +x), x right, y down


def box_shell_inertia(mass: float, size: Iterable[float]) -> np.ndarray:
    """Principal inertia (kg·m²) about the centre of a closed thin-walled box shell.

    ``size`` = (a, b, c) outer dimensions in m, mass spread uniformly over the surface.
    """
    dims = np.asarray(list(size), dtype=float)
    areas = np.array([dims[1] * dims[2], dims[0] * dims[2], dims[0] * dims[1]])
    total_area = 2.0 * areas.sum()
    inertia = np.zeros(3)
    for axis in range(3):
        plate_mass = mass * areas[axis] / total_area  # one of the two plates normal to `axis`
        for j in range(3):
            if j == axis:
                others = [dims[k] for k in range(3) if k != axis]
                inertia[j] += 2 * plate_mass * (others[0] ** 2 + others[1] ** 2) / 12.0
            else:
                (in_plane,) = [dims[k] for k in range(3) if k not in (axis, j)]
                inertia[j] += 2 * plate_mass * (in_plane ** 2 / 12.0 + (dims[axis] / 2) ** 2)
    return inertia


def solid_box_inertia(mass: float, size: Iterable[float]) -> np.ndarray:
    """Principal inertia (kg·m²) of a uniform solid box of outer dimensions ``size`` (m)."""
    a, b, c = (float(x) for x in size)
    return mass / 12.0 * np.array([b * b + c * c, a * a + c * c, a * a + b * b])


def dh_origin(row) -> Tuple[np.ndarray, Tuple[float, float, float]]:
    """URDF joint origin (xyz, rpy) of one modified-DH row."""
    ca, sa = math.cos(row.alpha_prev), math.sin(row.alpha_prev)
    xyz = np.array([row.a_prev, -row.d * sa, row.d * ca])
    xyz[np.abs(xyz) < 1e-15] = 0.0
    return xyz, (row.alpha_prev, 0.0, 0.0)


def _f(x: float) -> str:
    return f"{x:.10g}" if abs(x) > 1e-15 else "0"


def _v(values) -> str:
    return " ".join(_f(float(x)) for x in values)


def _inertial(mass: float, xyz, inertia) -> str:
    ixx, iyy, izz = inertia
    return (f'    <inertial>\n      <origin xyz="{_v(xyz)}" rpy="0 0 0"/>\n'
            f'      <mass value="{_f(mass)}"/>\n'
            f'      <inertia ixx="{_f(ixx)}" ixy="0" ixz="0" iyy="{_f(iyy)}" iyz="0" izz="{_f(izz)}"/>\n'
            f'    </inertial>\n')


def _box(xyz, size, material: str | None, rpy=(0, 0, 0), visual: bool = True,
         collision: bool = True) -> str:
    geom = (f'      <origin xyz="{_v(xyz)}" rpy="{_v(rpy)}"/>\n'
            f'      <geometry><box size="{_v(size)}"/></geometry>\n')
    out = ""
    if visual:
        out += (f'    <visual>\n{geom}' + (f'      <material name="{material}"/>\n' if material else '')
                + '    </visual>\n')
    if collision:
        out += f'    <collision>\n{geom}    </collision>\n'
    return out


def _frame_link(name: str) -> str:
    return (f'  <link name="{name}">\n'
            + _inertial(FRAME_MASS_KG, (0, 0, 0), (FRAME_INERTIA,) * 3)
            + '  </link>\n')


def _fixed_joint(name: str, parent: str, child: str, xyz, rpy=(0, 0, 0)) -> str:
    return (f'  <joint name="{name}" type="fixed">\n    <parent link="{parent}"/>\n'
            f'    <child link="{child}"/>\n    <origin xyz="{_v(xyz)}" rpy="{_v(rpy)}"/>\n'
            f'  </joint>\n')


def link_segments(cfg: RobotConfig) -> List[np.ndarray]:
    """For link1..link6, the vector (in the link's own frame) to the next joint / tool frame."""
    return [dh_origin(row)[0] for row in cfg.dh[1:]]


def link_box(cfg: RobotConfig, index: int) -> Tuple[np.ndarray, np.ndarray]:
    """(centre, size) in link frame of the shell box of link ``index`` (1..6)."""
    seg = link_segments(cfg)[index - 1]
    width = cfg.links[f"link{index}"]["width_m"]
    return seg / 2.0, np.abs(seg) + width


def base_inertia(cfg: RobotConfig, base_mass: float) -> np.ndarray:
    return solid_box_inertia(base_mass, cfg.base_size)


def build_robot_urdf(cfg: RobotConfig, base_mass: float | None = None) -> str:
    """URDF text of PROCaN with the given base mass (kg; default: the config's default preset)."""
    if base_mass is None:
        base_mass = cfg.base_mass(cfg.default_base_preset)
    base_mass = check_mass("base_mass", base_mass)
    out = ['<?xml version="1.0"?>\n',
           '<!-- Generated by `procan urdf` from config/robot.yaml: do not edit by hand. -->\n',
           '<robot name="procan">\n',
           '  <material name="bus"><color rgba="0.75 0.75 0.78 1"/></material>\n',
           '  <material name="arm"><color rgba="0.85 0.55 0.15 1"/></material>\n',
           '  <material name="tool"><color rgba="0.2 0.2 0.25 1"/></material>\n']
    out.append('  <link name="base_link">\n'
               + _inertial(base_mass, (0, 0, 0), base_inertia(cfg, base_mass))
               + _box((0, 0, 0), cfg.base_size, "bus") + '  </link>\n')
    for k, name in enumerate(JOINT_NAMES, start=1):
        centre, size = link_box(cfg, k)
        mass = cfg.links[f"link{k}"]["mass_kg"]
        body = _inertial(mass, centre, box_shell_inertia(mass, size))
        if k < 6:
            body += _box(centre, size, "arm")
        else:
            body += _end_effector_geometry(cfg)
        out.append(f'  <link name="link{k}">\n{body}  </link>\n')
        parent = "base_link" if k == 1 else f"link{k - 1}"
        xyz, rpy = dh_origin(cfg.dh[k - 1])
        out.append(
            f'  <joint name="{name}" type="revolute">\n    <parent link="{parent}"/>\n'
            f'    <child link="link{k}"/>\n    <origin xyz="{_v(xyz)}" rpy="{_v(rpy)}"/>\n'
            f'    <axis xyz="0 0 1"/>\n'
            f'    <limit lower="{_f(-cfg.joint_limit)}" upper="{_f(cfg.joint_limit)}" '
            f'effort="{_f(cfg.effort_limit[k - 1])}" velocity="{_f(cfg.velocity_limit[k - 1])}"/>\n'
            f'    <dynamics damping="0" friction="0"/>\n  </joint>\n')
    tool_xyz, _ = dh_origin(cfg.dh[6])
    cam_x = cfg.camera_offset
    frames = [("tool", tool_xyz, (0, 0, 0)),
              ("tcp", (cam_x + cfg.camera_to_tcp, 0, 0), (0, 0, 0)),
              ("camera_optical", (cam_x, 0, 0), OPTICAL_RPY),
              ("laser", cfg.laser_offset, (0, 0, 0))]
    for name, xyz, rpy in frames:
        out.append(_frame_link(name))
        out.append(_fixed_joint(f"{name}_joint", "link6", name, xyz, rpy))
    out.append('</robot>\n')
    return "".join(out)


def _end_effector_geometry(cfg: RobotConfig) -> str:
    """Camera housing behind the lens plus the capture cage around the TCP (link6 frame): four thin
    net panels from the tool flange to ``depth_end_m``, open at the mouth (the CubeSat enters
    along the tool axis; a lateral approach hits a panel). The net is see-through: the panels
    collide but are not drawn; the camera sees the cage's four edge rods."""
    width = cfg.links["link6"]["width_m"]
    cam_x = cfg.camera_offset
    rear = -width / 2
    housing_len = cam_x - 0.003 - rear  # stops just behind the lens so the camera sees out
    geo = _box(((rear + cam_x - 0.003) / 2, 0, 0), (housing_len, width, width), "tool")
    tool_x = cfg.dh[6].a_prev
    cage = cfg.tool_cage
    half = cage["inner_width_m"] / 2 + cage["bar_m"] / 2
    bar = cage["bar_m"]
    length = cage["depth_end_m"] - tool_x
    mid = tool_x + length / 2
    span = cage["inner_width_m"] + 2 * bar
    for s in (-1, 1):  # four net panels (collision): the cage is open only at its mouth
        geo += _box((mid, s * half, 0), (length, bar, span), None, visual=False)
        geo += _box((mid, 0, s * half), (length, span, bar), None, visual=False)
    for sy in (-1, 1):  # what the camera sees of the see-through net: its edge rods
        for sz in (-1, 1):
            geo += _box((mid, sy * half, sz * half), (length, bar, bar), "tool", collision=False)
    return geo


CUBESAT_MESH = "cubesat_1u.obj"


def build_cubesat_urdf(cfg: RobotConfig) -> str:
    """URDF text of the 1U CubeSat target: a uniform cube, centre of mass at its centre.

    The visual is ``cubesat_1u.obj`` (same cube, one full texture per face, so the world's
    solar-cell texture maps onto every face); the collision geometry is the box.
    """
    edge, mass = cfg.cubesat_edge, cfg.cubesat_mass
    inertia = solid_box_inertia(mass, (edge,) * 3)
    return ('<?xml version="1.0"?>\n'
            '<!-- Generated by `procan urdf` from config/robot.yaml: do not edit by hand. -->\n'
            '<robot name="cubesat_1u">\n'
            '  <material name="cubesat"><color rgba="1 1 1 1"/></material>\n'
            '  <link name="cubesat">\n'
            + _inertial(mass, (0, 0, 0), inertia)
            + f'    <visual>\n      <origin xyz="0 0 0" rpy="0 0 0"/>\n'
            f'      <geometry><mesh filename="{CUBESAT_MESH}" scale="{_v((edge,) * 3)}"/></geometry>\n'
            f'      <material name="cubesat"/>\n    </visual>\n'
            f'    <collision>\n      <origin xyz="0 0 0" rpy="0 0 0"/>\n'
            f'      <geometry><box size="{_v((edge,) * 3)}"/></geometry>\n    </collision>\n'
            + '  </link>\n</robot>\n')


def build_unit_cube_obj() -> str:
    """Wavefront OBJ of a unit cube centred at the origin, each face UV-mapped to the whole texture."""
    lines = ["# unit cube, one full texture per face (generated by procan_ros.urdf_builder)"]
    faces = []  # (normal, u axis, v axis)
    for axis in range(3):
        for sign in (1, -1):
            n = np.zeros(3)
            n[axis] = sign
            u = np.zeros(3)
            u[(axis + 1) % 3] = 1
            v = np.cross(n, u)
            faces.append((n, u, v))
    lines += ["vt 0 0", "vt 1 0", "vt 1 1", "vt 0 1"]
    for k, (n, u, v) in enumerate(faces):
        for du, dv in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
            p = 0.5 * n + 0.5 * du * u + 0.5 * dv * v
            lines.append("v " + _v(p))
        lines.append("vn " + _v(n))
    for k in range(6):
        a = 4 * k
        lines.append(f"f {a + 1}/1/{k + 1} {a + 2}/2/{k + 1} {a + 3}/3/{k + 1}")
        lines.append(f"f {a + 1}/1/{k + 1} {a + 3}/3/{k + 1} {a + 4}/4/{k + 1}")
    return "\n".join(lines) + "\n"
