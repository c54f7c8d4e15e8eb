"""Malformed and NaN messages reaching running nodes are dropped and counted, never a crash."""
import subprocess
import sys
import time

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64MultiArray

RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
BAD = [[0.1] * 5, [0.1, 0.0, float("nan"), 0.0, 0.0, 0.0], [float("inf")] * 6]


def test_world_and_servo_driver_drop_and_count_bad_messages(ros_environment):
    procs = [subprocess.Popen([sys.executable, "-m", f"procan_ros.nodes.{name}", "--ros-args", *args],
                              env=ros_environment, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
             for name, args in (("world", ["-p", "camera.rate_hz:=1.0", "-p", "camera.width:=212",
                                           "-p", "camera.height:=120"]),
                                ("servo_driver", ["-p", "use_sim_time:=true"]))]
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("bad_message_probe", context=ctx)
    executor = rclpy.executors.SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    counts = {}

    def on_diag(msg):
        for status in msg.status:
            for kv in status.values:
                counts[(status.name, kv.key)] = kv.value

    node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, RELIABLE)
    commands = node.create_publisher(Float64MultiArray, "/controller/commands", RELIABLE)
    pulses = node.create_publisher(Float64MultiArray, "/servo/pulse_us", RELIABLE)
    try:
        deadline = time.monotonic() + 30
        while (commands.get_subscription_count() == 0 or pulses.get_subscription_count() == 0
               or ("servo_driver", "commands_accepted") not in counts) and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        for data in BAD:
            commands.publish(Float64MultiArray(data=data))
            pulses.publish(Float64MultiArray(data=data[:-1] + [1500.0] * 3))  # 7 or 8 values, bad
        commands.publish(Float64MultiArray(data=[0.05] + [0.0] * 5))  # a good one still works
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and not (
                int(counts.get(("servo_driver", "commands_rejected"), 0)) == 3
                and int(counts.get(("world", "pulse_rejected"), 0)) == 3
                and int(counts.get(("servo_driver", "commands_accepted"), 0)) >= 1):
            executor.spin_once(timeout_sec=0.05)
        assert int(counts[("servo_driver", "commands_rejected")]) == 3, counts
        assert int(counts[("world", "pulse_rejected")]) == 3, counts
        assert int(counts[("servo_driver", "commands_accepted")]) >= 1
        assert all(p.poll() is None for p in procs)  # nobody crashed
    finally:
        for p in procs:
            if p.poll() is None:
                p.send_signal(2)
        outputs = [p.communicate(timeout=20)[0] for p in procs]
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    assert "dropped" in outputs[0] and "dropped" in outputs[1]  # a (throttled) warning each
    assert all(p.returncode == 0 for p in procs), outputs
