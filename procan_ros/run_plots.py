"""Plots of a recorded run, like the study's figures (PNG files in the run directory).

* ``base_displacement.png``: base position in 3D (the study's base-displacement figures);
* ``base_attitude.png``: base Euler angles α, β, γ about the inertial X, Y, Z vs time;
* ``joints.png``: joint angles and measured torques vs time;
* ``tcp_distance.png``: TCP–CubeSat distance vs time with the controller phases.
"""
from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from procan_ros import dynamics as dyn  # noqa: E402
from procan_ros.robot_config import JOINT_NAMES  # noqa: E402
from procan_ros.run_summary import read_series  # noqa: E402


def write_plots(bag_dir: Path | str, out_dir: Path | str, scenario=None) -> List[Path]:
    """Write the run's plots into ``out_dir``; returns the files written."""
    s = read_series(bag_dir)
    out = Path(out_dir)
    written: List[Path] = []
    odom, joints = s["/base/odom"], s["/joint_states"]
    if odom:
        t = np.array([x for x, _ in odom])
        pos = np.array([[m.pose.pose.position.x, m.pose.pose.position.y, m.pose.pose.position.z]
                        for _, m in odom]) * 100
        fig = plt.figure(figsize=(6, 5))
        ax = fig.add_subplot(projection="3d")
        ax.plot(pos[:, 0], pos[:, 1], pos[:, 2])
        ax.scatter(*pos[0], color="green", label="start")
        ax.scatter(*pos[-1], color="red", label="end")
        ax.set_xlabel("x (cm)"), ax.set_ylabel("y (cm)"), ax.set_zlabel("z (cm)")
        ax.set_title("base displacement")
        ax.legend()
        written.append(_save(fig, out / "base_displacement.png"))
        quat = np.array([[m.pose.pose.orientation.x, m.pose.pose.orientation.y,
                          m.pose.pose.orientation.z, m.pose.pose.orientation.w] for _, m in odom])
        euler = Rotation.from_quat(quat).as_euler("xyz")
        fig, ax = plt.subplots(figsize=(7, 3.5))
        for k, name in enumerate(("α (X)", "β (Y)", "γ (Z)")):
            ax.plot(t, euler[:, k], label=name)
        ax.set_xlabel("sim time (s)"), ax.set_ylabel("rad"), ax.set_title("base attitude")
        ax.legend(), ax.grid(alpha=0.3)
        written.append(_save(fig, out / "base_attitude.png"))
    if joints:
        t = np.array([x for x, _ in joints])
        q = np.array([m.position for _, m in joints])
        tau = np.array([m.effort for _, m in joints])
        fig, axes = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
        for j, name in enumerate(JOINT_NAMES):
            axes[0].plot(t, q[:, j], label=name)
            axes[1].plot(t, tau[:, j], label=name)
        axes[0].set_ylabel("angle (rad)"), axes[1].set_ylabel("torque (N·m)")
        axes[1].set_xlabel("sim time (s)"), axes[0].set_title("joints")
        axes[0].legend(ncol=6, fontsize=7)
        for ax in axes:
            ax.grid(alpha=0.3)
        written.append(_save(fig, out / "joints.png"))
    distance = _tcp_distance(s, scenario)
    if distance is not None:
        t, d = distance
        fig, ax = plt.subplots(figsize=(7, 3.5))
        ax.plot(t, d * 100)
        for tp, m in s["/controller/phase"]:
            ax.axvline(tp, color="grey", lw=0.8, ls="--")
            ax.text(tp, ax.get_ylim()[1] * 0.95, m.data, rotation=90, fontsize=7, va="top")
        ax.set_xlabel("sim time (s)"), ax.set_ylabel("cm"), ax.set_title("TCP – CubeSat centre distance")
        ax.grid(alpha=0.3)
        written.append(_save(fig, out / "tcp_distance.png"))
    return written


def _tcp_distance(s, scenario) -> Optional[tuple]:
    if scenario is None or not s["/joint_states"] or not s["/base/odom"] or not s["/target/ground_truth"]:
        return None
    model = dyn.build_model(scenario.base_mass)
    data = model.createData()
    odom = {_stamp(m): m.pose.pose for _, m in s["/base/odom"]}
    truth = {_stamp(m): m.pose.position for _, m in s["/target/ground_truth"]}
    ts, ds = [], []
    for t, js in s["/joint_states"]:
        key = _stamp(js)
        if key not in odom or key not in truth or len(js.position) != 6:
            continue
        b, g = odom[key], truth[key]
        q = dyn.configuration([b.position.x, b.position.y, b.position.z],
                              [b.orientation.x, b.orientation.y, b.orientation.z, b.orientation.w], js.position)
        tcp = dyn.frame_pose(model, data, q, "tcp").translation
        ts.append(t)
        ds.append(np.linalg.norm(np.array([g.x, g.y, g.z]) - tcp))
    return (np.array(ts), np.array(ds)) if ts else None


def _stamp(msg) -> int:
    return msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
