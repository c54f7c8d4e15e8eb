"""recorder and player as child processes: record a live graph, survive SIGKILL, replay with timing."""
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
import warnings

import numpy as np
import pytest
import yaml
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from procan_ros import bag_io
from procan_ros.ros_env import owned_shm_segments, remove_segments

with warnings.catch_warnings():  # mcap_ros2.reader warns at import that it is deprecated
    warnings.simplefilter("ignore", DeprecationWarning)
    from mcap_ros2.reader import read_ros2_messages

TIMEOUT_S = 30  # upper bound for any child process

# A graph stand-in: publishers with the QoS of the real graph (INTERFACES.md). argv[1] is JSON:
# rounds, period_s, topics (subset of the four), wait_for (topics to see a subscriber on first).
PUBLISHER = textwrap.dedent("""
    import json, sys, time
    import numpy as np
    import rclpy
    from rclpy.duration import Duration
    from rclpy.qos import QoSProfile, DurabilityPolicy, ReliabilityPolicy, qos_profile_sensor_data
    from sensor_msgs.msg import Image, JointState
    from std_msgs.msg import Float64MultiArray, String
    cfg = json.loads(sys.argv[1])
    rclpy.init()
    node = rclpy.create_node("test_publisher")
    latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    specs = {"/joint_states": (JointState, 10), "/controller/commands": (Float64MultiArray, 10),
             "/controller/phase": (String, latched), "/camera/image_raw": (Image, qos_profile_sensor_data)}
    pubs = {t: node.create_publisher(specs[t][0], t, specs[t][1]) for t in cfg["topics"]}
    if "/controller/phase" in pubs:
        pubs["/controller/phase"].publish(String(data="SCAN"))  # before anyone listens: latched
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline and not all(pubs[t].get_subscription_count() for t in cfg["wait_for"]):
        time.sleep(0.02)
    print("matched", all(pubs[t].get_subscription_count() for t in cfg["wait_for"]), flush=True)
    start = time.monotonic()
    for i in range(cfg["rounds"]):
        if "/joint_states" in pubs:
            m = JointState(name=["j1", "j2"], position=[float(i), 0.5], velocity=[0.0, 1.0], effort=[2.0, 3.0])
            m.header.stamp = node.get_clock().now().to_msg()
            pubs["/joint_states"].publish(m)
        if "/controller/commands" in pubs:
            pubs["/controller/commands"].publish(Float64MultiArray(data=[float(i)] * 6))
        if "/camera/image_raw" in pubs:
            img = Image(height=8, width=8, encoding="rgb8", step=24, data=bytes([i % 256]) * 192)
            img.header.frame_id = "camera_optical"
            pubs["/camera/image_raw"].publish(img)
        time.sleep(max(0.0, start + (i + 1) * cfg["period_s"] - time.monotonic()))
    for t, p in pubs.items():
        if t != "/camera/image_raw":
            p.wait_for_all_acked(Duration(seconds=5))
    print("published", cfg["rounds"], flush=True)
    if cfg.get("linger"):
        sys.stdin.read()  # stay in the graph until the test closes stdin
    node.destroy_node()
    rclpy.try_shutdown()
""")

# Receives `count` JointState messages on /joint_states (and /clock if asked); prints JSON.
SUBSCRIBER = textwrap.dedent("""
    import json, sys, time
    import rclpy
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    cfg = json.loads(sys.argv[1])
    rclpy.init()
    node = rclpy.create_node("test_subscriber")
    got, clock = [], []
    if cfg["clock"]:
        node.create_subscription(Clock, "/clock", lambda m: clock.append(m.clock.sec * 10**9 + m.clock.nanosec), 10)
    node.create_subscription(JointState, "/joint_states", lambda m: got.append((time.monotonic(), m.position[0])), 10)
    print("ready", flush=True)
    deadline = time.monotonic() + cfg["timeout_s"]
    while len(got) < cfg["count"] and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.05)
    for _ in range(5):  # the last /clock may trail the last message
        rclpy.spin_once(node, timeout_sec=0.02)
    print(json.dumps({"received": got, "clock": clock}), flush=True)
    node.destroy_node()
    rclpy.try_shutdown()
""")


@pytest.fixture
def spawn(ros_environment):
    """Start child processes in the isolated ROS environment; stop leftovers at teardown."""
    children = []

    def start(argv, stdin=subprocess.DEVNULL):
        proc = subprocess.Popen(argv, env=ros_environment, stdin=stdin, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
        children.append(proc)
        return proc

    yield start
    for proc in children:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=10)


def node_argv(module, **params):
    argv = [sys.executable, "-m", f"procan_ros.nodes.{module}", "--ros-args"]
    for key, value in params.items():
        argv += ["-p", f"{key}:={value}"]
    return argv


def publisher_argv(**cfg):
    return [sys.executable, "-c", PUBLISHER, json.dumps(cfg)]


def stop(proc, sig=signal.SIGINT):
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=TIMEOUT_S)
    return proc.returncode, out, err


