"""Capture scenarios (``config/scenarios/<name>.yaml`` or any YAML path of the same schema).

Schema (SI units; positions in ``base_link``, which is ``world`` at t = 0)::

    name: exp2_1
    target: {position_m: [x, y, z], rpy_deg: [r, p, y] | quaternion_xyzw: [..],
             linear_velocity_m_s: [..], angular_velocity_rad_s: [..]}
    base_mass: heavy | light | <kg>
    initial_joints: stowed | [6 angles, rad]
    time_limit_s: 120
    sensors: {camera: {...}, laser: {...}, joint_noise_std_rad: ..}   # overrides of config/world.yaml
    study: {outcome: "...", captured: bool, time_s: float}            # the study's figures, for reports

Every error names the scenario file and the offending key, before any node starts.
"""
from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List

import numpy as np
import yaml

from procan_ros.resources import config_path
from procan_ros.robot_config import ConfigError, RobotConfig, check_vector, load_robot_config

DEFAULT_SCENARIO = "exp2_1"


@dataclass
class Scenario:
    name: str
    path: Path
    target_position: np.ndarray        # m, base_link at t = 0
    target_quaternion: np.ndarray      # x y z w
    target_linear_velocity: np.ndarray  # m/s, world
    target_angular_velocity: np.ndarray  # rad/s, world
    base_mass: float                   # kg
    base_mass_label: str               # preset name or "<m> kg"
    initial_joints: np.ndarray         # rad
    time_limit: float                  # s, sim time
    world: Dict[str, Any] = field(default_factory=dict)  # config/world.yaml merged with sensors
    study: Dict[str, Any] = field(default_factory=dict)


def list_scenarios() -> List[str]:
    return sorted(p.stem for p in config_path("scenarios").glob("*.yaml"))


def scenario_path(name_or_path: str) -> Path:
    """Resolve a shipped scenario name or a YAML path."""
    candidate = Path(name_or_path)
    if candidate.suffix in (".yaml", ".yml") or candidate.exists():
        if not candidate.is_file():
            raise ConfigError(f"scenario file not found: {candidate}")
        return candidate
    shipped = config_path("scenarios") / f"{name_or_path}.yaml"
    if not shipped.is_file():
        raise ConfigError(f"unknown scenario {name_or_path!r}; shipped: {', '.join(list_scenarios())}")
    return shipped


def deep_merge(base: dict, override: dict, where: str = "") -> dict:
    """``base`` updated recursively by ``override``; unknown keys are errors (typos)."""
    out = copy.deepcopy(base)
    for key, value in (override or {}).items():
        name = f"{where}{key}"
        if key not in out:
            raise ConfigError(f"unknown key {name!r} (known: {', '.join(sorted(out))})")
        if isinstance(out[key], dict):
            if not isinstance(value, dict):
                raise ConfigError(f"{name} must be a mapping")
            out[key] = deep_merge(out[key], value, f"{name}.")
        else:
            out[key] = value
    return out


def load_world_defaults() -> dict:
    try:
        return yaml.safe_load(config_path("world.yaml").read_text())
    except yaml.YAMLError as exc:
        raise ConfigError(f"config/world.yaml: malformed YAML: {exc}") from None


def validate_world(world: dict, where: str) -> None:
    """Check the numbers of a merged world config (rates > 0, probabilities in [0, 1], ...)."""
    def positive(path):
        node = world
        for part in path.split("."):
            node = node[part]
        if isinstance(node, bool) or not isinstance(node, (int, float)) or not math.isfinite(node) or node <= 0:
            raise ConfigError(f"{where}: {path} must be a number > 0, got {node!r}")

    def nonneg(path, upper=None):
        node = world
        for part in path.split("."):
            node = node[part]
        if isinstance(node, bool) or not isinstance(node, (int, float)) or not math.isfinite(node) or node < 0 \
                or (upper is not None and node > upper):
            bound = f" and <= {upper}" if upper is not None else ""
            raise ConfigError(f"{where}: {path} must be a number >= 0{bound}, got {node!r}")

    for p in ("physics.time_step_s", "physics.control_period_s", "physics.lockstep_timeout_s",
              "camera.rate_hz", "camera.width", "camera.height", "camera.fov_diagonal_deg",
              "camera.near_m", "camera.far_m", "laser.rate_hz", "laser.min_range_m",
              "laser.max_range_m", "capture.tolerance_m"):
        positive(p)
    for p in ("physics.real_time_factor", "camera.pixel_noise_std", "laser.noise_std_m",
              "joint_noise_std_rad"):
        nonneg(p)
    nonneg("camera.frame_drop_prob", 1.0)
    nonneg("laser.dropout_prob", 1.0)
    for low, high in (("camera.near_m", "camera.far_m"), ("laser.min_range_m", "laser.max_range_m")):
        a, b = (world[low.split(".")[0]][low.split(".")[1]], world[high.split(".")[0]][high.split(".")[1]])
        if a >= b:
            raise ConfigError(f"{where}: {low} ({a}) must be below {high} ({b})")
    for size in ("width", "height"):
        value = world["camera"][size]
        if float(value) != int(value):
            raise ConfigError(f"{where}: camera.{size} must be a whole number of pixels, got {value!r}")
    ratio = world["physics"]["control_period_s"] / world["physics"]["time_step_s"]
    if abs(ratio - round(ratio)) > 1e-6:
        raise ConfigError(f"{where}: physics.control_period_s must be a multiple of time_step_s")


