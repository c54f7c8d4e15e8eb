"""``procan run``: spawn the graph of a scenario (each node its own process, as ros2 launch would),
run it to the end, record it, and write the run directory.

Each child runs ``python -m procan_ros.nodes.<node> --ros-args --params-file <run>/params/<node>.yaml``
in the isolated DDS environment of :mod:`procan_ros.ros_env` (a reserved ROS_DOMAIN_ID,
localhost discovery, the shared-memory profile), with ``use_sim_time`` (the world is the clock).
The run ends at /controller/phase DONE or ABORT, at the scenario's time limit (sim time), or when
a child dies early (then with an error naming it and its last log lines). Children are stopped
with SIGINT (the recorder last, so the bag is closed properly) and killed only if they hang.

Run directory: ``bag/`` (rosbag2 + MCAP), ``summary.json``, plots (``*.png``, see
:mod:`procan_ros.run_plots`), ``logs/<node>.log``, ``params/``.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Dict, List, Optional

import numpy as np
import yaml

from procan_ros import ros_env
from procan_ros.resources import config_path
from procan_ros.robot_config import ConfigError
from procan_ros.run_plots import write_plots
from procan_ros.run_summary import summarize
from procan_ros.scenario import Scenario

STOP_ORDER = ("commander", "servo_driver", "detector", "range_fusion", "world", "recorder")
PERCEPTION_COMMANDERS = ("controller",)  # commanders that need the detector and range fusion


def _terminate(*_):
    raise KeyboardInterrupt


class RunError(RuntimeError):
    """The run could not complete (a child died, a node failed to start)."""


@dataclass
class NodeSpec:
    name: str                 # process name in the run (logs/<name>.log)
    module: str               # procan_ros.nodes.<module>
    node_name: str            # ROS node name (params file key)
    params: Dict = field(default_factory=dict)


@dataclass
class RunOptions:
    commander: str = "scripted_motion"     # the node that sends /controller/commands
    lockstep: bool = False
    real_time_factor: Optional[float] = None
    time_limit_s: Optional[float] = None
    image_max_rate_hz: float = 0.0
    overrides: Dict[str, Dict] = field(default_factory=dict)  # node -> {param: value}
    wall_timeout_s: Optional[float] = None
    progress: Optional[bool] = None         # None: only on a terminal


def graph(scenario: Scenario, run_dir: Path, opts: RunOptions) -> List[NodeSpec]:
    """The nodes of a run and their parameters (config defaults merged with the scenario)."""
    # /joint_states subscribers before t = 0: recorder, servo_driver, commander, the runner's
    # monitor (+ range_fusion with the capture controller)
    perception = opts.commander in PERCEPTION_COMMANDERS
    period = float(scenario.world["physics"]["control_period_s"])
    world = {"scenario": str(scenario.path), "startup.min_subscribers": 5 if perception else 4,
             "startup.wait_all_topics": True}
    if perception:  # the detector loads torch, the controller computes its reach bound
        world.update({"startup.min_image_subscribers": 2, "startup.timeout_s": 90.0})
    if opts.lockstep:
        world["physics.lockstep"] = True
        if perception:  # also wait for each camera frame to be processed: a fixed perception latency
            world["physics.lockstep_perception"] = True
    if opts.real_time_factor is not None:
        world["physics.real_time_factor"] = float(opts.real_time_factor)
    recorder = {"output": str(run_dir / "bag"), "image_max_rate_hz": float(opts.image_max_rate_hz)}
    driver = {"fixed_period": True} if opts.lockstep else {}
    specs = [NodeSpec("recorder", "recorder", "recorder", recorder),
             NodeSpec("servo_driver", "servo_driver", "servo_driver", driver),
             NodeSpec("commander", opts.commander, opts.commander,
                      {"base_mass": str(scenario.base_mass),
                       # lock-step: the world waits for the plan (deterministic); real time: plan in a thread
                       "background_planning": not opts.lockstep,
                       # lock-step: a cycle's estimate is set by the stamps, not by arrival order
                       "estimate_min_age_s": 1.5 * period if opts.lockstep else 0.0} if perception else {}),
             NodeSpec("world", "world", "world", world)]
    if perception:
        specs[2:2] = [NodeSpec("detector", "detector", "detector", {}),
                      NodeSpec("range_fusion", "range_fusion", "range_fusion", {})]
    defaults = load_node_defaults()
    for spec in specs:
        spec.params = {**defaults.get(spec.node_name, {}), **spec.params}
        spec.params.update(opts.overrides.get(spec.name, {}))
        spec.params.update(opts.overrides.get(spec.node_name, {}))
    return specs


def load_node_defaults() -> Dict[str, Dict]:
    """config/nodes.yaml: node name -> parameter defaults for `procan run`."""
    path = config_path("nodes.yaml")
    try:
        raw = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: malformed YAML: {exc}") from None
    if not isinstance(raw, dict) or not all(isinstance(v, dict) for v in raw.values()):
        raise ConfigError(f"{path}: expected node: {{param: value}} mappings")
    return raw


def _plain(value):
    if isinstance(value, np.generic):
        return value.item()
    return value


class GraphRunner:
    def __init__(self, scenario: Scenario, out: Optional[Path] = None, opts: Optional[RunOptions] = None):
        self.scenario = scenario
        self.opts = opts or RunOptions()
        stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
        self.run_dir = Path(out) if out else Path("runs") / f"{scenario.name}-{stamp}"
        if self.run_dir.exists() and any(self.run_dir.iterdir()):
            raise ConfigError(f"run directory {self.run_dir} exists and is not empty")
        self.time_limit = float(self.opts.time_limit_s or scenario.time_limit)
        self.procs: Dict[str, subprocess.Popen] = {}
        self.logs: Dict[str, Path] = {}
        self._log_files = []
        self.progress = sys.stdout.isatty() if self.opts.progress is None else self.opts.progress
        self.final_phase_seen: Optional[str] = None  # DONE / ABORT as the runner's monitor saw it

    # ------------------------------------------------------------------ start
    def _start(self, spec: NodeSpec, env: Dict[str, str]) -> None:
        params_dir = self.run_dir / "params"
        params_dir.mkdir(parents=True, exist_ok=True)
        params = {"use_sim_time": spec.name != "world", **spec.params}
        pfile = params_dir / f"{spec.name}.yaml"
        pfile.write_text(yaml.safe_dump({spec.node_name: {"ros__parameters":
                                                          {k: _plain(v) for k, v in params.items()}}}))
        log = self.run_dir / "logs" / f"{spec.name}.log"
        log.parent.mkdir(parents=True, exist_ok=True)
        self.logs[spec.name] = log
        cmd = [sys.executable, "-m", f"procan_ros.nodes.{spec.module}", "--ros-args",
               "--params-file", str(pfile)]
        handle = open(log, "w")
        self._log_files.append(handle)
        # own session: a Ctrl-C on the terminal reaches only the runner, which then stops the
        # children in order (the recorder last)
        self.procs[spec.name] = subprocess.Popen(cmd, env=env, stdin=subprocess.DEVNULL, stdout=handle,
                                                 stderr=subprocess.STDOUT, start_new_session=True)

    def last_log_lines(self, name: str, n: int = 12) -> str:
        try:
            lines = self.logs[name].read_text(errors="replace").splitlines()
        except OSError:
            return ""
        return "\n".join(lines[-n:])

    # ---------------------------------------------------------------- monitor
    def run(self) -> Dict:
        self.run_dir.mkdir(parents=True, exist_ok=True)
        wall0 = time.monotonic()
        error: Optional[str] = None
        with ros_env.reserved_domain() as domain:
            env = ros_env.isolated_environment(domain)
            env["PYTHONPATH"] = os.pathsep.join(
                [str(Path(__file__).resolve().parent.parent)] + [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p])
            specs = graph(self.scenario, self.run_dir, self.opts)
            monitor = _Monitor(self.scenario, domain)
            previous = signal.signal(signal.SIGTERM, _terminate)
            try:
                for spec in specs:
                    self._start(spec, env)
                error = self._watch(monitor, wall0)
            except KeyboardInterrupt:
                error = "interrupted (SIGINT/SIGTERM)"
            finally:
                self._stop_all()
                monitor.close()
                for handle in self._log_files:
                    handle.close()
                signal.signal(signal.SIGTERM, previous)
                if self.progress:
                    print()
        summary = self._summary(time.monotonic() - wall0, error)
        try:
            summary["plots"] = [p.name for p in write_plots(self.run_dir / "bag", self.run_dir, self.scenario)]
        except Exception as exc:  # no bag, or an empty one: the summary says so
            summary["plots"] = []
            summary["plots_error"] = str(exc)
        (self.run_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
        if error:
            raise RunError(error)
        return summary

    def _watch(self, monitor: "_Monitor", wall0: float) -> Optional[str]:
        wall_limit = self.opts.wall_timeout_s or (60.0 + 20.0 * self.time_limit)
        while True:
            monitor.spin(0.1)
            for name, proc in self.procs.items():
                if proc.poll() is not None:
                    return (f"node '{name}' exited early with code {proc.returncode}; its last log lines:\n"
                            f"{self.last_log_lines(name)}")
            if self.progress:
                print("\r" + monitor.status_line(), end="", flush=True)
            if monitor.phase in ("DONE", "ABORT"):
                self.final_phase_seen = monitor.phase
                end = time.monotonic() + 0.5  # let the recorder take the last messages too
                while time.monotonic() < end:
                    monitor.spin(0.05)
                return None
            if monitor.sim_time >= self.time_limit:
                return None
            if time.monotonic() - wall0 > wall_limit:
                return f"wall-clock limit of {wall_limit:.0f} s reached at sim time {monitor.sim_time:.2f} s"

    def _stop_all(self) -> None:
        for name in STOP_ORDER:
            proc = self.procs.get(name)
            if proc is None or proc.poll() is not None:
                continue
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                owned = ros_env.owned_shm_segments(proc.pid)
                proc.kill()
                proc.wait(timeout=10)
                ros_env.remove_segments(owned)

    def _summary(self, wall: float, error: Optional[str]) -> Dict:
        s = {"scenario": self.scenario.name}
        try:
            s.update(summarize(self.run_dir / "bag", self.scenario, wall))
        except Exception as exc:  # a run that died before recording anything
            s.update({"captured": False, "time_to_capture_s": None, "summary_error": str(exc),
                      "wall_time_s": round(wall, 2)})
        if self.final_phase_seen and s.get("final_phase") != self.final_phase_seen:
            # the recorder was stopped before the last phase message reached the bag
            s["final_phase"] = self.final_phase_seen
            s.setdefault("phases", []).append([s.get("sim_time_s"), self.final_phase_seen])
        s["scenario_path"] = str(self.scenario.path)
        s["base_mass_kg"] = self.scenario.base_mass
        s["study"] = self.scenario.study
        s["commander"] = self.opts.commander
        s["lockstep"] = self.opts.lockstep
        s["error"] = error
        return s


class _Monitor:
    """The runner's own small node: phase, sim time and TCP-target distance for progress."""

    def __init__(self, scenario: Scenario, domain: int):
        import rclpy
        from geometry_msgs.msg import PoseStamped
        from nav_msgs.msg import Odometry
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import JointState
        from std_msgs.msg import String

        from procan_ros import dynamics as dyn

        self.rclpy = rclpy
        # this process joins the run's domain with the same isolation settings as the children
        for key, value in ros_env.isolated_environment(domain).items():
            if key != "ROS_DOMAIN_ID" and (key.startswith("ROS_") or key.startswith("FASTRTPS_")
                                           or key == "AMENT_PREFIX_PATH"):
                os.environ[key] = value
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = rclpy.create_node("procan_run_monitor", context=self.context)
        self.executor = rclpy.executors.SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.phase = None
        self.sim_time = 0.0
        self.target = None
        self.joints = None
        self.base = None
        self.dyn = dyn
        self.model = dyn.build_model(scenario.base_mass)
        self.data = self.model.createData()
        self.node.create_subscription(String, "/controller/phase", self._on_phase, latched)
        self.node.create_subscription(Clock, "/clock", self._on_clock, reliable)
        self.node.create_subscription(PoseStamped, "/target/ground_truth",
                                      lambda m: setattr(self, "target", m.pose.position), reliable)
        self.node.create_subscription(JointState, "/joint_states",
                                      lambda m: setattr(self, "joints", list(m.position)), reliable)
        self.node.create_subscription(Odometry, "/base/odom",
                                      lambda m: setattr(self, "base", m.pose.pose), reliable)

    def _on_phase(self, msg) -> None:
        self.phase = msg.data

    def _on_clock(self, msg) -> None:
        self.sim_time = msg.clock.sec + msg.clock.nanosec * 1e-9

    def spin(self, timeout: float) -> None:
        self.executor.spin_once(timeout_sec=timeout)

    def distance(self) -> Optional[float]:
        if self.target is None or self.joints is None or self.base is None or len(self.joints) != 6:
            return None
        b = self.base
        q = self.dyn.configuration([b.position.x, b.position.y, b.position.z],
                                   [b.orientation.x, b.orientation.y, b.orientation.z, b.orientation.w],
                                   self.joints)
        tcp = self.dyn.frame_pose(self.model, self.data, q, "tcp").translation
        return float(np.linalg.norm(np.array([self.target.x, self.target.y, self.target.z]) - tcp))

    def status_line(self) -> str:
        d = self.distance()
        dist = f"{d * 100:6.1f} cm" if d is not None else "   --   "
        return f"sim {self.sim_time:7.2f} s  phase {self.phase or '--':<9} TCP-target {dist}"

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.context)
