"""The ``range_fusion`` node on a synthetic stream: a cube seen by the arm's camera while joint 1
sweeps, with a moved base; estimates in base_link match the truth; bad input is counted; while
``/tool/captured`` is true nothing is published (HELD), and the track starts again after it."""
import math
import subprocess
import sys
import time

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseWithCovarianceStamped
from nav_msgs.msg import Odometry
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import CameraInfo, JointState, PointCloud2, PointField, Range
from std_msgs.msg import Bool, Header

from procan_ros.cube_geometry import box_edges, ray_hits
from procan_ros.detection_msg import boxes_to_msg
from procan_ros.nodes.node_runtime import stamp_from_seconds
from procan_ros.robot_config import JOINT_NAMES
from procan_ros.sensor_poses import SensorPoses
from procan_ros.world_sim import CameraModel
from node_process import stop_node

RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
BASE_P = np.array([0.01, -0.02, 0.03])
YAW = 0.2
BASE_Q = np.array([0.0, 0.0, math.sin(YAW / 2), math.cos(YAW / 2)])
JOINTS = np.array([0.0, 0.9, 1.2, 0.0, 0.6, 0.0])


def scene(n=120):
    """Camera pose per step, the cube centre 0.3 m in front of the first camera pose."""
    poses = SensorPoses()
    steps = []
    for k in range(n):
        t = 0.02 * k
        q = JOINTS + np.array([0.15 * math.sin(1.5 * t), 0.05 * math.sin(t), 0, 0, 0, 0])
        poses.add_joints(t, q)
        poses.add_base(t, BASE_P, BASE_Q)
        steps.append((t, q, poses.poses(t)[1]))
    cam_p, cam_r = steps[0][2]["camera_optical"]
    centre = cam_p + 0.3 * cam_r[:, 2] + 0.01 * cam_r[:, 0]
    return steps, centre


