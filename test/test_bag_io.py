"""bag_io: rosbag2/MCAP bags written incrementally, read back by two independent readers."""
import shutil
import warnings

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from nav_msgs.msg import Odometry
from sensor_msgs.msg import Image, JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from procan_ros import bag_io

with warnings.catch_warnings():  # mcap_ros2.reader warns at import that it is deprecated
    warnings.simplefilter("ignore", DeprecationWarning)
    from mcap_ros2.reader import read_ros2_messages

T0 = 1_700_000_000_000_000_000  # ns
TYPES = {"/joint_states": JointState, "/camera/image_raw": Image,
         "/controller/commands": Float64MultiArray, "/base/odom": Odometry}
TYPE_NAMES = {"/joint_states": "sensor_msgs/msg/JointState", "/camera/image_raw": "sensor_msgs/msg/Image",
              "/controller/commands": "std_msgs/msg/Float64MultiArray", "/base/odom": "nav_msgs/msg/Odometry"}
SENSOR_QOS = bag_io.qos_profile(reliability="best_effort", depth=5)


def make(topic, i):
    """A message of ``topic`` whose content depends on ``i``."""
    if topic == "/joint_states":
        m = JointState(name=[f"j{k}" for k in range(1, 7)], position=[0.1 * i + k for k in range(6)],
                       velocity=[-0.01 * i] * 6, effort=[0.5 * k for k in range(6)])
        m.header.frame_id = "base_link"
    elif topic == "/camera/image_raw":
        m = Image(height=3, width=4, encoding="rgb8", is_bigendian=0, step=12)
        m.data = (np.arange(36, dtype=np.uint8) + i).tobytes()
        m.header.frame_id = "camera_optical"
    elif topic == "/controller/commands":
        m = Float64MultiArray(data=[float(i), -1.5, 2.25, 0.0, 1e-3, 7.0])
        m.layout.dim = [MultiArrayDimension(label="joints", size=6, stride=6)]
    else:
        m = Odometry(child_frame_id="base_link")
        m.header.frame_id = "world"
        m.pose.pose.position.x = 0.01 * i
        m.pose.pose.orientation.w = 1.0
        m.pose.covariance = [float(k) for k in range(36)]
        m.twist.twist.angular.z = -0.2 * i
    if hasattr(m, "header"):
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(T0 + i * 10_000_000, 1_000_000_000)
    return m


def expected_messages(n=25):
    """(topic, timestamp_ns, message), interleaved over the four topics, 10 ms apart per round."""
    out = []
    for i in range(n):
        for k, topic in enumerate(TYPES):
            out.append((topic, T0 + i * 10_000_000 + k * 1_000, make(topic, i)))
    return out


def write_bag(path, messages, **kwargs):
    with bag_io.BagWriter(path, **kwargs) as writer:
        for topic in TYPES:
            writer.add_topic(topic, TYPE_NAMES[topic], offered_qos_profiles=[
                SENSOR_QOS if topic == "/camera/image_raw" else bag_io.qos_profile()])
        for topic, ts, msg in messages:
            writer.write(topic, serialize_message(msg), ts)
    return path


@pytest.fixture
def bag(tmp_path):
    messages = expected_messages()
    return write_bag(tmp_path / "run_bag", messages), messages


def test_definition_is_complete_ros2msg_text_and_hash_matches_rosbags():
    encoding, text = bag_io.message_definition("nav_msgs/msg/Odometry")
    assert encoding == "ros2msg"
    sections = text.split("=" * 80 + "\n")
    names = [s.splitlines()[0] for s in sections[1:]]
    assert {"MSG: std_msgs/msg/Header", "MSG: builtin_interfaces/msg/Time",
            "MSG: geometry_msgs/msg/PoseWithCovariance", "MSG: geometry_msgs/msg/Quaternion",
            "MSG: geometry_msgs/msg/Vector3"} <= set(names)
    assert len(names) == len(set(names))  # each dependency once
    assert "string child_frame_id" in sections[0]
    store = get_typestore(Stores.ROS2_JAZZY)
    for t in TYPE_NAMES.values():
        assert bag_io.type_hash(t) == store.hash_rihs01(t)
    assert bag_io.message_definition("no_such_pkg/msg/Nothing") == ("", "")
    assert bag_io.type_hash("no_such_pkg/msg/Nothing") == ""