def wait_until(condition, timeout_s, what):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


def test_recorder_records_the_graph_with_offered_qos_and_closes_on_sigint(spawn, tmp_path):
    bag = tmp_path / "run"
    wall_start = time.time_ns()
    recorder = spawn(node_argv("recorder", output=bag))
    rounds = 40
    pub = spawn(publisher_argv(rounds=rounds, period_s=0.01,
                               topics=["/joint_states", "/controller/commands", "/controller/phase", "/camera/image_raw"],
                               wait_for=["/joint_states", "/controller/commands", "/controller/phase", "/camera/image_raw"]))
    out, err = pub.communicate(timeout=TIMEOUT_S)
    assert "matched True" in out and f"published {rounds}" in out, err
    rc, _, err = stop(recorder)
    assert rc == 0, err
    assert "closed" in err and "Traceback" not in err

    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == 9
    meta = {t["topic_metadata"]["name"]: t for t in info["topics_with_message_count"]}
    qos = {name: t["topic_metadata"]["offered_qos_profiles"][0] for name, t in meta.items()}
    assert qos["/camera/image_raw"]["reliability"] == "best_effort"
    assert qos["/controller/phase"]["durability"] == "transient_local"
    assert qos["/joint_states"]["reliability"] == "reliable"
    assert meta["/joint_states"]["message_count"] == rounds
    assert meta["/controller/commands"]["message_count"] == rounds
    assert meta["/controller/phase"]["message_count"] == 1  # latched before the recorder subscribed
    assert rounds // 2 <= meta["/camera/image_raw"]["message_count"] <= rounds
    assert meta["/diagnostics"]["message_count"] >= 1  # its own statistics, recorded like rosbag2 -a

    with AnyReader([bag], default_typestore=get_typestore(Stores.EMPTY)) as reader:
        conns = [c for c in reader.connections if c.topic == "/joint_states"]
        rows = [(t, reader.deserialize(raw, c.msgtype)) for c, t, raw in reader.messages(connections=conns)]
        phase = [reader.deserialize(raw, c.msgtype).data for c, _, raw in reader.messages()
                 if c.topic == "/controller/phase"]
        diag = [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages() if c.topic == "/diagnostics"]
    assert [m.position[0] for _, m in rows] == [float(i) for i in range(rounds)]
    stamps = [t for t, _ in rows]
    assert stamps == sorted(stamps) and abs(stamps[0] - wall_start) < 60e9  # receive time, wall clock
    assert phase == ["SCAN"]
    names = {s.name for s in diag[-1].status}
    assert "recorder" in names and "recorder: /joint_states" in names

    decoded = {}
    for m in read_ros2_messages(str(bag / "run_0.mcap")):
        decoded.setdefault(m.channel.topic, []).append(m.ros_msg)
    assert [list(m.data) for m in decoded["/controller/commands"]] == [[float(i)] * 6 for i in range(rounds)]
    assert all(bytes(m.data) == bytes([m.data[0]]) * 192 for m in decoded["/camera/image_raw"])


def test_recorder_limits_image_rate_and_says_so(spawn, tmp_path):
    bag = tmp_path / "limited"
    recorder = spawn(node_argv("recorder", output=bag, image_max_rate_hz=5.0,
                               topics="[/camera/image_raw,/joint_states]", exclude="[/joint_states]"))
    pub = spawn(publisher_argv(rounds=50, period_s=0.02, topics=["/camera/image_raw", "/joint_states"],
                               wait_for=["/camera/image_raw"]))
    out, err = pub.communicate(timeout=TIMEOUT_S)
    assert "matched True" in out, err
    rc, _, err = stop(recorder)
    assert rc == 0, err
    assert "image_max_rate_hz=5.0" in err  # the log line
    reader = bag_io.open_reader(bag)
    assert set(reader.topics) == {"/camera/image_raw"}  # topics filter, exclude wins
    assert 3 <= reader.topics["/camera/image_raw"].message_count <= 8  # 50 images in ~1 s at <= 5 Hz
    stamps = [m.timestamp_ns for m in reader.messages()]
    assert min(np.diff(stamps)) >= 0.2e9 - 1e6
    assert reader.custom_data["procan_ros.recorder.image_max_rate_hz"] == "5.0"
    assert json.loads(reader.custom_data["procan_ros.recorder.throttled_topics"])["/camera/image_raw"] > 30
    from mcap.reader import make_reader
    with open(bag / "limited_0.mcap", "rb") as f:
        records = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    assert records["procan_ros.recorder"]["image_max_rate_hz"] == "5.0"


