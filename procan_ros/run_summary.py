"""The figures of a run, computed from its bag (``summary.json``; used by ``procan run`` and
``procan report``). Times are sim time (s) from the bag's receive stamps (the recorder runs on
/clock); positions m, angles rad, torques N·m, energy mAh and J.
"""
from __future__ import annotations

from pathlib import Path
from typing import Dict, List, Optional

import numpy as np
from rclpy.serialization import deserialize_message
from scipy.spatial.transform import Rotation

from procan_ros import dynamics as dyn
from procan_ros.bag_io import open_reader
from procan_ros.nodes.node_runtime import message_class, seconds_from_stamp
from procan_ros.robot_config import JOINT_NAMES, load_robot_config
from procan_ros.self_clearance import SelfClearance

TOPICS = ["/joint_states", "/base/odom", "/target/ground_truth", "/tool/captured", "/power/battery",
          "/controller/phase", "/diagnostics", "/clock"]


def read_series(bag_dir: Path | str) -> Dict[str, List]:
    """Deserialized messages of the summary topics: topic -> [(t_s, msg)] in time order."""
    reader = open_reader(bag_dir)
    types = {name: message_class(info.msgtype) for name, info in reader.topics.items() if name in TOPICS}
    out: Dict[str, List] = {t: [] for t in TOPICS}
    for m in reader.messages([t for t in TOPICS if t in types]):
        out[m.topic].append((m.timestamp_ns * 1e-9, deserialize_message(m.data, types[m.topic])))
    return out


def _diag_value(series, name: str, key: str) -> Optional[str]:
    value = None
    for _, msg in series:
        for status in msg.status:
            if status.name == name:
                for kv in status.values:
                    if kv.key == key:
                        value = kv.value
    return value


