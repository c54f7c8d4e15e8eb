"""TEST-ONLY: a graph run's controller replayed from its bag, without ROS nodes.

The recorded ``/joint_states``, ``/base/odom``, ``/target/estimate``, ``/target/status`` and
``/tool/captured`` go through the ``controller`` node's own conversions
(:func:`procan_ros.nodes.controller.estimate_from_message`, :func:`control_input`) into a fresh
:class:`procan_ros.capture_phases.CaptureController` (planning inline, as in lock-step runs), one
step per joint-state/odometry pair of a stamp, as the node steps. Its commands are not applied:
the inputs are what happened. So a lock-step run's decisions can be reproduced, and a plan taken
there can be compared with what another config (``--set section.key=value``) would plan from the
same input.

    PYTHONPATH=. AMENT_PREFIX_PATH=$PWD/.venv .venv/bin/python test/controller_replay.py \
        RUN_DIR/bag exp5_1 [--set approach.rotation_cost=20]

(rclpy only deserializes here; no node, no DDS traffic.)
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Iterator, Optional, Sequence, Tuple

import yaml
from rclpy.serialization import deserialize_message

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from closed_loop_harness import controller_config_with  # noqa: E402
from procan_ros import dynamics as dyn  # noqa: E402
from procan_ros.bag_io import open_reader  # noqa: E402
from procan_ros.capture_phases import CaptureController, ControlInput, ControlOutput  # noqa: E402
from procan_ros.controller_config import ControllerConfig, load_controller_config  # noqa: E402
from procan_ros.nodes.controller import PerceptionInputs, control_input, estimate_from_message  # noqa: E402
from procan_ros.nodes.node_runtime import message_class, seconds_from_stamp  # noqa: E402
from procan_ros.reach_bound import reach_bound  # noqa: E402
from procan_ros.robot_config import load_robot_config  # noqa: E402
from procan_ros.scenario import load_scenario  # noqa: E402

TOPICS = ("/joint_states", "/base/odom", "/target/estimate", "/target/status", "/tool/captured")


def recorded_min_age(bag_dir) -> float:
    """The controller's ``estimate_min_age_s`` of the run whose bag is ``bag_dir`` (its
    ``params/commander.yaml`` beside the bag; 0 when not recorded)."""
    path = Path(bag_dir).parent / "params" / "commander.yaml"
    if not path.exists():
        return 0.0
    params = yaml.safe_load(path.read_text()) or {}
    for node in params.values():
        return float((node or {}).get("ros__parameters", {}).get("estimate_min_age_s", 0.0))
    return 0.0


def replay_controller(bag_dir, scenario: str, config: Optional[ControllerConfig] = None,
                      min_age_s: Optional[float] = None
                      ) -> Iterator[Tuple[ControlInput, ControlOutput, CaptureController]]:
    """(input, output, controller) of every replayed cycle of the run recorded in ``bag_dir``;
    estimates and the track flag are taken as the node takes them (:class:`PerceptionInputs`,
    ``min_age_s`` default: the run's own)."""
    robot = load_robot_config()
    cfg = config or load_controller_config()
    sc = load_scenario(scenario, robot)
    model = dyn.build_model(sc.base_mass)
    controller = CaptureController(robot, cfg, sc.base_mass,
                                   reach=reach_bound(model, model.createData(), robot.joint_limit,
                                                     cfg.reach, sc.base_mass))
    reader = open_reader(bag_dir)
    types = {name: message_class(info.msgtype) for name, info in reader.topics.items() if name in TOPICS}
    perception = PerceptionInputs(recorded_min_age(bag_dir) if min_age_s is None else min_age_s)
    joints = odom = None
    captured = False
    last = None
    for m in reader.messages([t for t in TOPICS if t in types]):
        msg = deserialize_message(m.data, types[m.topic])
        if m.topic == "/target/estimate":
            est = estimate_from_message(msg)
            if est is not None:
                perception.add_estimate(est)
            continue
        if m.topic == "/target/status":
            perception.add_status(msg)
            continue
        if m.topic == "/tool/captured":
            captured = bool(msg.data)
            continue
        if m.topic == "/joint_states":
            joints = msg
        else:
            odom = msg
        if joints is None or odom is None:
            continue
        t = seconds_from_stamp(joints.header.stamp)
        if abs(seconds_from_stamp(odom.header.stamp) - t) > 1e-6 or t == last:
            continue
        last = t
        inp = control_input(joints, odom, *perception.at(t), captured)
        yield inp, controller.step(inp), controller


def phase_timeline(bag_dir, scenario: str, config: Optional[ControllerConfig] = None):
    """[(time s, phase, reason)] of the replayed controller at each phase change."""
    timeline, phase = [], None
    for inp, out, _ in replay_controller(bag_dir, scenario, config):
        if out.phase != phase:
            timeline.append((inp.time, out.phase, out.reason))
            phase = out.phase
    return timeline


def main(argv: Optional[Sequence[str]] = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("bag")
    parser.add_argument("scenario")
    parser.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE")
    args = parser.parse_args(argv)
    config = controller_config_with(args.set) if args.set else None
    for t, phase, reason in phase_timeline(args.bag, args.scenario, config):
        print(f"{t:7.2f} s  {phase:8s} {reason}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
