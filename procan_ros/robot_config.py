"""Load and validate ``config/robot.yaml``: the PROCaN numbers every other module uses.

All quantities are SI (m, kg, rad, N·m, rad/s). Errors name the offending key.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, List, Sequence

import numpy as np
import yaml

from procan_ros.resources import config_path

JOINT_NAMES = ("j1", "j2", "j3", "j4", "j5", "j6")
N_JOINTS = len(JOINT_NAMES)


class ConfigError(ValueError):
    """A configuration value is missing or invalid; the message names it."""


@dataclass(frozen=True)
class DHRow:
    """One modified-DH row: T = RotX(alpha_prev) TransX(a_prev) TransZ(d) RotZ(theta)."""

    name: str
    d: float
    a_prev: float
    alpha_prev: float  # rad


@dataclass(frozen=True)
class RobotConfig:
    dh: List[DHRow]
    joint_limit: float
    effort_limit: np.ndarray
    velocity_limit: np.ndarray
    velocity_limit_payload: np.ndarray
    base_size: np.ndarray
    base_mass_presets: Dict[str, float]
    default_base_preset: str
    links: Dict[str, Dict[str, float]]
    camera_offset: float
    camera_to_tcp: float
    laser_offset: np.ndarray
    tool_cage: Dict[str, float]
    poses: Dict[str, np.ndarray]
    cubesat_edge: float
    cubesat_mass: float

    def base_mass(self, preset_or_mass) -> float:
        """Base mass in kg from a preset name (``light``/``heavy``) or a number."""
        if isinstance(preset_or_mass, str):
            if preset_or_mass not in self.base_mass_presets:
                raise ConfigError(
                    f"base mass preset {preset_or_mass!r} unknown; "
                    f"choose one of {sorted(self.base_mass_presets)} or give a mass in kg")
            return self.base_mass_presets[preset_or_mass]
        return check_mass("base_mass", preset_or_mass)

    def pose(self, name: str) -> np.ndarray:
        if name not in self.poses:
            raise ConfigError(f"pose {name!r} unknown; choose one of {sorted(self.poses)}")
        return self.poses[name].copy()


def check_mass(name: str, value) -> float:
    """Return ``value`` as a float mass in kg, or raise naming ``name``."""
    try:
        m = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{name} must be a number in kg, got {value!r}") from None
    if not math.isfinite(m) or m <= 0.0:
        raise ConfigError(f"{name} must be a finite mass > 0 kg, got {value!r}")
    return m


def check_vector(name: str, value, length: int) -> np.ndarray:
    """Return ``value`` as a finite float vector of ``length``, or raise naming ``name``."""
    try:
        v = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(f"{name} must be {length} numbers, got {value!r}") from None
    if v.shape != (length,):
        raise ConfigError(f"{name} must have {length} values, got shape {v.shape}")
    if not np.all(np.isfinite(v)):
        raise ConfigError(f"{name} contains NaN or inf: {v.tolist()}")
    return v


def _get(d: dict, key: str, where: str):
    if not isinstance(d, dict) or key not in d:
        raise ConfigError(f"{where}: missing key {key!r}")
    return d[key]


def _positive(name: str, value) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(v) or v <= 0:
        raise ConfigError(f"{name} must be finite and > 0, got {value!r}")
    return v


def _number(name: str, value) -> float:
    if isinstance(value, (str, bool)) or value is None:
        raise ConfigError(f"{name} must be a number, got {value!r}")
    return float(check_vector(name, [value], 1)[0])


def load_robot_config(path: Path | str | None = None) -> RobotConfig:
    """Parse ``config/robot.yaml`` (or ``path``) into a validated :class:`RobotConfig`."""
    path = Path(path) if path is not None else config_path("robot.yaml")
    where = str(path)
    try:
        raw = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"robot config not found: {path}") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"{where}: malformed YAML: {exc}") from None
    if not isinstance(raw, dict):
        raise ConfigError(f"{where}: expected a mapping at top level")

    dh_raw = _get(raw, "dh", where)
    if not isinstance(dh_raw, list) or len(dh_raw) != N_JOINTS + 1:
        raise ConfigError(f"{where}: dh must list {N_JOINTS + 1} rows (j1..j6, tool)")
    dh = []
    for i, row in enumerate(dh_raw):
        rw = f"{where}: dh[{i}]"
        dh.append(DHRow(
            name=str(_get(row, "name", rw)),
            d=_number(f"dh[{i}].d", _get(row, "d", rw)),
            a_prev=_number(f"dh[{i}].a_prev", _get(row, "a_prev", rw)),
            alpha_prev=math.radians(_number(f"dh[{i}].alpha_prev_deg",
                                            _get(row, "alpha_prev_deg", rw)))))
    names = tuple(r.name for r in dh[:N_JOINTS])
    if names != JOINT_NAMES:
        raise ConfigError(f"{where}: dh joint names must be {JOINT_NAMES}, got {names}")

    base = _get(raw, "base", where)
    presets = {str(k): check_mass(f"base.mass_presets_kg.{k}", v)
               for k, v in dict(_get(base, "mass_presets_kg", "base")).items()}
    default_preset = str(_get(base, "default_preset", "base"))
    if default_preset not in presets:
        raise ConfigError(f"base.default_preset {default_preset!r} is not a preset")

    links_raw = _get(raw, "links", where)
    links = {}
    for i in range(1, N_JOINTS + 1):
        name = f"link{i}"
        lk = _get(links_raw, name, "links")
        links[name] = {"mass_kg": check_mass(f"links.{name}.mass_kg", _get(lk, "mass_kg", name)),
                       "width_m": _positive(f"links.{name}.width_m", _get(lk, "width_m", name))}

    ee = _get(raw, "end_effector", where)
    cage = _get(ee, "tool_cage", "end_effector")
    poses = {str(k): check_vector(f"poses.{k}", v, N_JOINTS)
             for k, v in dict(_get(raw, "poses", where)).items()}
    for required in ("stowed", "extended"):
        if required not in poses:
            raise ConfigError(f"{where}: poses.{required} is required")
    cubesat = _get(raw, "cubesat", where)
    return RobotConfig(
        dh=dh,
        joint_limit=_positive("joint_limit_rad", _get(raw, "joint_limit_rad", where)),
        effort_limit=check_vector("effort_limit_nm", _get(raw, "effort_limit_nm", where), N_JOINTS),
        velocity_limit=check_vector("velocity_limit_rad_s",
                                    _get(raw, "velocity_limit_rad_s", where), N_JOINTS),
        velocity_limit_payload=check_vector(
            "velocity_limit_payload_rad_s",
            _get(raw, "velocity_limit_payload_rad_s", where), N_JOINTS),
        base_size=check_vector("base.size_m", _get(base, "size_m", "base"), 3),
        base_mass_presets=presets,
        default_base_preset=default_preset,
        links=links,
        camera_offset=_positive("end_effector.camera_offset_m",
                                _get(ee, "camera_offset_m", "end_effector")),
        camera_to_tcp=_positive("end_effector.camera_to_tcp_m",
                                _get(ee, "camera_to_tcp_m", "end_effector")),
        laser_offset=check_vector("end_effector.laser_offset_m",
                                  _get(ee, "laser_offset_m", "end_effector"), 3),
        tool_cage={k: _positive(f"end_effector.tool_cage.{k}", _get(cage, k, "tool_cage"))
                   for k in ("inner_width_m", "bar_m", "depth_end_m")},
        poses=poses,
        cubesat_edge=_positive("cubesat.edge_m", _get(cubesat, "edge_m", "cubesat")),
        cubesat_mass=check_mass("cubesat.mass_kg", _get(cubesat, "mass_kg", "cubesat")),
    )


def as_joint_vector(name: str, value: Sequence[float]) -> np.ndarray:
    """Validate a joint-space vector j1..j6 (finite, length 6)."""
    return check_vector(name, value, N_JOINTS)
