"""Hobby-servo models of PROCaN (ROS-free): pulse calibration, PWM quantisation, the position-servo
plant the world simulates, and the electrical power model. Parameters: ``config/servos.yaml``.

Pulse widths are in µs, angles in rad, torques in N·m, speeds in rad/s, currents in A.
Channel order of ``/servo/pulse_us``: J1a, J1b, J2a, J2b, J3, J4, J5, J6 (J1, J2: two servos geared
together, driven with the same pulse).
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Dict, List

import numpy as np
import yaml

from procan_ros.resources import config_path
from procan_ros.robot_config import JOINT_NAMES, ConfigError


@dataclass(frozen=True)
class ServoType:
    name: str
    stall_torque: float
    no_load_speed: float
    idle_current: float
    no_load_current: float
    stall_current: float


@dataclass(frozen=True)
class ServoConfig:
    types: Dict[str, ServoType]
    channel_joint: np.ndarray        # (n_channels,) joint index 0..5 of each channel
    channel_type: List[ServoType]
    center_us: float
    us_per_rad: float
    min_us: float
    max_us: float
    pwm_frequency_hz: float
    pwm_bits: int
    proportional_band: float
    deadband_us: float
    servo_rail_v: float
    battery_nominal_v: float
    battery_capacity_ah: float
    regulator_efficiency: float
    computer_power_w: float

    @property
    def n_channels(self) -> int:
        return len(self.channel_type)

    @property
    def pwm_step_us(self) -> float:
        """Pulse-width resolution of the PWM board (µs per count)."""
        return 1e6 / self.pwm_frequency_hz / (2 ** self.pwm_bits)

    def joint_channels(self, joint: int) -> np.ndarray:
        return np.flatnonzero(self.channel_joint == joint)

    # per-channel and per-joint arrays for the vectorised plant (computed once)
    @cached_property
    def channel_stall_torque(self) -> np.ndarray:
        return np.array([t.stall_torque for t in self.channel_type])

    @cached_property
    def channel_no_load_speed(self) -> np.ndarray:
        return np.array([t.no_load_speed for t in self.channel_type])

    @cached_property
    def channels_per_joint(self) -> np.ndarray:
        return np.bincount(self.channel_joint, minlength=len(JOINT_NAMES)).astype(float)

    @cached_property
    def joint_speed(self) -> np.ndarray:
        """No-load speed of each joint: that of its slowest servo (rad/s)."""
        return np.array([self.channel_no_load_speed[self.joint_channels(j)].min()
                         for j in range(len(JOINT_NAMES))])


def load_servo_config(path: Path | str | None = None) -> ServoConfig:
    path = Path(path) if path else config_path("servos.yaml")
    try:
        raw = yaml.safe_load(path.read_text())
        types = {name: ServoType(name, float(t["stall_torque_nm"]), float(t["no_load_speed_rad_s"]),
                                 float(t["idle_current_a"]), float(t["no_load_current_a"]),
                                 float(t["stall_current_a"]))
                 for name, t in raw["types"].items()}
        joints, kinds = [], []
        for i, ch in enumerate(raw["channels"]):
            if ch["joint"] not in JOINT_NAMES:
                raise ConfigError(f"{path}: channels[{i}].joint {ch['joint']!r} is not j1..j6")
            if ch["type"] not in types:
                raise ConfigError(f"{path}: channels[{i}].type {ch['type']!r} unknown")
            joints.append(JOINT_NAMES.index(ch["joint"]))
            kinds.append(types[ch["type"]])
        cal, pwm, plant, power = raw["calibration"], raw["pwm"], raw["plant"], raw["power"]
        cfg = ServoConfig(types, np.array(joints), kinds, float(cal["center_us"]),
                          float(cal["us_per_rad"]), float(cal["min_us"]), float(cal["max_us"]),
                          float(pwm["frequency_hz"]), int(pwm["bits"]),
                          float(plant["proportional_band_rad"]), float(plant["deadband_us"]),
                          float(power["servo_rail_v"]), float(power["battery_nominal_v"]),
                          float(power["battery_capacity_ah"]), float(power["regulator_efficiency"]),
                          float(power["computer_power_w"]))
    except (KeyError, TypeError, ValueError) as exc:
        raise ConfigError(f"{path}: missing or invalid value: {exc}") from None
    if sorted(set(cfg.channel_joint.tolist())) != list(range(len(JOINT_NAMES))):
        raise ConfigError(f"{path}: every joint j1..j6 needs at least one channel")
    return cfg


def angles_to_pulses(cfg: ServoConfig, joint_angles: np.ndarray) -> np.ndarray:
    """Target joint angles (6,) -> quantised pulse widths per channel (n_channels,), µs."""
    raw = cfg.center_us + cfg.us_per_rad * np.asarray(joint_angles, dtype=float)[cfg.channel_joint]
    step = cfg.pwm_step_us
    counts = np.clip(np.round(raw / step), np.ceil(cfg.min_us / step), np.floor(cfg.max_us / step))
    return counts * step


def pulses_to_angles(cfg: ServoConfig, pulses_us: np.ndarray) -> np.ndarray:
    """Pulse widths per channel -> the angle each servo aims for (n_channels,), rad."""
    p = np.clip(np.asarray(pulses_us, dtype=float), cfg.min_us, cfg.max_us)
    return (p - cfg.center_us) / cfg.us_per_rad


MIN_TORQUE_FRACTION = 0.2


@dataclass
class PlantCommand:
    """What the physics engine is asked to do for each joint this step."""

    target_velocity: np.ndarray  # rad/s
    max_torque: np.ndarray       # N·m


def servo_plant(cfg: ServoConfig, pulses_us: np.ndarray, joint_angles: np.ndarray,
                joint_velocities: np.ndarray) -> PlantCommand:
    """Position-servo law of the hobby servos, per joint (the world applies it every physics step).

    Each servo runs at ``speed = clamp(no_load_speed * error / proportional_band, ±no_load_speed)``
    towards its pulse's angle (inside the dead band it holds), with the torque a DC motor has at the
    current speed: ``stall_torque * max(0.2, 1 - |w| / no_load_speed)`` (at and above the no-load
    speed the servo's H-bridge still brakes with a fifth of its stall torque; the physics engine
    applies this as an implicit velocity motor, stable at any step). Geared pairs (J1, J2) add
    their torques; their speed is that of the slower servo.
    """
    n = len(JOINT_NAMES)
    joint_of = cfg.channel_joint
    target = np.bincount(joint_of, weights=pulses_to_angles(cfg, pulses_us), minlength=n) / cfg.channels_per_joint
    error = target - np.asarray(joint_angles, dtype=float)
    error[np.abs(error) <= cfg.deadband_us / cfg.us_per_rad] = 0.0
    w_max = cfg.joint_speed
    velocity = np.clip(w_max * error / cfg.proportional_band, -w_max, w_max)
    w = np.abs(np.asarray(joint_velocities, dtype=float))[joint_of]
    per_servo = cfg.channel_stall_torque * np.maximum(MIN_TORQUE_FRACTION, 1.0 - w / cfg.channel_no_load_speed)
    torque = np.bincount(joint_of, weights=per_servo, minlength=n)
    return PlantCommand(velocity, torque)


def servo_currents(cfg: ServoConfig, joint_torques: np.ndarray, joint_velocities: np.ndarray) -> np.ndarray:
    """Current (A) drawn by each servo channel at the servo rail voltage.

    ``I = I_idle + I_no_load·|w|/w_no_load + (I_stall − I_idle)·|τ_servo|/τ_stall``, where a geared
    pair shares the joint torque in proportion to the servos' stall torques.
    """
    currents = np.zeros(cfg.n_channels)
    for j in range(len(JOINT_NAMES)):
        chans = cfg.joint_channels(j)
        share_total = sum(cfg.channel_type[c].stall_torque for c in chans)
        for c in chans:
            t = cfg.channel_type[c]
            tau = abs(float(joint_torques[j])) * t.stall_torque / share_total
            w = abs(float(joint_velocities[j]))
            currents[c] = (t.idle_current + t.no_load_current * min(1.0, w / t.no_load_speed)
                           + (t.stall_current - t.idle_current) * min(1.0, tau / t.stall_torque))
    return currents


def battery_current(cfg: ServoConfig, servo_currents_a: np.ndarray) -> float:
    """Current (A, > 0 = discharging) drawn from the pack by the servos (through the regulator) and
    the on-board computer."""
    power = cfg.servo_rail_v * float(np.sum(servo_currents_a)) / cfg.regulator_efficiency
    return (power + cfg.computer_power_w) / cfg.battery_nominal_v


@dataclass
class EnergyMeter:
    """Integrates pack current into charge (mAh) and energy (J) over sim time."""

    voltage: float
    charge_ah: float = 0.0
    energy_j: float = 0.0

    def add(self, current_a: float, dt: float) -> None:
        if dt > 0 and np.isfinite(current_a):
            self.charge_ah += current_a * dt / 3600.0
            self.energy_j += current_a * self.voltage * dt

    @property
    def charge_mah(self) -> float:
        return 1000.0 * self.charge_ah
