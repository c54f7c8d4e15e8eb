"""The DDS network rule: every ROS process we start talks over shared memory on this machine."""
import ast
import subprocess
import sys
import textwrap
import time

import pytest

from procan_ros import ros_env

CHILD = textwrap.dedent("""
    import os, sys, time
    import rclpy
    from std_msgs.msg import String
    rclpy.init()
    node = rclpy.create_node("probe_" + sys.argv[1])
    got = []
    if sys.argv[1] == "pub":
        pub = node.create_publisher(String, "/probe", 10)
        deadline = time.monotonic() + 20
        while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.05)
        for i in range(50):
            pub.publish(String(data=f"hello {i}"))
            rclpy.spin_once(node, timeout_sec=0.05)
    else:
        node.create_subscription(String, "/probe", lambda m: got.append(m.data), 10)
        deadline = time.monotonic() + 20
        while not got and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.05)
        print("received", got[0] if got else None, flush=True)
    # report this process's UDP sockets (inode numbers) before exiting
    inodes = set()
    for fd in os.listdir("/proc/self/fd"):
        try:
            target = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    udp = []
    for table in ("/proc/net/udp", "/proc/net/udp6"):
        for line in open(table).read().splitlines()[1:]:
            parts = line.split()
            if parts[9] in inodes:
                udp.append(parts[1])  # local address:port, hex
    print("udp", udp, flush=True)
    node.destroy_node()
    rclpy.try_shutdown()
""")


def test_isolated_environment_settings():
    env = ros_env.isolated_environment(42, base={"ROS_STATIC_PEERS": "10.0.0.1"})
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    assert env["ROS_DOMAIN_ID"] == "42"
    assert env["FASTRTPS_DEFAULT_PROFILES_FILE"].endswith("config/fastdds_shm.xml")
    assert "ROS_STATIC_PEERS" not in env
    with pytest.raises(ValueError):
        ros_env.isolated_environment(250)


def decode(entry):
    """'0100007F:1DEC' (little-endian hex from /proc/net/udp) -> ('127.0.0.1', 7660)."""
    addr, port = entry.split(":")
    octets = [str(int(addr[i:i + 2], 16)) for i in range(0, 8, 2)][::-1]
    return ".".join(octets), int(port, 16)


def test_two_processes_talk_over_shared_memory_and_listen_on_loopback_only(ros_environment):
    sub = subprocess.Popen([sys.executable, "-c", CHILD, "sub"], env=ros_environment,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(0.2)
    pub = subprocess.Popen([sys.executable, "-c", CHILD, "pub"], env=ros_environment,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    out_sub, err_sub = sub.communicate(timeout=60)
    out_pub, _ = pub.communicate(timeout=60)
    assert "received hello" in out_sub, err_sub
    domain = int(ros_environment["ROS_DOMAIN_ID"])
    dds_ports = range(7400 + 250 * domain, 7400 + 250 * (domain + 1))
    for out in (out_sub, out_pub):
        sockets = [decode(e) for e in ast.literal_eval(out.split("udp ", 1)[1].splitlines()[0])]
        listening = [(a, p) for a, p in sockets if p in dds_ports]
        assert listening, out  # discovery does listen: on the domain's well-known ports ...
        assert all(a == "127.0.0.1" for a, _ in listening), sockets  # ... on loopback only
        # no socket bound to a multicast group or to the domain's multicast port
        assert not any(p == 7400 + 250 * domain for _, p in sockets), sockets


IMAGE_CHILD = textwrap.dedent("""
    import sys, time, rclpy
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import Image
    rclpy.init()
    node = rclpy.create_node("image_probe_" + sys.argv[1])
    if sys.argv[1] == "pub":
        pub = node.create_publisher(Image, "/probe_image", qos_profile_sensor_data)
        deadline = time.monotonic() + 20
        while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.05)
        time.sleep(0.5)  # let the subscriber's side of the match settle too
        msg = Image(width=853, height=480, encoding="rgb8", step=853 * 3, data=bytes(853 * 480 * 3))
        for i in range(30):
            msg.header.frame_id = str(i)
            pub.publish(msg)
            time.sleep(1 / 15)
        time.sleep(0.5)
    else:
        got = []
        node.create_subscription(Image, "/probe_image", lambda m: got.append(len(m.data)), qos_profile_sensor_data)
        deadline = time.monotonic() + 25
        while len(got) < 30 and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.05)
        print("images", len(got), set(got), flush=True)
    node.destroy_node()
    rclpy.try_shutdown()
""")


def test_camera_sized_images_cross_processes_best_effort_without_loss(ros_environment):
    """853x480 rgb8 at 15 Hz with sensor-data QoS: the profile keeps them on shared memory (a UDP
    path fragments them and loses most)."""
    sub = subprocess.Popen([sys.executable, "-c", IMAGE_CHILD, "sub"], env=ros_environment,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    pub = subprocess.Popen([sys.executable, "-c", IMAGE_CHILD, "pub"], env=ros_environment,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    out, err = sub.communicate(timeout=60)
    pub.communicate(timeout=60)
    count = int(out.split("images ", 1)[1].split()[0]) if "images " in out else 0
    assert count >= 27, out + err
    assert str(853 * 480 * 3) in out