def test_rosbags_anyreader_reads_every_message_back(bag):
    path, messages = bag
    with AnyReader([path], default_typestore=get_typestore(Stores.EMPTY)) as reader:  # types from the bag
        got = [(c.topic, c.msgtype, t, reader.deserialize(raw, c.msgtype)) for c, t, raw in reader.messages()]
    assert len(got) == len(messages) == 100
    for (topic, msgtype, ts, msg), (etopic, ets, emsg) in zip(got, messages):
        assert (topic, msgtype, ts) == (etopic, TYPE_NAMES[etopic], ets)
        if hasattr(emsg, "header"):
            assert msg.header.frame_id == emsg.header.frame_id
            assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (emsg.header.stamp.sec, emsg.header.stamp.nanosec)
        if topic == "/joint_states":
            assert list(msg.name) == list(emsg.name)
            for f in ("position", "velocity", "effort"):
                np.testing.assert_array_equal(getattr(msg, f), getattr(emsg, f))
        elif topic == "/camera/image_raw":
            assert (msg.height, msg.width, msg.step, msg.encoding) == (3, 4, 12, "rgb8")
            assert bytes(msg.data) == bytes(emsg.data)
        elif topic == "/base/odom":
            assert msg.child_frame_id == "base_link"
            assert msg.pose.pose.position.x == emsg.pose.pose.position.x
            np.testing.assert_array_equal(msg.pose.covariance, np.array(emsg.pose.covariance))
            assert msg.twist.twist.angular.z == emsg.twist.twist.angular.z
        else:
            np.testing.assert_array_equal(msg.data, np.array(emsg.data))
            assert msg.layout.dim[0].label == "joints"


