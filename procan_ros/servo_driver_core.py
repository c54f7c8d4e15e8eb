"""Joint-rate commands -> servo pulse widths, with limits, watchdog and energy metering (ROS-free).

* A command is six joint rates (rad/s, j1..j6). If any exceeds its limit (ω, or ω40 while the
  payload is held), the whole vector is scaled down uniformly so the TCP keeps its direction.
* Rates are integrated into target angles over the time since the previous command, at most one
  ``command_period`` (the first command, the first after a watchdog hold, and every command with
  ``fixed_period`` — lock-step runs, one command per period, no dependence on message order —
  integrate over ``command_period``); targets are
  clamped to the joint range less ``joint_margin``; angles map to quantised pulse widths
  (:func:`procan_ros.servo_model.angles_to_pulses`), both servos of J1/J2 getting the same pulse.
* Watchdog: no valid command for ``watchdog_timeout`` -> hold the current target angles (the
  driver reports the trip once; the next command resumes).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from procan_ros.robot_config import N_JOINTS, RobotConfig
from procan_ros.servo_model import (EnergyMeter, ServoConfig, angles_to_pulses, battery_current,
                                    servo_currents)


@dataclass
class ServoDriverCore:
    robot: RobotConfig
    servo: ServoConfig
    watchdog_timeout: float = 0.2
    command_period: float = 0.02
    joint_margin: float = 0.02
    fixed_period: bool = False   # integrate every command over command_period (lock-step runs)
    targets: Optional[np.ndarray] = None
    payload: bool = False
    last_command_time: Optional[float] = None
    holding: bool = True
    rejected: int = 0
    accepted: int = 0
    watchdog_trips: int = 0
    scaled: int = 0
    meter: EnergyMeter = field(default=None)
    last_power_time: Optional[float] = None
    current_a: float = 0.0

    def __post_init__(self):
        if self.meter is None:
            self.meter = EnergyMeter(self.servo.battery_nominal_v)

    @property
    def ready(self) -> bool:
        return self.targets is not None

    def initialize(self, joint_angles) -> np.ndarray:
        """Start from the measured joint angles (first /joint_states). Returns the pulses."""
        angles = np.asarray(joint_angles, dtype=float)
        if angles.shape != (N_JOINTS,) or not np.all(np.isfinite(angles)):
            raise ValueError(f"initial joint angles must be {N_JOINTS} finite values")
        # start exactly where the arm is, even beyond the margin (exp3's J1 at 3.14 rad)
        self.targets = angles.copy()
        return self.pulses()

    def speed_limit(self) -> np.ndarray:
        return self.robot.velocity_limit_payload if self.payload else self.robot.velocity_limit

    def limit_rates(self, rates: np.ndarray) -> np.ndarray:
        """Scale the rate vector uniformly so no joint exceeds its speed limit."""
        ratio = float(np.max(np.abs(rates) / self.speed_limit()))
        if ratio > 1.0:
            self.scaled += 1
            return rates / ratio
        return rates

    def command(self, rates, now: float) -> np.ndarray:
        """Apply a rate command received at sim time ``now`` (s); returns the pulses (µs).
        Raises ValueError (and counts it) for a command of the wrong length or with NaN/inf."""
        r = np.asarray(rates, dtype=float).reshape(-1)
        if r.shape != (N_JOINTS,) or not np.all(np.isfinite(r)):
            self.rejected += 1
            raise ValueError(f"command must be {N_JOINTS} finite joint rates, got {np.asarray(rates).tolist()}")
        if not self.ready:
            raise RuntimeError("no joint state yet")
        dt = self.command_period
        if self.last_command_time is not None and not self.holding and not self.fixed_period:
            # at most one nominal period per command: a late or bunched command never makes the
            # targets jump (the servo would then run above the speed limit to catch up)
            dt = float(np.clip(now - self.last_command_time, 0.0, self.command_period))
        self.targets = self._clamp(self.targets + self.limit_rates(r) * dt, self.targets)
        self.last_command_time = now
        self.holding = False
        self.accepted += 1
        return self.pulses()

    def watchdog(self, now: float) -> bool:
        """True once when the watchdog trips (no valid command for ``watchdog_timeout``)."""
        if self.holding or self.last_command_time is None:
            return False
        if now - self.last_command_time > self.watchdog_timeout:
            self.holding = True
            self.watchdog_trips += 1
            return True
        return False

    def pulses(self) -> np.ndarray:
        return angles_to_pulses(self.servo, self.targets)

    def _clamp(self, angles: np.ndarray, previous: np.ndarray) -> np.ndarray:
        """Keep targets inside the joint range less the margin; a target already beyond it (the
        start pose) may stay or move inwards, never further out."""
        lim = self.robot.joint_limit - self.joint_margin
        return np.clip(angles, np.minimum(-lim, previous), np.maximum(lim, previous))

    def meter_power(self, joint_efforts, joint_velocities, now: float) -> float:
        """Update the energy meter from measured joint torques/speeds; returns pack current (A)."""
        efforts, speeds = np.asarray(joint_efforts, dtype=float), np.asarray(joint_velocities, dtype=float)
        if not (np.all(np.isfinite(efforts)) and np.all(np.isfinite(speeds))):
            raise ValueError("joint efforts/velocities contain NaN or inf")
        currents = servo_currents(self.servo, efforts, speeds)
        self.current_a = battery_current(self.servo, currents)
        if self.last_power_time is not None:
            self.meter.add(self.current_a, now - self.last_power_time)
        self.last_power_time = now
        return self.current_a