def summarize(bag_dir: Path | str, scenario=None, wall_time_s: Optional[float] = None) -> Dict:
    """The INTERFACES.md summary of a run from its bag."""
    s = read_series(bag_dir)
    joints = s["/joint_states"]
    odom = s["/base/odom"]
    summary: Dict = {"scenario": getattr(scenario, "name", None)}
    captured_times = [t for t, m in s["/tool/captured"] if m.data]
    summary["captured"] = bool(captured_times)
    summary["time_to_capture_s"] = round(captured_times[0], 3) if captured_times else None
    phases = [(round(t, 3), m.data) for t, m in s["/controller/phase"]]
    summary["phases"] = phases
    summary["final_phase"] = phases[-1][1] if phases else None
    # the study's tables give each figure's mean beside its maximum (PROCAN.md §7) over its runs,
    # which ended at the capture: our means are until the capture, or over the whole run
    # without one (``*_mean_*``; the bag's receive times, as the capture's)
    mean_until = captured_times[0] if captured_times else np.inf

    if odom:
        pos = np.array([[m.pose.pose.position.x, m.pose.pose.position.y, m.pose.pose.position.z]
                        for _, m in odom])
        quat = np.array([[m.pose.pose.orientation.x, m.pose.pose.orientation.y,
                          m.pose.pose.orientation.z, m.pose.pose.orientation.w] for _, m in odom])
        # from the base's start pose, which is the origin of `world`
        disp = np.linalg.norm(pos, axis=1)
        summary["base_displacement_max_m"] = float(disp.max())
        summary["base_displacement_max_axis_m"] = dict(zip("xyz", np.abs(pos).max(axis=0).tolist()))
        euler = Rotation.from_quat(quat).as_euler("xyz")  # α, β, γ about the inertial X, Y, Z
        summary["base_attitude_max_rad"] = dict(zip(("alpha", "beta", "gamma"),
                                                     np.abs(euler).max(axis=0).tolist()))
        # the study's runs ended at the capture (its retraction was not evaluated): the same span
        t_odom = np.array([t for t, _ in odom])
        # the rotation angle from the start (rad): Euler angles lose their meaning beyond ~1 rad
        # (exp1's light base, wip/light-base-rise: 1.80 rad with α 2.39 and γ 2.23)
        angle = Rotation.from_quat(quat).magnitude()
        summary["base_rotation_max_rad"] = float(angle.max())
        span = t_odom <= mean_until
        if np.any(span):
            summary["base_displacement_mean_axis_m"] = dict(zip("xyz", np.abs(pos[span]).mean(axis=0).tolist()))
            summary["base_attitude_mean_rad"] = dict(zip(("alpha", "beta", "gamma"),
                                                         np.abs(euler[span]).mean(axis=0).tolist()))
        if captured_times and np.any(t_odom <= captured_times[0]):
            summary["base_attitude_max_until_capture_rad"] = dict(zip(
                ("alpha", "beta", "gamma"), np.abs(euler[t_odom <= captured_times[0]]).max(axis=0).tolist()))
            summary["base_rotation_max_until_capture_rad"] = float(angle[t_odom <= captured_times[0]].max())
    if joints:
        eff = np.array([m.effort for _, m in joints])
        vel = np.array([m.velocity for _, m in joints])
        summary["joint_torque_max_nm"] = dict(zip(JOINT_NAMES, np.abs(eff).max(axis=0).tolist()))
        span = np.array([t for t, _ in joints]) <= mean_until
        if np.any(span):
            summary["joint_torque_mean_nm"] = dict(zip(JOINT_NAMES, np.abs(eff[span]).mean(axis=0).tolist()))
        summary["joint_speed_max_rad_s"] = dict(zip(JOINT_NAMES, np.abs(vel).max(axis=0).tolist()))
        # the servos chase 15 mrad PWM steps: instantaneous peaks exceed the mean rate; the
        # 100 ms mean is what the limit ω is about. With the payload the limit ω40 is smaller
        # (j1/j2: 0.25 rad/s) and one step in 100 ms is 0.15 rad/s: the mean over 300 ms
        t = np.array([seconds_from_stamp(m.header.stamp) for _, m in joints])  # stamps, not receive times
        pos = np.array([m.position for _, m in joints])
        order = np.argsort(t, kind="stable")
        t, pos = t[order], pos[order]
        keep = np.concatenate([[True], np.diff(t) > 0])  # t = 0 is offered again until the loop closes
        t, pos = t[keep], pos[keep]
        # the world does not simulate the arm's contact with itself: how far its collision boxes
        # went into the base or the upper arm beyond their overlap at the stowed fold
        if len(pos):
            clearance = SelfClearance(dyn.build_model())
            depth, at, pair = clearance.overlap_beyond(pos[:, :len(JOINT_NAMES)],
                                                       load_robot_config().pose("stowed"))
            summary["self_overlap_m"] = depth
            summary["self_overlap_pair"] = list(pair) if pair else None
            summary["self_overlap_time_s"] = round(float(t[at]), 3) if pair else None
        held_from = captured_times[0] if captured_times else None
        mean_rate = windowed_rate(t, pos, 0.1)
        if mean_rate is not None:
            summary["joint_speed_max_100ms_rad_s"] = dict(zip(JOINT_NAMES, mean_rate[0].max(axis=0).tolist()))
        held_rate = windowed_rate(t, pos, 0.3)
        if held_rate is not None and held_from is not None and np.any(held_rate[1] >= held_from):
            rate, t_mid = held_rate
            summary["joint_speed_max_300ms_payload_rad_s"] = dict(
                zip(JOINT_NAMES, rate[t_mid >= held_from].max(axis=0).tolist()))
    battery = s["/power/battery"]
    if battery:
        last = battery[-1][1]
        used_ah = last.capacity - last.charge
        summary["energy_mah"] = 1000.0 * used_ah
        summary["energy_j"] = used_ah * 3600.0 * last.voltage
    else:
        summary["energy_mah"] = summary["energy_j"] = None
    for key, name in (("reason", "final_reason"), ("reach_min_m", "reach_min_m"), ("reach_max_m", "reach_max_m"),
                      ("target_com_distance_m", "target_com_distance_m"), ("reach_margin_m", "reach_margin_m")):
        value = _diag_value(s["/diagnostics"], "controller", key)
        if value is not None:
            summary[name] = value if key == "reason" else float(value)
    collisions = _diag_value(s["/diagnostics"], "world", "collision_events")
    summary["collisions"] = int(collisions) if collisions is not None else None
    summary["final_tcp_error_m"] = final_tcp_error(s, scenario)
    clock = s["/clock"]
    summary["sim_time_s"] = round(seconds_from_stamp(clock[-1][1].clock), 3) if clock else (
        round(joints[-1][0], 3) if joints else 0.0)
    summary["wall_time_s"] = None if wall_time_s is None else round(wall_time_s, 2)
    summary["messages"] = {t: len(v) for t, v in s.items()}
    return summary


def windowed_rate(t: np.ndarray, pos: np.ndarray, window: float):
    """|Δθ| / Δt over ``window`` s (rad/s), per joint, and the windows' mid times."""
    if len(t) < 2 or t[-1] - t[0] < window:
        return None
    j = np.searchsorted(t, t + window)
    ok = j < len(t)
    i, j = np.nonzero(ok)[0], j[ok]
    rate = np.abs(pos[j] - pos[i]) / (t[j] - t[i])[:, None]
    return rate, 0.5 * (t[i] + t[j])


def final_tcp_error(series, scenario) -> Optional[float]:
    """|CubeSat centre − TCP| (m) at the end, from the last joint state, base pose and ground truth."""
    if scenario is None or not series["/joint_states"] or not series["/base/odom"] \
            or not series["/target/ground_truth"]:
        return None
    model = dyn.build_model(scenario.base_mass)
    data = model.createData()
    js = series["/joint_states"][-1][1]
    od = series["/base/odom"][-1][1].pose.pose
    q = dyn.configuration([od.position.x, od.position.y, od.position.z],
                          [od.orientation.x, od.orientation.y, od.orientation.z, od.orientation.w],
                          js.position)
    tcp = dyn.frame_pose(model, data, q, "tcp").translation
    gt = series["/target/ground_truth"][-1][1].pose.position
    return float(np.linalg.norm(np.array([gt.x, gt.y, gt.z]) - tcp))