def test_mcap_ros2_reader_decodes_with_the_embedded_schemas(bag):
    path, messages = bag
    got = list(read_ros2_messages(str(path / "run_bag_0.mcap")))
    assert [(m.channel.topic, m.log_time_ns) for m in got] == [(t, ts) for t, ts, _ in messages]
    for m, (topic, _, emsg) in zip(got, messages):
        assert m.schema.name == TYPE_NAMES[topic] and m.schema.encoding == "ros2msg"
        assert m.channel.message_encoding == "cdr"
        assert m.channel.metadata["topic_type_hash"] == bag_io.type_hash(TYPE_NAMES[topic])
        assert yaml.safe_load(m.channel.metadata["offered_qos_profiles"])[0]["reliability"] == (
            "best_effort" if topic == "/camera/image_raw" else "reliable")
        if topic == "/joint_states":
            assert list(m.ros_msg.position) == list(emsg.position) and list(m.ros_msg.effort) == list(emsg.effort)
        elif topic == "/camera/image_raw":
            assert bytes(m.ros_msg.data) == bytes(emsg.data)
        elif topic == "/base/odom":
            assert m.ros_msg.pose.pose.position.x == emsg.pose.pose.position.x
        else:
            assert list(m.ros_msg.data) == list(emsg.data)
    with open(path / "run_bag_0.mcap", "rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == "ros2"
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert yaml.safe_load(meta["rosbag2"]["serialized_metadata"])["message_count"] == 100


def test_own_reader_returns_time_ordered_raw_messages(bag):
    path, messages = bag
    reader = bag_io.open_reader(path)
    assert reader.complete
    assert {n: t.msgtype for n, t in reader.topics.items()} == TYPE_NAMES
    assert reader.topics["/camera/image_raw"].offered_qos_profiles[0]["reliability"] == "best_effort"
    got = list(reader.messages())
    assert [(m.topic, m.msgtype, m.timestamp_ns) for m in got] == [(t, TYPE_NAMES[t], ts) for t, ts, _ in messages]
    assert all(deserialize_message(m.data, TYPES[m.topic]) == e for m, (_, _, e) in zip(got, messages))
    only = list(bag_io.iter_messages(path, topics=["/base/odom"]))
    assert len(only) == 25 and {m.topic for m in only} == {"/base/odom"}


def test_metadata_yaml_is_rosbag2_version_9(bag):
    path, messages = bag
    info = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == 9 and info["storage_identifier"] == "mcap"
    assert info["message_count"] == 100
    assert info["starting_time"]["nanoseconds_since_epoch"] == messages[0][1]
    assert info["duration"]["nanoseconds"] == messages[-1][1] - messages[0][1]
    assert info["relative_file_paths"] == ["run_bag_0.mcap"]
    assert info["files"][0]["message_count"] == 100
    topics = {t["topic_metadata"]["name"]: t for t in info["topics_with_message_count"]}
    assert set(topics) == set(TYPES)
    for name, entry in topics.items():
        meta = entry["topic_metadata"]
        assert entry["message_count"] == 25
        assert meta["type"] == TYPE_NAMES[name] and meta["serialization_format"] == "cdr"
        assert meta["type_description_hash"].startswith("RIHS01_")
        qos = meta["offered_qos_profiles"]
        assert isinstance(qos, list) and set(qos[0]) == {
            "history", "depth", "reliability", "durability", "deadline", "lifespan", "liveliness",
            "liveliness_lease_duration", "avoid_ros_namespace_conventions"}
    assert topics["/camera/image_raw"]["topic_metadata"]["offered_qos_profiles"][0]["depth"] == 5


def chunk_ends(mcap_path):
    """[(end offset of chunk record, log time of its last message)] from the summary."""
    with open(mcap_path, "rb") as f:
        summary = make_reader(f).get_summary()
    return [(c.chunk_start_offset + c.chunk_length, c.message_end_time) for c in summary.chunk_indexes]


@pytest.mark.parametrize("compression", ["zstd", "none"])
def test_truncated_file_gives_the_messages_of_every_complete_chunk(tmp_path, compression):
    messages = expected_messages(60)
    path = write_bag(tmp_path / "cut", messages, chunk_size=8 * 1024, compression=compression)
    mcap = path / "cut_0.mcap"
    ends = chunk_ends(mcap)
    assert len(ends) >= 4  # small chunks: several of them
    data = mcap.read_bytes()
    for k in (1, len(ends) // 2, len(ends) - 1):
        for cut in (ends[k][0] - 1, ends[k][0] - 300, ends[k - 1][0] + 50):  # inside chunk k
            broken = tmp_path / f"broken_{k}_{cut}.mcap"
            broken.write_bytes(data[:cut])
            got = list(bag_io.read_messages_recovering(broken))
            complete = [m for m in messages if m[1] <= ends[k - 1][1]]
            assert [(m.topic, m.timestamp_ns) for m in got] == [(t, ts) for t, ts, _ in complete]
            assert all(deserialize_message(m.data, TYPES[m.topic]) == e for m, (_, _, e) in zip(got, complete))
    with pytest.raises(Exception):  # the summary-based reader cannot read it: that is why recovery exists
        with open(broken, "rb") as f:
            list(make_reader(f).iter_messages())


def test_unclosed_bag_is_readable_up_to_the_last_flush(tmp_path, monkeypatch):
    clock = [100.0]
    monkeypatch.setattr(bag_io.time, "monotonic", lambda: clock[0])
    writer = bag_io.BagWriter(tmp_path / "crashed", flush_period_s=1.0)
    writer.add_topic("/joint_states", "sensor_msgs/msg/JointState")
    writer.add_metadata("procan_ros.test", {"note": "written before the crash"})
    for i in range(10):
        writer.write("/joint_states", serialize_message(make("/joint_states", i)), T0 + i)
        clock[0] += 0.15  # the 8th write comes 1.05 s after the start: it closes the chunk
    mcap = tmp_path / "crashed" / "crashed_0.mcap"
    assert len(list(bag_io.read_messages_recovering(mcap))) == 8
    writer.flush_if_due()  # not due yet (0.45 s after the last flush): nothing more
    assert len(list(bag_io.read_messages_recovering(mcap))) == 8
    clock[0] += 1.0
    writer.flush_if_due()
    writer.abort()  # what SIGKILL leaves: no summary, no metadata.yaml
    assert not (tmp_path / "crashed" / "metadata.yaml").exists()
    reader = bag_io.open_reader(tmp_path / "crashed")
    assert not reader.complete
    assert reader.topics["/joint_states"].msgtype == "sensor_msgs/msg/JointState"
    assert reader.topics["/joint_states"].message_count == 10
    got = list(reader.messages())
    assert [m.timestamp_ns for m in got] == [T0 + i for i in range(10)]
    assert deserialize_message(got[3].data, JointState) == make("/joint_states", 3)


def test_writer_refuses_to_overwrite_and_rejects_unknown_topics(tmp_path):
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x").write_text("keep me")
    with pytest.raises(bag_io.BagError, match="not an empty directory"):
        bag_io.BagWriter(tmp_path / "full")
    assert (tmp_path / "full" / "x").read_text() == "keep me"
    (tmp_path / "empty").mkdir()
    with bag_io.BagWriter(tmp_path / "empty") as writer:
        with pytest.raises(bag_io.BagError, match="not registered"):
            writer.write("/nope", b"\x00\x01\x00\x00", 1)
        writer.add_topic("/a", "std_msgs/msg/Float64MultiArray")
        with pytest.raises(bag_io.BagError, match="already recorded"):
            writer.add_topic("/a", "sensor_msgs/msg/Image")
    assert bag_io.open_reader(tmp_path / "empty").message_count == 0
    with pytest.raises(bag_io.BagError, match="does not exist"):
        bag_io.open_reader(tmp_path / "missing")


def test_qos_profiles_parse_from_v8_integer_text_and_v9_lists():
    v8 = ("- history: 1\n  depth: 5\n  reliability: 2\n  durability: 1\n  deadline: {sec: 0, nsec: 0}\n"
          "  lifespan: {sec: 0, nsec: 0}\n  liveliness: 1\n  liveliness_lease_duration: {sec: 0, nsec: 0}\n"
          "  avoid_ros_namespace_conventions: false")
    (p,) = bag_io.parse_qos_profiles(v8)
    assert (p["history"], p["reliability"], p["durability"], p["liveliness"]) == (
        "keep_last", "best_effort", "transient_local", "automatic")
    assert bag_io.parse_qos_profiles([bag_io.qos_profile()]) == [bag_io.qos_profile()]
    assert bag_io.parse_qos_profiles("") == []


def test_bag_copied_elsewhere_still_reads(bag, tmp_path):
    path, messages = bag
    copy = tmp_path / "copy"
    shutil.copytree(path, copy)  # metadata.yaml names the file relative to the directory
    assert bag_io.open_reader(copy).message_count == len(messages)


def test_split_bag_as_ros2_bag_record_writes_it_reads_in_time_order(tmp_path):
    """Two storage files named by a metadata.yaml with v8-style QoS text (older rosbag2 layouts)."""
    messages = expected_messages(10)
    halves = [messages[0::2], messages[1::2]]  # overlapping in time: the reader has to merge
    bag = tmp_path / "split"
    bag.mkdir()
    for k, part in enumerate(halves):
        write_bag(tmp_path / f"part{k}", part)
        (tmp_path / f"part{k}" / f"part{k}_0.mcap").rename(bag / f"split_{k}.mcap")
    info = yaml.safe_load((tmp_path / "part0" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    info["version"] = 8
    info["relative_file_paths"] = ["split_0.mcap", "split_1.mcap"]
    for entry in info["topics_with_message_count"]:
        entry["topic_metadata"]["offered_qos_profiles"] = (
            "- history: 1\n  depth: 7\n  reliability: 1\n  durability: 2\n  deadline: {sec: 0, nsec: 0}\n"
            "  lifespan: {sec: 0, nsec: 0}\n  liveliness: 1\n  liveliness_lease_duration: {sec: 0, nsec: 0}\n"
            "  avoid_ros_namespace_conventions: false")
    (bag / "metadata.yaml").write_text(yaml.safe_dump({"rosbag2_bagfile_information": info}))
    reader = bag_io.open_reader(bag)
    assert reader.complete and reader.message_count == len(messages)
    assert reader.topics["/base/odom"].offered_qos_profiles[0]["depth"] == 7
    assert reader.start_ns == messages[0][1] and reader.end_ns == messages[-1][1]
    assert [(m.topic, m.timestamp_ns) for m in reader.messages()] == [(t, ts) for t, ts, _ in messages]