def _vec(raw: dict, key: str, length: int, where: str, default=None) -> np.ndarray:
    if key not in raw:
        if default is None:
            raise ConfigError(f"{where}: missing key {key!r}")
        return np.asarray(default, dtype=float)
    try:
        return check_vector(key, raw[key], length)
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None


def _quaternion_from_rpy(rpy_rad) -> np.ndarray:
    r, p, y = rpy_rad
    cr, sr, cp, sp, cy, sy = (math.cos(r / 2), math.sin(r / 2), math.cos(p / 2), math.sin(p / 2),
                              math.cos(y / 2), math.sin(y / 2))
    return np.array([sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
                     cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy])


def load_scenario(name_or_path: str = DEFAULT_SCENARIO, robot: RobotConfig | None = None) -> Scenario:
    robot = robot or load_robot_config()
    path = scenario_path(name_or_path)
    where = str(path)
    try:
        raw = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise ConfigError(f"{where}: malformed YAML: {exc}") from None
    if not isinstance(raw, dict):
        raise ConfigError(f"{where}: expected a mapping at top level")
    known = {"name", "target", "base_mass", "initial_joints", "time_limit_s", "sensors", "study",
             "description"}
    unknown = set(raw) - known
    if unknown:
        raise ConfigError(f"{where}: unknown keys {sorted(unknown)}")
    target = raw.get("target")
    if not isinstance(target, dict):
        raise ConfigError(f"{where}: missing mapping 'target'")
    where_t = f"{where}: target"
    position = _vec(target, "position_m", 3, where_t)
    if "quaternion_xyzw" in target:
        quat = _vec(target, "quaternion_xyzw", 4, where_t)
        if np.linalg.norm(quat) < 1e-9:
            raise ConfigError(f"{where_t}: quaternion_xyzw has zero norm")
        quat = quat / np.linalg.norm(quat)
    else:
        quat = _quaternion_from_rpy(np.radians(_vec(target, "rpy_deg", 3, where_t, [0, 0, 0])))
    lin = _vec(target, "linear_velocity_m_s", 3, where_t, [0, 0, 0])
    ang = _vec(target, "angular_velocity_rad_s", 3, where_t, [0, 0, 0])

    if "base_mass" not in raw:
        raise ConfigError(f"{where}: missing key 'base_mass'")
    try:
        mass = robot.base_mass(raw["base_mass"])
    except ConfigError as exc:
        raise ConfigError(f"{where}: base_mass: {exc}") from None
    label = raw["base_mass"] if isinstance(raw["base_mass"], str) else f"{mass:g} kg"

    joints_raw = raw.get("initial_joints", "stowed")
    try:
        joints = robot.pose(joints_raw) if isinstance(joints_raw, str) else check_vector(
            "initial_joints", joints_raw, 6)
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None
    if np.any(np.abs(joints) > robot.joint_limit):
        raise ConfigError(f"{where}: initial_joints outside the joint limits ±{robot.joint_limit:.4f} rad")

    limit = raw.get("time_limit_s", 120.0)
    if isinstance(limit, bool) or not isinstance(limit, (int, float)) or not math.isfinite(limit) or limit <= 0:
        raise ConfigError(f"{where}: time_limit_s must be a number > 0, got {limit!r}")
    try:
        world = deep_merge(load_world_defaults(), raw.get("sensors") or {}, "sensors.")
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None
    validate_world(world, where)
    return Scenario(name=str(raw.get("name", path.stem)), path=path, target_position=position,
                    target_quaternion=quat, target_linear_velocity=lin, target_angular_velocity=ang,
                    base_mass=mass, base_mass_label=str(label), initial_joints=joints,
                    time_limit=float(limit), world=world, study=dict(raw.get("study") or {}))
