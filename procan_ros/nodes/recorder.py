"""recorder: record topics of the ROS graph into a rosbag2 (MCAP) bag, like ``ros2 bag record -a``.

Parameters (``--ros-args -p name:=value``):
  output (string, required)      bag directory; must not exist, or be empty.
  topics (string[], default all) topics to record (exact names or fnmatch patterns).
  exclude (string[])             topics never recorded (exact names or fnmatch patterns).
  discovery_period_s (0.5)       how often (s) the graph is searched for new topics.
  image_max_rate_hz (0 = all)    >0: record sensor_msgs/msg/Image topics at most this often (Hz,
                                 node-clock receive time); logged, and stated in the bag (MCAP
                                 metadata record ``procan_ros.recorder``, metadata.yaml custom_data).
  use_sim_time (standard)        timestamps are the receive time on the node clock, as rosbag2.

Subscriptions are raw (bytes straight to the bag), with the QoS the publishers offer: best effort
if any publisher is best effort, transient-local if all are; a topic is re-subscribed when a new
publisher needs weaker QoS. Hidden topics (a name part starting with ``_``) are skipped, as
rosbag2 does. The recorder's own ``/diagnostics`` (1 Hz statistics: recorded, throttled and lost
messages per topic) is recorded like any other topic: it is paced by a timer, not by traffic, so it
cannot amplify itself. SIGINT/SIGTERM close the bag cleanly (summary + metadata.yaml); after a
SIGKILL the bag's closed chunks (at most ~1 s old) stay readable (``bag_io.read_messages_recovering``).
Exit status 0 after a clean stop, 2 for a bad parameter.
"""
from __future__ import annotations

import fnmatch
import json
import sys
import time
from dataclasses import dataclass
from typing import Dict, List, Optional

import rclpy
from rclpy.clock import Clock, ClockType
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.event_handler import SubscriptionEventCallbacks, UnsupportedEventTypeError
from rclpy.exceptions import ParameterException, ParameterUninitializedException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from procan_ros import bag_io
from procan_ros.nodes.node_runtime import ParameterError, StopFlag, message_class

IMAGE_TYPE = "sensor_msgs/msg/Image"
STATS_PERIOD_S = 1.0
MIN_DEPTH_RELIABLE = 100  # reader queue (messages) so a busy recorder does not lose reliable data
MIN_DEPTH_BEST_EFFORT = 10
DRAIN_LIMIT_S = 2.0  # on stop, keep taking already received messages this long at most


def string_array(node: Node, name: str, description: str) -> List[str]:
    """Declare a string[] parameter whose default is empty (rclpy cannot type an empty default)."""
    node.declare_parameter(name, Parameter.Type.STRING_ARRAY, ParameterDescriptor(description=description))
    try:
        return [v for v in node.get_parameter(name).value if v]
    except ParameterUninitializedException:
        return []


@dataclass
class _Recorded:
    msgtype: str
    subscription: object
    reliable: bool
    transient_local: bool
    image_throttled: bool = False
    recorded: int = 0
    throttled: int = 0
    lost: int = 0
    failed: int = 0
    last_ns: Optional[int] = None
    recorded_at_last_stats: int = 0


