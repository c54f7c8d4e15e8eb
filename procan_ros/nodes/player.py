"""player: replay a rosbag2 (MCAP) bag onto its topics with the original timing, like ``ros2 bag play``.

Parameters (``--ros-args -p name:=value``):
  bag (string, required)         bag directory (or a single .mcap file, or a crashed bag).
  rate (1.0, > 0)                playback speed factor: 2.0 plays twice as fast.
  start_offset_s (0, >= 0)       skip the first seconds of the bag (bag time).
  topics (string[], default all) topics to play.
  loop (false)                   start over at the end of the bag (until SIGINT/SIGTERM).
  publish_clock (false)          publish rosgraph_msgs/Clock on /clock with the bag time: before
                                 each message and every 10 ms of wall time in between.
  wait_for_subscribers_s (0)     wait up to this long (s, wall) for at least one subscriber on
                                 every played topic before starting.

Messages are published as the raw serialized bytes of the bag, with their recorded types. Timing:
a message recorded ``dt`` after (bag start + start_offset_s) is published ``dt / rate`` of wall
time after playback started, whichever topics are played (the bag start is its first message). Publisher QoS follows the offered QoS in the bag: reliable unless every offer was
best effort, transient-local if any offer was, depth the largest offered (10 without information).
Exit status 0 at the end of the bag (or on SIGINT/SIGTERM), 2 for a bad parameter or bag.
"""
from __future__ import annotations

import sys
import time
from typing import Dict, List

import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.duration import Duration
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rosgraph_msgs.msg import Clock

from procan_ros import bag_io
from procan_ros.nodes.node_runtime import ParameterError, StopFlag, message_class
from procan_ros.nodes.recorder import string_array

CLOCK_PERIOD_S = 0.01  # wall time between /clock messages while waiting for the next message
ACK_TIMEOUT_S = 2.0  # at the end, wait this long for reliable subscribers to acknowledge


def publisher_qos(profiles: List[Dict]) -> QoSProfile:
    """Publisher QoS that serves every subscriber the original publishers served."""
    reliable = not profiles or any(p.get("reliability") != "best_effort" for p in profiles)
    transient = any(p.get("durability") == "transient_local" for p in profiles)
    depth = max([int(p.get("depth") or 0) for p in profiles] + [0]) or 10
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if transient else DurabilityPolicy.VOLATILE)