def test_range_fusion_node_tracks_and_counts_bad_input(ros_environment):
    proc = subprocess.Popen([sys.executable, "-m", "procan_ros.nodes.range_fusion", "--ros-args",
                             "-p", "hypotheses:=256", "-p", "clouds:=2", "-p", "self_occlusion_margin_px:=4.0"],
                            env=ros_environment,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("range_fusion_probe", context=ctx)
    ex = rclpy.executors.SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    estimates, counts, status = [], {}, []
    node.create_subscription(PoseWithCovarianceStamped, "/target/estimate", estimates.append, RELIABLE)
    node.create_subscription(DiagnosticStatus, "/target/status", status.append, LATCHED)

    def on_diag(msg):
        for s in msg.status:
            if s.name == "range_fusion":
                counts.update({kv.key: kv.value for kv in s.values})

    node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, RELIABLE)
    pub = {name: node.create_publisher(cls, topic, qos) for name, cls, topic, qos in (
        ("det", PointCloud2, "/detector/detections", qos_profile_sensor_data),
        ("info", CameraInfo, "/camera/camera_info", qos_profile_sensor_data),
        ("laser", Range, "/laser/range", qos_profile_sensor_data),
        ("joints", JointState, "/joint_states", RELIABLE),
        ("odom", Odometry, "/base/odom", RELIABLE),
        ("captured", Bool, "/tool/captured", LATCHED))}
    cam_model = CameraModel.from_diagonal_fov(853, 480, 90.0)
    fx, fy, cx, cy = cam_model.k[0, 0], cam_model.k[1, 1], cam_model.k[0, 2], cam_model.k[1, 2]
    cube_rot = np.eye(3)
    steps, centre = scene(200)      # 120 tracked, 40 held, 40 released

    def spin(seconds):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            ex.spin_once(timeout_sec=0.01)

    try:
        deadline = time.monotonic() + 30
        while any(p.get_subscription_count() == 0 for p in pub.values()) and time.monotonic() < deadline:
            spin(0.05)
        header = Header(stamp=stamp_from_seconds(0.0), frame_id="camera_optical")
        deadline = time.monotonic() + 10
        while int(counts.get("detections_before_camera_info", 0)) < 1 and time.monotonic() < deadline:
            pub["det"].publish(boxes_to_msg([(300, 200, 400, 300, 0.9)], header))  # before camera_info
            spin(0.5)
        early = int(counts["detections_before_camera_info"])
        info = CameraInfo(header=header, width=853, height=480)
        info.k = [float(v) for v in cam_model.k.ravel()]
        pub["info"].publish(info)
        spin(0.3)
        def feed(i, t, q, poses):
            stamp = stamp_from_seconds(t)
            js = JointState(header=Header(stamp=stamp), name=list(JOINT_NAMES), position=[float(v) for v in q])
            if i == 30:
                js.position[2] = float("nan")  # malformed: dropped and counted
            pub["joints"].publish(js)
            od = Odometry(header=Header(stamp=stamp, frame_id="world"), child_frame_id="base_link")
            od.pose.pose.position.x, od.pose.pose.position.y, od.pose.pose.position.z = BASE_P.tolist()
            od.pose.pose.orientation.z, od.pose.pose.orientation.w = float(BASE_Q[2]), float(BASE_Q[3])
            pub["odom"].publish(od)
            if i % 3 == 0:  # camera at ~17 Hz
                cam_p, cam_r = poses["camera_optical"]
                e, _, _ = box_edges(centre, cube_rot[None], 0.05, cam_p, cam_r, fx, fy, cx, cy)
                h = Header(stamp=stamp, frame_id="camera_optical")
                msg = boxes_to_msg([tuple(e[0]) + (0.95,), (10, 10, 30, 30, 0.1)], h)  # + a low-score box
                if i == 45:
                    msg.fields = [PointField(name="x", offset=0, datatype=PointField.FLOAT32, count=1)]
                pub["det"].publish(msg)
            if i % 2 == 1:  # laser at 25 Hz
                las_p, las_r = poses["laser"]
                d, _, hit = ray_hits(centre, cube_rot[None], 0.05, las_p, las_r[:, 0])
                r = Range(header=Header(stamp=stamp, frame_id="laser"), min_range=0.02, max_range=2.0,
                          range=float(d[0]) if hit[0] else float("inf"))
                if i == 51:
                    r.range = float("nan")
                if i == 53:
                    r.range = -1.0
                pub["laser"].publish(r)
            spin(0.03)

        for i in range(120):
            feed(i, *steps[i])
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and not (
                counts.get("detections_malformed") == "1" and counts.get("laser_out_of_range") == "1"
                and int(counts.get("estimates_published", 0)) >= 20):
            spin(0.1)
        tracked = list(estimates)
        tracked_status = status[-1].message
        pub["captured"].publish(Bool(data=True))
        spin(0.3)
        for i in range(120, 160):
            feed(i, *steps[i])
        spin(1.0)
        held = (len(estimates) - len(tracked), status[-1].message, int(counts.get("measurements_while_held", 0)))
        pub["captured"].publish(Bool(data=False))
        spin(0.3)
        for i in range(160, 200):
            feed(i, *steps[i])
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and len(estimates) < len(tracked) + 5:
            spin(0.1)
        assert proc.poll() is None, "range_fusion died"
    finally:
        out = stop_node(proc, ex, node, ctx)
    assert proc.returncode == 0, out
    assert int(counts["detections_before_camera_info"]) == early >= 1, counts  # none after camera_info
    assert counts["detections_malformed"] == "1", counts
    assert counts["laser_dropouts"] == "1" and counts["laser_out_of_range"] == "1", counts
    assert counts["joint_states_rejected"] == "1", counts
    assert "box_edges_self_occluded" in counts, counts   # the self-occlusion count is published
    assert int(counts["laser_used"]) > 10, counts
    assert len(tracked) >= 20
    assert held[:2] == (0, "HELD") and held[2] >= 20, held        # nothing published while held
    assert len(estimates) >= len(tracked) + 5                      # a new track after the release
    assert status[-1].message == "TRACKING"
    last = tracked[-1]
    assert last.header.frame_id == "base_link"
    r_b = np.array([[math.cos(YAW), -math.sin(YAW), 0], [math.sin(YAW), math.cos(YAW), 0], [0, 0, 1]])
    truth_b = r_b.T @ (centre - BASE_P)
    p = last.pose.pose.position
    err = np.array([p.x, p.y, p.z]) - truth_b
    cov = np.array(last.pose.covariance).reshape(6, 6)[:3, :3]
    assert np.linalg.norm(err) < 0.005, err
    assert err @ np.linalg.solve(cov, err) < 16.3  # inside the 99.9 % ellipsoid
    assert tracked_status == "TRACKING"
    o = last.pose.pose.orientation  # the cube is axis-aligned in world: base_link sees it yawed by -YAW
    q_b = np.array([o.x, o.y, o.z, o.w])
    from scipy.spatial.transform import Rotation
    from procan_ros.target_estimator import attitude_difference
    r_cube_b = Rotation.from_quat(q_b).as_matrix()
    angle = attitude_difference(np.eye(3), r_b @ r_cube_b)
    assert angle < np.radians(5)
    assert "dropped" in out