class Recorder(Node):
    """Discovers topics, subscribes raw, writes every message to a :class:`bag_io.BagWriter`."""

    def __init__(self):
        super().__init__("recorder")
        d = ParameterDescriptor
        output = self.declare_parameter("output", "", d(description="bag directory to create (required; must not exist or be empty)")).value
        self.include = [_absolute(t) for t in string_array(self, "topics", "topics to record, exact names or fnmatch patterns; empty = all")]
        self.exclude = [_absolute(t) for t in string_array(self, "exclude", "topics not to record, exact names or fnmatch patterns")]
        period = self.declare_parameter("discovery_period_s", 0.5, d(description="graph discovery period, s")).value
        self.image_max_rate_hz = self.declare_parameter(
            "image_max_rate_hz", 0.0,
            d(description="max recording rate of sensor_msgs/msg/Image topics, Hz (0 = record every image)")).value
        if not output:
            raise ParameterError("output", "required: the bag directory to create")
        if period <= 0:
            raise ParameterError("discovery_period_s", f"must be > 0 s, got {period}")
        if self.image_max_rate_hz < 0:
            raise ParameterError("image_max_rate_hz", f"must be >= 0 Hz, got {self.image_max_rate_hz}")
        try:
            self.writer = bag_io.BagWriter(output)
        except (bag_io.BagError, OSError) as exc:
            raise ParameterError("output", str(exc)) from None
        settings = {"image_max_rate_hz": str(self.image_max_rate_hz),
                    "topics": json.dumps(self.include), "exclude": json.dumps(self.exclude),
                    "timestamps": "receive time, node clock (ns)"}
        self.writer.add_metadata("procan_ros.recorder", settings)
        self.writer.custom_data["procan_ros.recorder.image_max_rate_hz"] = str(self.image_max_rate_hz)
        if self.image_max_rate_hz > 0:
            self.get_logger().warn(
                f"image_max_rate_hz={self.image_max_rate_hz}: {IMAGE_TYPE} topics are recorded at most "
                f"{self.image_max_rate_hz} Hz, other topics in full")
        self.recorded: Dict[str, _Recorded] = {}
        self._unrecordable: Dict[str, str] = {}
        self.diagnostics = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        # discovery and statistics run on the steady clock: with use_sim_time, a sim-time timer
        # would not fire before the world starts /clock, and the world waits for the recorder
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(period, self.discover, clock=steady)
        self.create_timer(STATS_PERIOD_S, self.publish_statistics, clock=steady)
        self.get_logger().info(f"recording to {self.writer.path} "
                               f"({'all topics' if not self.include else self.include})")
        self.discover()

    # -- discovery
    def wanted(self, topic: str) -> bool:
        if any(part.startswith("_") for part in topic.split("/")):
            return False
        if self.include and not any(fnmatch.fnmatchcase(topic, p) for p in self.include):
            return False
        return not any(fnmatch.fnmatchcase(topic, p) for p in self.exclude)

    def discover(self) -> None:
        for topic, types in self.get_topic_names_and_types():
            if not self.wanted(topic) or topic in self._unrecordable:
                continue
            publishers = self.get_publishers_info_by_topic(topic)
            if not publishers:
                continue  # only subscribers so far: no QoS to match yet
            known = self.recorded.get(topic)
            msgtype = known.msgtype if known else types[0]
            if len(types) > 1 and known is None:
                self.get_logger().warn(f"{topic} has several types {types}: recording {msgtype}")
            offers = [p.qos_profile for p in publishers if p.topic_type == msgtype]
            if not offers:
                continue
            reliable = all(q.reliability != ReliabilityPolicy.BEST_EFFORT for q in offers)
            transient = all(q.durability == DurabilityPolicy.TRANSIENT_LOCAL for q in offers)
            profiles = [bag_io.qos_from_rclpy(q) for q in offers]
            if known is None:
                self._subscribe(topic, msgtype, reliable, transient, max(q.depth for q in offers), profiles)
            elif (known.reliable and not reliable) or (known.transient_local and not transient):
                self.get_logger().info(f"{topic}: a new publisher offers weaker QoS, re-subscribing")
                self.destroy_subscription(known.subscription)
                known.subscription = self._subscription(topic, msgtype, reliable, transient,
                                                        max(q.depth for q in offers))
                known.reliable, known.transient_local = reliable, transient
                self.writer.set_offered_qos_profiles(topic, profiles)

    def _subscription(self, topic, msgtype, reliable, transient, depth):
        qos = QoSProfile(
            history=HistoryPolicy.KEEP_LAST,
            depth=max(depth, MIN_DEPTH_RELIABLE if reliable else MIN_DEPTH_BEST_EFFORT),
            reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
            durability=DurabilityPolicy.TRANSIENT_LOCAL if transient else DurabilityPolicy.VOLATILE)
        events = SubscriptionEventCallbacks(message_lost=lambda info, t=topic: self._lost(t, info))
        args = (message_class(msgtype), topic, lambda data, t=topic: self.on_message(t, data), qos)
        try:
            return self.create_subscription(*args, raw=True, event_callbacks=events)
        except UnsupportedEventTypeError:  # middleware without message-lost events: count nothing
            return self.create_subscription(*args, raw=True)

    def _subscribe(self, topic, msgtype, reliable, transient, depth, profiles) -> None:
        if message_class(msgtype) is None:
            self._unrecordable[topic] = f"type {msgtype} is not installed"
            self.get_logger().warn(f"not recording {topic}: type {msgtype} is not installed")
            return
        self.writer.add_topic(topic, msgtype, offered_qos_profiles=profiles)
        entry = _Recorded(msgtype, None, reliable, transient,
                          image_throttled=msgtype == IMAGE_TYPE and self.image_max_rate_hz > 0)
        self.recorded[topic] = entry
        entry.subscription = self._subscription(topic, msgtype, reliable, transient, depth)
        note = f", at most {self.image_max_rate_hz} Hz" if entry.image_throttled else ""
        self.get_logger().info(f"recording {topic} [{msgtype}] "
                               f"({'reliable' if reliable else 'best effort'}"
                               f"{', transient local' if transient else ''}{note})")

    # -- data
    def on_message(self, topic: str, data: bytes) -> None:
        entry = self.recorded[topic]
        now = self.get_clock().now().nanoseconds
        if entry.image_throttled and entry.last_ns is not None and 0 <= now - entry.last_ns < 1e9 / self.image_max_rate_hz:
            entry.throttled += 1
            return
        try:
            self.writer.write(topic, data, now)
        except Exception as exc:  # noqa: BLE001 - count it, keep recording the rest
            entry.failed += 1
            self.get_logger().error(f"writing a message of {topic} failed: {exc}", throttle_duration_sec=5.0)
            return
        entry.recorded += 1
        entry.last_ns = now

    def _lost(self, topic: str, info) -> None:
        self.recorded[topic].lost += info.total_count_change

    # -- statistics
    def publish_statistics(self) -> None:
        self.writer.flush_if_due()
        array = DiagnosticArray()
        array.header.stamp = self.get_clock().now().to_msg()
        total = DiagnosticStatus(name="recorder", hardware_id=str(self.writer.path))
        dropped = sum(e.lost + e.failed for e in self.recorded.values())
        total.level = DiagnosticStatus.WARN if dropped else DiagnosticStatus.OK
        total.message = f"{len(self.recorded)} topics, {sum(e.recorded for e in self.recorded.values())} messages"
        total.values = [KeyValue(key="bag", value=str(self.writer.path)),
                        KeyValue(key="dropped", value=str(dropped)),
                        KeyValue(key="throttled", value=str(sum(e.throttled for e in self.recorded.values()))),
                        KeyValue(key="image_max_rate_hz", value=str(self.image_max_rate_hz))]
        array.status.append(total)
        for topic, e in sorted(self.recorded.items()):
            rate = (e.recorded - e.recorded_at_last_stats) / STATS_PERIOD_S
            e.recorded_at_last_stats = e.recorded
            status = DiagnosticStatus(name=f"recorder: {topic}", hardware_id=str(self.writer.path),
                                      level=DiagnosticStatus.WARN if e.lost + e.failed else DiagnosticStatus.OK,
                                      message=f"{e.recorded} recorded")
            status.values = [KeyValue(key=k, value=str(v)) for k, v in (
                ("type", e.msgtype), ("recorded", e.recorded), ("dropped", e.lost + e.failed),
                ("lost", e.lost), ("write_failed", e.failed), ("throttled", e.throttled),
                ("rate_hz", round(rate, 2)))]
            array.status.append(status)
        self.diagnostics.publish(array)

    def received(self) -> int:
        return sum(e.recorded + e.throttled + e.failed for e in self.recorded.values())

    def drain(self, limit_s: float = DRAIN_LIMIT_S) -> None:
        """On stop: record what has already arrived, until nothing more comes (at most limit_s)."""
        deadline = time.monotonic() + limit_s
        idle = 0
        while rclpy.ok() and time.monotonic() < deadline and idle < 3:  # 3 idle spins: a timer
            before = self.received()                                     # may take one
            rclpy.spin_once(self, timeout_sec=0.05)
            idle = idle + 1 if self.received() == before else 0

    def close(self) -> None:
        """Close the bag: summary, metadata.yaml (with the throttling note when it applied)."""
        throttled = {t: e.throttled for t, e in self.recorded.items() if e.image_throttled}
        if throttled:
            self.writer.custom_data["procan_ros.recorder.throttled_topics"] = json.dumps(throttled)
        dropped = {t: e.lost + e.failed for t, e in self.recorded.items() if e.lost + e.failed}
        if dropped:
            self.writer.custom_data["procan_ros.recorder.dropped"] = json.dumps(dropped)
        self.writer.close()
        counts = self.writer.message_counts
        self.get_logger().info(f"bag {self.writer.path} closed: {sum(counts.values())} messages "
                               f"on {len(counts)} topics")


def _absolute(topic: str) -> str:
    return topic if topic.startswith("/") or topic.startswith("*") else "/" + topic


def main(args=None) -> int:
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = StopFlag()
    node = None
    try:
        node = Recorder()
        while rclpy.ok() and not stop.requested:
            rclpy.spin_once(node, timeout_sec=0.1)
        node.publish_statistics()  # final statistics, recorded too (drain takes them in)
        node.drain()
    except (ParameterError, ParameterException) as exc:
        print(f"recorder: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        pass
    finally:
        if node is not None:
            node.close()
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
