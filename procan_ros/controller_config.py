"""Load and validate ``config/controller.yaml``: gains, tolerances, thresholds and phase timeouts of
the capture controller (:mod:`procan_ros.rmrc`, :mod:`procan_ros.capture_phases`).

The file has a ``common`` section with every key and ``presets`` that override some of them
(``default``: ours; ``study``: the reference study's PID gains). :func:`load_controller_config`
merges ``common`` with the chosen preset (unknown keys are errors) and checks every value; an
error names the file and the dotted key. Units are SI (m, s, rad, m/s, rad/s) and stated by the
key's suffix.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Dict, Optional, Tuple

import numpy as np
import yaml

from procan_ros.resources import config_path
from procan_ros.robot_config import N_JOINTS, ConfigError
from procan_ros.scenario import deep_merge


@dataclass(frozen=True)
class RmrcSettings:
    joint_weights: Tuple[float, ...]
    base_rotation_weight: float
    damping_max: float
    sigma_threshold: float
    condition_length_m: float
    condition_slowdown: float
    condition_stop: float
    condition_probe_s: float
    limit_stop_margin_rad: float
    limit_slow_zone_rad: float
    speed_fraction: float


@dataclass(frozen=True)
class IkSettings:
    iterations: int
    damping: float
    max_step_rad: float
    position_tolerance_m: float
    axis_tolerance_rad: float
    axis_weight_m: float
    limit_margin_rad: float


@dataclass(frozen=True)
class PidGains:
    """v (m/s) = kp·e + ki·∫e dt + kd·ė with e in m: kp 1/s, ki 1/s², kd dimensionless."""

    kp: float
    ki: float
    kd: float


@dataclass(frozen=True)
class EstimateSettings:
    stale_after_s: float
    lost_after_s: float
    max_position_std_m: float
    position_filter_s: float
    velocity_filter_s: float
    velocity_max_std_m: float     # the velocity learns only from consecutive fixes both this certain (σ)
    jump_gate_sigma: float        # an estimate this many combined σ from the fix ...
    jump_min_m: float             # ... and at least this far ...
    jump_confirm_s: float         # ... is taken only once such estimates persist this long
    jump_growth_m_s: float        # the fix's σ grows at this rate (m/s) between estimates
    max_extrapolation_s: float    # the fix is extrapolated with its velocity for at most this long
    orientation_max_std_rad: float  # the estimate's cube attitude is used (face normals) when its σ is below this
    orientation_fallback_std_rad: float  # ... or, below this, for one more plan where the world axes give none
    orientation_reject_sigma: float  # SERVO: such an attitude this many σ from the cube's axes replaces them


@dataclass(frozen=True)
class ScanSettings:
    joints: Tuple[int, ...]                          # 0-based indices of the swept joints
    waypoints: Tuple[Tuple[float, ...], ...]         # angles (rad) of those joints
    light_base_max_kg: float                         # a base this light or lighter scans through ...
    light_waypoints: Tuple[Tuple[float, ...], ...]   # ... these instead (the same joints) ...
    light_gain: float                                # ... with this joint-space P gain (1/s)
    rescan_joints: Tuple[int, ...]                   # the same, for a scan after a lost track
    rescan_waypoints: Tuple[Tuple[float, ...], ...]  # (the arm is wherever the track was lost)
    speed_fraction: float
    gain: float                   # 1/s, joint-space P gain towards the waypoint (a heavier base)
    waypoint_tolerance_rad: float
    timeout_s: float
    keep_out_m: float
    retreat_speed_m_s: float
    backoff_progress_m: float     # the back-off gaining less than this ...
    backoff_stall_s: float        # ... for this long is blocked: the wrist sweeps from there
    settle_timeout_s: float       # hold still this long at most for a new track to settle (approach.plan_max_std_m)
    settle_look_after_s: float    # a track still settling after this long: the wrist turns the laser onto the fix
    settle_look_gain: float       # 1/s (0: the wrist holds too)
    settle_look_rate_rad_s: float # at most this fast
    reposition_pose: str          # no plan from where the target was found: the arm back to this pose of robot.yaml, then plan again ("": abort)
    reposition_look_s: float      # ... there looking at the target at most this long for its attitude


@dataclass(frozen=True)
class ApproachSettings:
    directions: Tuple[object, ...]        # "radial" or unit 3-vectors in world
    max_tilt_rad: float
    extra_tilts_rad: Tuple[float, ...]    # larger tilts, each planned too: the lowest score wins
    fallback_tilts_rad: Tuple[float, ...] # larger still, in order, only when none of those is feasible
    lean_azimuths_rad: Tuple[float, ...]  # each lean also turned this far about the face normal (0: towards the line of sight)
    fit_margin_m: float                   # the cube's silhouette keeps this far inside the cage
    refit_margin_m: float                 # ... once planned, less than this left after an attitude change: plan again
    standoff_m: float
    fallback_standoffs_m: Tuple[float, ...]  # in order, each only when nothing is feasible at the one before
    standoff_max_transit_s: float         # standoff_m only for a transit predicted within this (with fallbacks)
    min_leg_speed_scale: float            # a predicted servo leg that needs joint rates above ω / this is rejected
    slow_leg_fractions: Tuple[float, ...]  # ... unless it keeps within that at one of these fractions of servo.advance_speed_m_s
    gain: float
    speed_fraction: float
    arrive_position_m: float
    arrive_axis_rad: float
    timeout_s: float
    ik_seeds: Tuple[Tuple[float, ...], ...]
    random_seeds: int
    candidates_per_direction: int
    max_plan_error_m: float
    min_condition_margin: float
    blind_s: float
    cruise_fraction: float
    replan_shift_m: float
    plan_max_std_m: float                 # plan and re-plan only on an estimate this certain (σ, largest axis)
    replan_abort_shift_m: float
    replan_rotation_margin_rad: float     # a re-plan for a shift below that replaces the plan only if it turns the base at most this much more
    predict_step_s: float
    predict_iterations: int
    predict_iterations_max: int           # more re-solves while a path's predicted end misses the pre-capture pose
    predict_tolerance_m: float            # ... by more than this
    clearance_m: float
    via_tolerance_rad: float
    rotation_cost: float
    plan_workers: int                     # processes the plan's directions are spread over (0, 1: the planner's own)


@dataclass(frozen=True)
class ServoSettings:
    lateral: PidGains
    vertical: PidGains
    depth: PidGains
    integral_limit_m: float
    derivative_filter_s: float
    max_speed_m_s: float
    axis_gain: float
    max_axis_rate_rad_s: float
    lateral_gate_m: float
    axis_gate_rad: float
    retreat_lateral_m: float
    advance_clearance_m: float    # the cage keeps this far from the cube to advance ...
    retreat_clearance_m: float    # ... and backs off below this (inside the clear depth)
    clear_depth_m: float
    advance_speed_m_s: float
    advance_min_scale: float      # a speed-limited arm's ramp follows its realised advance, down to this share of the nominal speed
    follow_plan_leg_speed: bool   # the ramp's nominal speed is the plan's slow-leg speed (else advance_speed_m_s)
    retreat_speed_m_s: float
    depth_feedforward: float      # 0-1: this share of the depth reference's rate is fed forward
    blind_advance_s: float
    stall_s: float
    stall_progress_m: float
    timeout_s: float


@dataclass(frozen=True)
class CaptureSettings:
    position_tolerance_m: float
    velocity_tolerance_m_s: float
    velocity_filter_s: float      # time constant of the low-pass on the relative velocity (a vector)
    dwell_s: float
    close_timeout_s: float
    max_attempts: int
    stationary_tolerance_m: float  # the error stationary within this (m) for stationary_s: close anyway
    stationary_s: float


@dataclass(frozen=True)
class RetractSettings:
    pose: str
    keep_joint_options: Tuple[Tuple[int, ...], ...]   # 0-based joints left as at the capture, per goal option
    speed_fraction: float
    gain: float
    tolerance_rad: float
    timeout_s: float


@dataclass(frozen=True)
class AbortSettings:
    base_clearance_m: float
    beyond_reach_m: float
    reach_margin_m: float


@dataclass(frozen=True)
class ReachSettings:
    samples: int
    refine: int
    seed: int


@dataclass(frozen=True)
class ControllerConfig:
    preset: str
    control_period_s: float
    max_joint_acceleration_rad_s2: Tuple[float, ...]
    rmrc: RmrcSettings
    ik: IkSettings
    estimate: EstimateSettings
    scan: ScanSettings
    approach: ApproachSettings
    servo: ServoSettings
    capture: CaptureSettings
    retract: RetractSettings
    abort: AbortSettings
    reach: ReachSettings
    clock_back_restart_s: float


# ----------------------------------------------------------------- value checks
def _num(key: str, value, *, positive=False, nonneg=False, integer=False, upper=None) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{key} must be a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise ConfigError(f"{key} must be finite, got {value!r}")
    if positive and v <= 0:
        raise ConfigError(f"{key} must be > 0, got {value!r}")
    if nonneg and v < 0:
        raise ConfigError(f"{key} must be >= 0, got {value!r}")
    if upper is not None and v > upper:
        raise ConfigError(f"{key} must be <= {upper}, got {value!r}")
    if integer:
        if v != int(v):
            raise ConfigError(f"{key} must be a whole number, got {value!r}")
        return int(v)
    return v


def _vec(key: str, value, length: int, *, positive=False) -> Tuple[float, ...]:
    if not isinstance(value, (list, tuple)) or len(value) != length:
        raise ConfigError(f"{key} must be a list of {length} numbers, got {value!r}")
    return tuple(_num(f"{key}[{i}]", v, positive=positive) for i, v in enumerate(value))


def _unit(key: str, value) -> Tuple[float, ...]:
    v = np.asarray(_vec(key, value, 3))
    n = np.linalg.norm(v)
    if n < 1e-9:
        raise ConfigError(f"{key} must be a non-zero direction, got {value!r}")
    return tuple((v / n).tolist())


def _section(raw: dict, name: str) -> dict:
    sec = raw.get(name)
    if not isinstance(sec, dict):
        raise ConfigError(f"{name} must be a mapping")
    return sec


def _build(cls, raw: dict, prefix: str, special: Optional[Dict[str, object]] = None, **checks):
    """Instantiate dataclass ``cls`` from mapping ``raw``: every field required, no extra keys;
    ``special`` gives already-parsed values; ``checks[field]`` is a dict of :func:`_num` options."""
    special = special or {}
    names = [f.name for f in fields(cls)]
    extra = set(raw) - set(names)
    if extra:
        raise ConfigError(f"unknown key {prefix}{sorted(extra)[0]!r} (known: {', '.join(names)})")
    out = {}
    for name in names:
        if name in special:
            out[name] = special[name]
            continue
        if name not in raw:
            raise ConfigError(f"missing key {prefix}{name}")
        out[name] = _num(f"{prefix}{name}", raw[name], **checks.get(name, {"positive": True}))
    return cls(**out)


def _flag(raw: dict, key: str, prefix: str) -> bool:
    if key not in raw:
        raise ConfigError(f"missing key {prefix}{key}")
    value = raw[key]
    key = prefix + key
    if not isinstance(value, bool):
        raise ConfigError(f"{key} must be true or false, got {value!r}")
    return value


def _pid(raw, key: str) -> PidGains:
    if not isinstance(raw, dict):
        raise ConfigError(f"{key} must be a mapping with kp, ki, kd")
    return _build(PidGains, raw, f"{key}.", kp={"positive": True}, ki={"nonneg": True},
                  kd={"nonneg": True})


def parse_controller_config(raw: dict, preset: Optional[str] = None,
                            where: str = "controller config") -> ControllerConfig:
    """Validate an already-loaded mapping (see :func:`load_controller_config`)."""
    try:
        return _parse(raw, preset)
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None


def _parse(raw: dict, preset: Optional[str]) -> ControllerConfig:
    if not isinstance(raw, dict):
        raise ConfigError("expected a mapping at top level")
    known = {"control_period_s", "clock_back_restart_s", "default_preset", "common", "presets"}
    extra = set(raw) - known
    if extra:
        raise ConfigError(f"unknown key {sorted(extra)[0]!r} (known: {', '.join(sorted(known))})")
    presets = raw.get("presets") or {}
    if not isinstance(presets, dict):
        raise ConfigError("presets must be a mapping")
    name = preset if preset is not None else raw.get("default_preset", "default")
    if name not in presets:
        raise ConfigError(f"preset {name!r} unknown; choose one of {sorted(presets)}")
    merged = deep_merge(_section(raw, "common"), presets[name] or {}, "")
    period = _num("control_period_s", raw.get("control_period_s"), positive=True)
    clock_back = _num("clock_back_restart_s", raw.get("clock_back_restart_s", 1.0), positive=True)

    r = _section(merged, "rmrc")
    rmrc = _build(RmrcSettings, r, "rmrc.",
                  {"joint_weights": _vec("rmrc.joint_weights", r.get("joint_weights"), N_JOINTS,
                                         positive=True)},
                  base_rotation_weight={"nonneg": True}, speed_fraction={"positive": True, "upper": 1.0})
    if rmrc.condition_stop <= rmrc.condition_slowdown:
        raise ConfigError("rmrc.condition_stop must be above rmrc.condition_slowdown")
    ik = _build(IkSettings, _section(merged, "ik"), "ik.", iterations={"positive": True, "integer": True})
    est = _build(EstimateSettings, _section(merged, "estimate"), "estimate.",
                 velocity_max_std_m={"positive": True})
    if est.lost_after_s < est.stale_after_s:
        raise ConfigError("estimate.lost_after_s must be >= estimate.stale_after_s")
    if est.orientation_fallback_std_rad < est.orientation_max_std_rad:
        raise ConfigError("estimate.orientation_fallback_std_rad must be >= estimate.orientation_max_std_rad")

    s = _section(merged, "scan")
    joint_names = [f"j{i + 1}" for i in range(N_JOINTS)]

    def sweep(joints_key: str, waypoints_key: str):
        names = s.get(joints_key)
        if not isinstance(names, list) or not names or any(n not in joint_names for n in names) \
                or len(set(names)) != len(names):
            raise ConfigError(f"scan.{joints_key} must be a list of distinct joint names of {joint_names}, "
                              f"got {names!r}")
        wps = s.get(waypoints_key)
        if not isinstance(wps, list) or not wps:
            raise ConfigError(f"scan.{waypoints_key} must be a non-empty list of angle lists (one per "
                              f"joint of scan.{joints_key})")
        return (tuple(joint_names.index(n) for n in names),
                tuple(_vec(f"scan.{waypoints_key}[{i}]", w, len(names)) for i, w in enumerate(wps)))
    joints, waypoints = sweep("joints", "waypoints")
    _, light_waypoints = sweep("joints", "light_waypoints")
    rescan_joints, rescan_waypoints = sweep("rescan_joints", "rescan_waypoints")
    reposition = s.get("reposition_pose")
    if not isinstance(reposition, str):
        raise ConfigError(f"scan.reposition_pose must be a pose name of config/robot.yaml or '', got {reposition!r}")
    scan = _build(ScanSettings, s, "scan.",
                  {"joints": joints, "waypoints": waypoints, "light_waypoints": light_waypoints,
                   "reposition_pose": reposition,
                   "rescan_joints": rescan_joints, "rescan_waypoints": rescan_waypoints},
                  speed_fraction={"positive": True, "upper": 1.0}, light_base_max_kg={"nonneg": True},
                  settle_look_after_s={"nonneg": True}, settle_look_gain={"nonneg": True},
                  settle_look_rate_rad_s={"nonneg": True}, reposition_look_s={"nonneg": True})

    a = _section(merged, "approach")
    dirs = a.get("directions")
    if not isinstance(dirs, list) or not dirs:
        raise ConfigError("approach.directions must be a non-empty list of 'radial' or [x, y, z]")
    parsed_dirs = tuple("radial" if d == "radial" else _unit(f"approach.directions[{i}]", d)
                        for i, d in enumerate(dirs))
    seeds = a.get("ik_seeds")
    if not isinstance(seeds, list):
        raise ConfigError("approach.ik_seeds must be a list of joint vectors")
    def number_list(key, positive=True, empty_ok=True):
        value = a.get(key)
        if not isinstance(value, list) or not (value or empty_ok):
            kind = ("positive numbers" if positive else "numbers") + ("" if empty_ok else ", not empty")
            raise ConfigError(f"approach.{key} must be a list of {kind}, got {value!r}")
        return tuple(_vec(f"approach.{key}", value, len(value), positive=positive)) if value else ()
    extra, fallback = number_list("extra_tilts_rad"), number_list("fallback_tilts_rad")
    standoffs = number_list("fallback_standoffs_m")
    slow_legs = number_list("slow_leg_fractions")
    if any(f >= 1.0 for f in slow_legs) or any(b >= a for a, b in zip(slow_legs, slow_legs[1:])):
        raise ConfigError("approach.slow_leg_fractions must fall strictly from below 1, got "
                          f"{list(slow_legs)}")
    azimuths = number_list("lean_azimuths_rad", positive=False, empty_ok=False)
    tilts = extra + fallback
    if any(t <= float(a.get("max_tilt_rad", 0.0)) for t in tilts) or list(tilts) != sorted(tilts):
        raise ConfigError("approach.extra_tilts_rad then approach.fallback_tilts_rad must rise above "
                          f"approach.max_tilt_rad, got {list(tilts)}")
    approach = _build(ApproachSettings, a, "approach.",
                      {"directions": parsed_dirs, "extra_tilts_rad": extra, "fallback_tilts_rad": fallback,
                       "lean_azimuths_rad": azimuths,
                       "fallback_standoffs_m": standoffs, "slow_leg_fractions": slow_legs,
                       "ik_seeds": tuple(_vec(f"approach.ik_seeds[{i}]", w, N_JOINTS)
                                         for i, w in enumerate(seeds))},
                      speed_fraction={"positive": True, "upper": 1.0},
                      min_condition_margin={"nonneg": True}, rotation_cost={"nonneg": True},
                      replan_rotation_margin_rad={"nonneg": True},
                      blind_s={"nonneg": True}, max_tilt_rad={"nonneg": True}, fit_margin_m={"nonneg": True}, refit_margin_m={"nonneg": True}, cruise_fraction={"nonneg": True, "upper": 1.0},
                      predict_iterations={"positive": True, "integer": True},
                      predict_iterations_max={"positive": True, "integer": True},
                      predict_tolerance_m={"positive": True},
                      random_seeds={"nonneg": True, "integer": True},
                      candidates_per_direction={"positive": True, "integer": True},
                      plan_workers={"nonneg": True, "integer": True},
                      standoff_max_transit_s={"positive": True},
                      min_leg_speed_scale={"nonneg": True, "upper": 1.0})

    if approach.predict_iterations_max < approach.predict_iterations:
        raise ConfigError(f"approach.predict_iterations_max must be >= approach.predict_iterations "
                          f"({approach.predict_iterations}), got {approach.predict_iterations_max}")

    v = _section(merged, "servo")
    servo = _build(ServoSettings, v, "servo.",
                   dict({k: _pid(v.get(k), f"servo.{k}") for k in ("lateral", "vertical", "depth")},
                        follow_plan_leg_speed=_flag(v, "follow_plan_leg_speed", "servo.")),
                   blind_advance_s={"nonneg": True}, depth_feedforward={"nonneg": True, "upper": 1.0},
                   advance_min_scale={"positive": True, "upper": 1.0})
    if servo.retreat_clearance_m > servo.advance_clearance_m:
        raise ConfigError(f"servo.retreat_clearance_m ({servo.retreat_clearance_m}) must not exceed "
                          f"servo.advance_clearance_m ({servo.advance_clearance_m})")
    c = _build(CaptureSettings, _section(merged, "capture"), "capture.",
               max_attempts={"positive": True, "integer": True}, velocity_filter_s={"nonneg": True})
    if c.stationary_tolerance_m < c.position_tolerance_m:
        raise ConfigError(f"capture.stationary_tolerance_m ({c.stationary_tolerance_m}) must not be below "
                          f"capture.position_tolerance_m ({c.position_tolerance_m})")
    rt = _section(merged, "retract")
    if not isinstance(rt.get("pose"), str):
        raise ConfigError(f"retract.pose must be a pose name of config/robot.yaml, got {rt.get('pose')!r}")
    options = rt.get("keep_joint_options")
    if not isinstance(options, list) or not options or any(
            not isinstance(keep, list) or any(n not in joint_names for n in keep) for keep in options):
        raise ConfigError("retract.keep_joint_options must be a non-empty list of lists of joint names of "
                          f"{joint_names}, got {options!r}")
    retract = _build(RetractSettings, rt, "retract.",
                     {"pose": rt["pose"], "keep_joint_options": tuple(
                         tuple(joint_names.index(n) for n in keep) for keep in options)},
                     speed_fraction={"positive": True, "upper": 1.0})
    abort = _build(AbortSettings, _section(merged, "abort"), "abort.",
                   reach_margin_m={"nonneg": True})
    reach = _build(ReachSettings, _section(merged, "reach"), "reach.",
                   samples={"positive": True, "integer": True}, refine={"positive": True, "integer": True},
                   seed={"nonneg": True, "integer": True})
    extra = set(merged) - {"max_joint_acceleration_rad_s2", "rmrc", "ik", "estimate", "scan",
                           "approach", "servo", "capture", "retract", "abort", "reach"}
    if extra:
        raise ConfigError(f"unknown key common.{sorted(extra)[0]!r}")
    return ControllerConfig(
        preset=str(name), control_period_s=period,
        max_joint_acceleration_rad_s2=_vec("max_joint_acceleration_rad_s2",
                                           merged.get("max_joint_acceleration_rad_s2"), N_JOINTS,
                                           positive=True),
        rmrc=rmrc, ik=ik, estimate=est, scan=scan, approach=approach, servo=servo, capture=c,
        retract=retract, abort=abort, reach=reach, clock_back_restart_s=clock_back)


def load_controller_config(path: Path | str | None = None, preset: Optional[str] = None) -> ControllerConfig:
    """Parse ``config/controller.yaml`` (or ``path``) with ``preset`` (default: the file's
    ``default_preset``). Raises :class:`ConfigError` naming the file and the key."""
    path = Path(path) if path is not None else config_path("controller.yaml")
    try:
        raw = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"controller config not found: {path}") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: malformed YAML: {exc}") from None
    return parse_controller_config(raw, preset, str(path))


def load_controller_yaml(path: Path | str | None = None) -> dict:
    """The raw mapping of the controller YAML (for tests and tools that tweak a value)."""
    path = Path(path) if path is not None else config_path("controller.yaml")
    return yaml.safe_load(Path(path).read_text())