class Player(Node):
    """Opens the bag, creates one publisher per played topic; :meth:`play` does the replay."""

    def __init__(self, stop: StopFlag):
        super().__init__("player")
        self.stop = stop
        d = ParameterDescriptor
        bag = self.declare_parameter("bag", "", d(description="bag directory to play (required)")).value
        self.rate = self.declare_parameter("rate", 1.0, d(description="playback speed factor (> 0)")).value
        self.offset_s = self.declare_parameter("start_offset_s", 0.0, d(description="bag time to skip at the start, s")).value
        wanted = string_array(self, "topics", "topics to play; empty = all")
        self.loop = self.declare_parameter("loop", False, d(description="replay from the start at the end")).value
        clock = self.declare_parameter("publish_clock", False, d(description="publish /clock with bag time")).value
        self.wait_s = self.declare_parameter(
            "wait_for_subscribers_s", 0.0,
            d(description="wait up to this long (s) for a subscriber on every played topic")).value
        if not bag:
            raise ParameterError("bag", "required: the bag directory to play")
        if not self.rate > 0:
            raise ParameterError("rate", f"must be > 0, got {self.rate}")
        if self.offset_s < 0:
            raise ParameterError("start_offset_s", f"must be >= 0 s, got {self.offset_s}")
        if self.wait_s < 0:
            raise ParameterError("wait_for_subscribers_s", f"must be >= 0 s, got {self.wait_s}")
        try:
            self.reader = bag_io.open_reader(bag)
        except (bag_io.BagError, OSError) as exc:
            raise ParameterError("bag", f"cannot read {bag!r}: {exc}") from None
        if not self.reader.complete:
            self.get_logger().warn(f"{bag} was not closed cleanly: playing what it holds")
        wanted = ["/" + t.lstrip("/") for t in wanted]
        missing = [t for t in wanted if t not in self.reader.topics]
        if wanted and len(missing) == len(wanted):
            raise ParameterError("topics", f"none of {wanted} is in the bag (it has {sorted(self.reader.topics)})")
        if missing:
            self.get_logger().warn(f"not in the bag, not played: {missing}")
        self.topic_publishers: Dict[str, object] = {}
        for name, info in sorted(self.reader.topics.items()):
            if wanted and name not in wanted:
                continue
            cls = message_class(info.msgtype)
            if cls is None:
                self.get_logger().warn(f"not playing {name}: type {info.msgtype!r} is not installed")
                continue
            self.topic_publishers[name] = self.create_publisher(cls, name, publisher_qos(info.offered_qos_profiles))
        self.clock = self.create_publisher(Clock, "/clock", 10) if clock else None
        self.played = 0

    def wait_for_subscribers(self) -> None:
        """Wait (up to wait_for_subscribers_s) for a subscriber on every played topic and /clock."""
        publishers = dict(self.topic_publishers)
        if self.clock is not None:
            publishers["/clock"] = self.clock
        deadline = time.monotonic() + self.wait_s
        while time.monotonic() < deadline and not self.stop.requested:
            if all(p.get_subscription_count() for p in publishers.values()):
                return
            time.sleep(0.01)
        waiting = [t for t, p in publishers.items() if p.get_subscription_count() == 0]
        if waiting and self.wait_s > 0:
            self.get_logger().warn(f"no subscriber after {self.wait_s} s on {waiting}: playing anyway")

    def _publish_clock(self, bag_ns: int) -> None:
        if self.clock is not None:
            msg = Clock()
            msg.clock.sec, msg.clock.nanosec = divmod(int(bag_ns), 1_000_000_000)
            self.clock.publish(msg)

    def play_once(self) -> int:
        """One pass over the bag; returns the number of messages published."""
        if self.reader.start_ns is None:
            return 0
        start_ns = self.reader.start_ns + int(round(self.offset_s * 1e9))  # offset from the bag start
        t0 = time.monotonic()
        count = 0
        for msg in self.reader.messages(list(self.topic_publishers)):
            if msg.timestamp_ns < start_ns:
                continue
            target = t0 + (msg.timestamp_ns - start_ns) / 1e9 / self.rate
            last_clock = 0.0
            while not self.stop.requested:
                now = time.monotonic()
                if now >= target:
                    break
                if self.clock is not None and now - last_clock >= CLOCK_PERIOD_S:
                    self._publish_clock(start_ns + (now - t0) * self.rate * 1e9)
                    last_clock = now
                time.sleep(min(target - now, CLOCK_PERIOD_S))
            if self.stop.requested:
                break
            self._publish_clock(msg.timestamp_ns)
            self.topic_publishers[msg.topic].publish(msg.data)
            count += 1
        return count

    def play(self) -> None:
        self.wait_for_subscribers()
        self.get_logger().info(f"playing {self.reader.path}: {sorted(self.topic_publishers)} at rate {self.rate}")
        started = time.monotonic()
        while not self.stop.requested:
            count = self.play_once()
            self.played += count
            if not self.loop or count == 0:
                break
        for pub in self.topic_publishers.values():
            if pub.qos_profile.reliability == ReliabilityPolicy.RELIABLE:
                pub.wait_for_all_acked(Duration(seconds=ACK_TIMEOUT_S))
        self.get_logger().info(f"played {self.played} messages in {time.monotonic() - started:.2f} s")


def main(args=None) -> int:
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = StopFlag()
    node = None
    try:
        node = Player(stop)
        node.play()
    except (ParameterError, ParameterException) as exc:
        print(f"player: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