def test_recorder_killed_with_sigkill_leaves_a_readable_partial_bag(spawn, tmp_path):
    bag = tmp_path / "crash"
    recorder = spawn(node_argv("recorder", output=bag, topics="[/joint_states]"))
    rounds = 150
    pub = spawn(publisher_argv(rounds=rounds, period_s=0.01, topics=["/joint_states"],
                               wait_for=["/joint_states"], linger=True), stdin=subprocess.PIPE)
    mcap = bag / "crash_0.mcap"
    # ~20 kB of JointStates never fill a 1 MiB chunk: they reach the file by the 1 s flush
    wait_until(lambda: mcap.exists() and len(list(bag_io.read_messages_recovering(mcap))) == rounds,
               TIMEOUT_S, f"{rounds} messages flushed to {mcap}")
    owned = owned_shm_segments(recorder.pid)
    recorder.kill()
    recorder.communicate(timeout=TIMEOUT_S)
    assert recorder.returncode == -signal.SIGKILL
    remove_segments(owned)  # a SIGKILLed process cannot remove its shared-memory segments
    pub.communicate(input="", timeout=TIMEOUT_S)  # closes its stdin: it leaves the graph
    assert not (bag / "metadata.yaml").exists()
    reader = bag_io.open_reader(bag)
    assert not reader.complete
    got = list(reader.messages(["/joint_states"]))
    assert [deserialize_message(m.data, JointState).position[0] for m in got] == [float(i) for i in range(rounds)]
    assert reader.topics["/joint_states"].offered_qos_profiles[0]["reliability"] == "reliable"


def test_player_replays_a_bag_with_scaled_timing_and_clock(spawn, tmp_path):
    bag = tmp_path / "to_play"
    t0 = 5_000_000_000
    with bag_io.BagWriter(bag) as writer:
        writer.add_topic("/joint_states", "sensor_msgs/msg/JointState", offered_qos_profiles=[bag_io.qos_profile()])
        writer.add_topic("/controller/phase", "std_msgs/msg/String")
        writer.write("/controller/phase", serialize_message(String(data="SCAN")), t0)
        for i in range(20):
            m = JointState(name=["j1"], position=[float(i)], velocity=[0.0], effort=[0.0])
            writer.write("/joint_states", serialize_message(m), t0 + 2_000_000_000 + i * 50_000_000)
    sub = spawn([sys.executable, "-c", SUBSCRIBER, json.dumps({"count": 20, "clock": True, "timeout_s": 25})])
    assert sub.stdout.readline().strip() == "ready"
    player = spawn(node_argv("player", bag=bag, rate=2.0, start_offset_s=1.5, publish_clock=True,
                             topics="[/joint_states]", wait_for_subscribers_s=20.0))
    out, err = sub.communicate(timeout=TIMEOUT_S)
    player_out, player_err = player.communicate(timeout=TIMEOUT_S)
    assert player.returncode == 0, player_err
    result = json.loads(out.strip().splitlines()[-1])
    times = np.array([t for t, _ in result["received"]])
    assert [v for _, v in result["received"]] == [float(i) for i in range(20)], (err, player_err)
    gaps = np.diff(times)
    assert abs(np.median(gaps) - 0.025) < 0.008, gaps  # 50 ms apart in the bag, rate 2
    assert abs(times[-1] - times[0] - 19 * 0.025) < 0.15, times[-1] - times[0]
    assert result["clock"] and max(result["clock"]) == t0 + 2_000_000_000 + 19 * 50_000_000
    assert min(result["clock"]) >= t0 + 1_500_000_000  # start_offset_s skips the first 1.5 s
    assert "played 20 messages" in player_err


def test_recorder_rejects_bad_parameters_with_exit_2(spawn, tmp_path):
    (tmp_path / "used").mkdir()
    (tmp_path / "used" / "keep.txt").write_text("x")
    cases = [(node_argv("recorder"), "'output'"),
             (node_argv("recorder", output=tmp_path / "used"), "'output'"),
             (node_argv("recorder", output=tmp_path / "new", discovery_period_s=0.0), "'discovery_period_s'")]
    procs = [(spawn(argv), expect) for argv, expect in cases]
    for proc, expect in procs:
        _, err = proc.communicate(timeout=TIMEOUT_S)
        assert proc.returncode == 2, err
        assert expect in err and "Traceback" not in err, err
    assert not (tmp_path / "new").exists()
    assert os.listdir(tmp_path / "used") == ["keep.txt"]


def test_player_rejects_bad_parameters_with_exit_2(spawn, tmp_path):
    with bag_io.BagWriter(tmp_path / "ok") as writer:
        writer.add_topic("/joint_states", "sensor_msgs/msg/JointState")
    cases = [(node_argv("player"), "'bag'"),
             (node_argv("player", bag=tmp_path / "missing"), "'bag'"),
             (node_argv("player", bag=tmp_path / "ok", rate=0.0), "'rate'"),
             (node_argv("player", bag=tmp_path / "ok", rate="fast"), "rate"),
             (node_argv("player", bag=tmp_path / "ok", topics="[/nothing]"), "'topics'")]
    procs = [(spawn(argv), expect) for argv, expect in cases]
    for proc, expect in procs:
        _, err = proc.communicate(timeout=TIMEOUT_S)
        assert proc.returncode == 2, err
        assert expect in err and "Traceback" not in err, err
