"""Resolved-motion-rate control of the free-floating arm through the Generalized Jacobian (ROS-free).

Law: θ̇ = J*⁺_W v_d, the weighted damped-least-squares inverse of the GJM's task rows
(:func:`procan_ros.dynamics.generalized_jacobian`, zero momentum). Frames and units:

* ``q`` (13,) is the Pinocchio free-flyer configuration (:func:`procan_ros.dynamics.configuration`):
  base position (m) and quaternion (x y z w) in ``world`` (from ``/base/odom``), joints j1..j6 (rad);
* task velocities are TCP velocities in ``world`` axes: linear (m/s) of the ``tcp`` origin and
  angular (rad/s) — the inertial velocity the TCP must have, the base's reaction included;
* joint rates are rad/s, j1..j6.

Besides the plain law, :func:`resolve_rates` applies, in this order:

1. task rows: position (3) + tool-axis alignment (2 rows: the angular velocity components
   perpendicular to the tool axis, so the roll about the tool axis is left free) or position only
   or the full twist (6);
2. the redundancy goes to the base: the pseudo-inverse minimises θ̇ᵀ W θ̇ with
   W = diag(joint_weights) + μ BᵀB, B the base angular velocity per joint rate (rows 3..5 of
   −H_b⁻¹ H_bm, :func:`base_rate_map`), so among the rates that realise the task it picks those
   that turn the base least; an optional secondary joint-rate vector is projected into the
   task's null space;
3. damped least squares: λ² = λ_max² (1 − (σ_min/ε)²) when σ_min < ε (Nakamura / Maciejewski),
   bounded rates at and near a singularity;
4. singularity slow-down (MoveIt Servo style): with κ the condition number of the task
   Jacobian (angular rows scaled by ``condition_length_m``), the command is scaled by
   1 − (κ − κ_slow)/(κ_stop − κ_slow) between the thresholds and stopped beyond κ_stop, but only
   when it moves towards the singularity (κ grows along the command);
5. joint limits: a joint within ``limit_stop_margin_rad`` of ±limit that the solution drives
   outwards is frozen and the task re-solved without it (saturation in the null space); inside
   ``limit_slow_zone_rad`` its outward rate is capped in proportion to the distance left;
6. uniform scaling so that no |θ̇_j| exceeds ``speed_fraction`` · ω_j (ω, or ω40 with the
   payload): the TCP keeps its direction (:func:`resolve_rates_advance_last`: the advance along
   the tool axis gives way first, the alignment across it keeps its speed).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Optional, Tuple

import numpy as np
import pinocchio as pin

from procan_ros import dynamics as dyn
from procan_ros.controller_config import IkSettings, RmrcSettings
from procan_ros.robot_config import N_JOINTS

TASK_MODES = ("position", "position_axis", "full")


@dataclass
class RmrcResult:
    """What :func:`resolve_rates` decided.

    ``rates`` rad/s (j1..j6); ``tcp_twist`` the TCP twist J* θ̇ it produces (world axes, m/s and
    rad/s); ``base_angular_velocity`` B θ̇ (rad/s, base_link axes); ``condition`` κ of the task
    Jacobian; ``damping`` λ; ``scale`` the total factor applied to the unconstrained solution
    (singularity × limits × speed; :func:`resolve_rates_advance_last`: the share of the advance
    realised); ``frozen`` joints stopped at a limit margin; ``status`` one
    of ``ok``, ``slowdown`` (κ between thresholds), ``singular`` (κ beyond the stop threshold),
    ``joint_limit`` (a joint frozen or capped), ``speed_limited`` (ω scaling active).
    """

    rates: np.ndarray
    tcp_twist: np.ndarray
    base_angular_velocity: np.ndarray
    condition: float
    damping: float
    scale: float
    frozen: Tuple[int, ...] = ()
    status: str = "ok"
    flags: Tuple[str, ...] = field(default_factory=tuple)


# ----------------------------------------------------------------- model quantities
def tcp_pose(model: pin.Model, data: pin.Data, q) -> Tuple[np.ndarray, np.ndarray]:
    """(position m, rotation 3×3) of ``tcp`` in ``world``; the tool axis is the rotation's x column."""
    pose = dyn.frame_pose(model, data, q, "tcp")
    return pose.translation.copy(), pose.rotation.copy()


def base_rate_map(model: pin.Model, data: pin.Data, q) -> np.ndarray:
    """−H_b⁻¹ H_bm (6×6): base twist (base_link axes: v0 m/s, w0 rad/s) per joint rate, zero
    momentum. Rows 3..5 (B) are the base angular velocity per joint rate."""
    h_b, h_bm = dyn.base_blocks(model, data, q)
    return -dyn.small_solve(h_b, h_bm)


def free_floating_step(model: pin.Model, data: pin.Data, q, rates, dt: float) -> np.ndarray:
    """``q`` (13,) after ``dt`` s of joint ``rates`` (rad/s) with the base following the
    zero-momentum reaction (:func:`base_rate_map`; Pinocchio ``integrate`` on the free-flyer)."""
    rates = np.asarray(rates, dtype=float)
    return pin.integrate(model, q, np.concatenate([base_rate_map(model, data, q) @ rates, rates]) * dt)


def base_rotation_angle(q) -> float:
    """Angle (rad) of the base's rotation from the world axes in the configuration ``q`` (13,)."""
    return norm(pin.log3(pin.Quaternion(np.asarray(q[3:7])).toRotationMatrix()))


def _floats3(v) -> Tuple[float, float, float]:
    x, y, z = np.asarray(v, dtype=float).reshape(3).tolist()
    return x, y, z


def _cross(a, b) -> Tuple[float, float, float]:
    """a × b of two 3-tuples of floats."""
    return a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]


def _unit(v) -> Tuple[float, float, float]:
    """A 3-tuple of floats scaled to unit length (NaNs for a zero vector, as numpy gives)."""
    n = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    if n == 0.0:
        return math.nan, math.nan, math.nan
    return v[0] / n, v[1] / n, v[2] / n


def cross3(a, b) -> np.ndarray:
    """a × b of two 3-vectors (np.cross is ~10× slower on single vectors; the IK calls it a lot)."""
    return np.array(_cross(_floats3(a), _floats3(b)))


def norm(v) -> float:
    """Euclidean norm of a 1-D float vector: the value of ``np.linalg.norm`` (√(v·v)) without
    its per-call overhead (the plan's IK and predictions call it ~10⁵ times)."""
    v = np.asarray(v, dtype=float)
    return math.sqrt(float(v @ v))


def _perpendicular_rows(a) -> Tuple[Tuple[float, float, float], Tuple[float, float, float]]:
    helper = (1.0, 0.0, 0.0) if abs(a[0]) < 0.9 else (0.0, 1.0, 0.0)
    b1 = _unit(_cross(a, helper))
    return b1, _cross(a, b1)


def perpendicular_basis(axis) -> np.ndarray:
    """2×3: two unit rows orthogonal to ``axis`` and to each other."""
    return np.array(_perpendicular_rows(_unit(_floats3(axis))))


def axis_alignment_rate(tool_axis, desired_axis, gain: float, max_rate: float) -> np.ndarray:
    """Angular velocity (rad/s, world) turning ``tool_axis`` onto ``desired_axis``: gain · angle
    about ``tool_axis × desired_axis``, at most ``max_rate``; no roll about the tool axis."""
    a, d = _unit(_floats3(tool_axis)), _unit(_floats3(desired_axis))
    c = _cross(a, d)
    s = math.sqrt(c[0] * c[0] + c[1] * c[1] + c[2] * c[2])
    cos = a[0] * d[0] + a[1] * d[1] + a[2] * d[2]
    angle = math.atan2(s, cos)
    if s < 1e-9:
        if cos > 0:
            return np.zeros(3)
        c, s = _perpendicular_rows(a)[0], 1.0  # opposite: turn about any perpendicular axis
    rate = min(gain * angle, max_rate)
    return np.array(c) / s * rate


def axis_angle_error(tool_axis, desired_axis) -> float:
    """Angle (rad) between two directions."""
    a, d = _floats3(tool_axis), _floats3(desired_axis)
    c = _cross(a, d)
    return math.atan2(math.sqrt(c[0] * c[0] + c[1] * c[1] + c[2] * c[2]),
                      a[0] * d[0] + a[1] * d[1] + a[2] * d[2])


def face_aligned_rotation(direction, tool_y, face_axes=np.eye(3)) -> np.ndarray:
    """Tool rotation (world, columns x y z) with x along ``direction`` and y the face axis of the
    target (columns of ``face_axes``, world) perpendicular to it that is nearest ``tool_y``: the
    square cage then sits square to a cube approached along a face normal, with the least roll."""
    x = np.asarray(direction, dtype=float)
    x = x / norm(x)
    best, best_dot = None, -np.inf
    for k in range(3):
        for sign in (1.0, -1.0):
            c = sign * np.asarray(face_axes, dtype=float)[:, k]
            c = c - np.dot(c, x) * x
            n = norm(c)
            if n < 0.5:
                continue
            c = c / n
            d = float(np.dot(c, tool_y))
            if d > best_dot:
                best, best_dot = c, d
    if best is None:
        best = perpendicular_basis(x)[0]
    return np.column_stack([x, best, cross3(x, best)])


def cage_rotation(direction, tool_y, face_axes, half_edge: float, roll_step_rad: float = np.radians(2.0),
                  prefer_within_m: float = 0.001) -> Tuple[np.ndarray, float]:
    """Tool rotation (world, columns x y z) with x along ``direction`` and the roll about it that
    best fits a cube (faces along the columns of ``face_axes``, half edge ``half_edge`` m) into a
    square cage: the cube's silhouette across the tool axis has half extent
    ``half_edge · Σ_i |y·e_i|`` along the cage's y (and z); the roll minimises the larger of the
    two. The face-aligned roll of :func:`face_aligned_rotation` (the least roll from ``tool_y``) is
    kept when it is within ``prefer_within_m`` of the best. Returns (rotation, half extent m)."""
    axes = np.asarray(face_axes, dtype=float)

    def half_extent(rot):
        return float(half_edge * np.max(np.abs(rot[:, 1:].T @ axes).sum(axis=1)))
    aligned = face_aligned_rotation(direction, tool_y, axes)
    x, y0 = aligned[:, 0], aligned[:, 1]
    aligned_h = half_extent(aligned)
    best, best_h = aligned, aligned_h
    # every roll at once: the cage's y and z (rows) and the silhouette's half extent per roll
    rolls = np.arange(roll_step_rad, np.pi / 2, roll_step_rad)
    ys = np.cos(rolls)[:, None] * y0 + np.sin(rolls)[:, None] * cross3(x, y0)
    zs = np.cross(x, ys)
    extents = half_edge * np.maximum(np.abs(ys @ axes).sum(axis=1), np.abs(zs @ axes).sum(axis=1))
    for k, h in enumerate(extents.tolist()):       # the first roll that is better by 1e-9
        if h < best_h - 1e-9:
            best, best_h = np.column_stack([x, ys[k], zs[k]]), h
    if aligned_h <= best_h + prefer_within_m:
        return aligned, aligned_h
    # of the roll's four symmetric choices, the one nearest tool_y
    choices = [best @ pin.exp3(np.array([k * np.pi / 2, 0.0, 0.0])) for k in range(4)]
    best = max(choices, key=lambda r: float(np.dot(r[:, 1], tool_y)))
    return best, best_h


def rotation_rate(rotation, desired, gain: float, max_rate: float) -> np.ndarray:
    """Angular velocity (rad/s, world) turning ``rotation`` onto ``desired`` (both world, 3×3):
    gain · log(R_d Rᵀ), at most ``max_rate``."""
    err = pin.log3(np.asarray(desired) @ np.asarray(rotation).T)
    angle = float(np.linalg.norm(err))
    if angle < 1e-12:
        return np.zeros(3)
    return err / angle * min(gain * angle, max_rate)


def rotation_error(rotation, desired) -> float:
    """Angle (rad) between two rotations."""
    return float(np.linalg.norm(pin.log3(np.asarray(desired) @ np.asarray(rotation).T)))


def task_rows(gjm: np.ndarray, tool_axis, mode: str) -> np.ndarray:
    """Selection of task rows from the 6×6 GJM (world axes) for ``mode`` in :data:`TASK_MODES`:
    (3×6) linear; (5×6) linear + angular ⊥ tool axis; (6×6) full twist."""
    if mode == "position":
        return gjm[:3]
    if mode == "position_axis":
        return np.vstack([gjm[:3], perpendicular_basis(tool_axis) @ gjm[3:]])
    if mode == "full":
        return gjm
    raise ValueError(f"task mode {mode!r} unknown; choose one of {TASK_MODES}")


def task_vector(linear, angular, tool_axis, mode: str) -> np.ndarray:
    """Desired task velocity matching :func:`task_rows` (m/s, rad/s, world axes)."""
    linear = np.asarray(linear, dtype=float)
    angular = np.zeros(3) if angular is None else np.asarray(angular, dtype=float)
    if mode == "position":
        return linear
    if mode == "position_axis":
        return np.concatenate([linear, perpendicular_basis(tool_axis) @ angular])
    return np.concatenate([linear, angular])


def condition_number(jac: np.ndarray, n_linear: int = 3, length: float = 0.1) -> float:
    """κ = σ_max/σ_min of ``jac`` with rows past ``n_linear`` (angular, rad/s) scaled by
    ``length`` (m) so both kinds of rows are in m/s; inf at a singularity."""
    j = jac.copy()
    j[n_linear:] *= length
    s = np.linalg.svd(j, compute_uv=False)
    return float(s[0] / s[-1]) if s[-1] > 1e-12 else float("inf")


def singularity_scale(condition: float, slow: float, stop: float) -> float:
    """1 below ``slow``, linear to 0 at ``stop``, 0 beyond."""
    if condition <= slow:
        return 1.0
    if condition >= stop:
        return 0.0
    return 1.0 - (condition - slow) / (stop - slow)


def weighted_dls(jac: np.ndarray, v: np.ndarray, weight: np.ndarray, damping_max: float,
                 sigma_threshold: float) -> Tuple[np.ndarray, np.ndarray, float]:
    """Weighted damped least squares: θ̇ = W⁻¹Jᵀ(J W⁻¹ Jᵀ + λ²I)⁻¹ v with W symmetric positive
    definite; λ² = λ_max²(1 − (σ_min/ε)²) when the smallest singular value σ_min of J W^-½ is
    below ε. Returns (θ̇, the weighted pseudo-inverse n×m, λ)."""
    evals, evecs = np.linalg.eigh(weight)
    w_inv_half = evecs @ np.diag(1.0 / np.sqrt(evals)) @ evecs.T
    jt = jac @ w_inv_half
    u, s, vt = np.linalg.svd(jt, full_matrices=False)
    s_min = s[-1] if s.size else 0.0
    lam2 = 0.0
    if s_min < sigma_threshold:
        lam2 = damping_max ** 2 * (1.0 - (s_min / sigma_threshold) ** 2)
    inv = w_inv_half @ vt.T @ np.diag(s / (s ** 2 + lam2)) @ u.T
    return inv @ v, inv, float(np.sqrt(lam2))


# ----------------------------------------------------------------- the law
def joint_rate_caps(joints, speed_limit, settings: RmrcSettings, joint_limit: float,
                    speed_fraction: float) -> Tuple[np.ndarray, np.ndarray]:
    """(upper, lower) caps (rad/s, ≥ 0) of each joint's rate in the positive and the negative
    direction: ``speed_fraction`` · ``speed_limit``, capped in proportion to the room left
    within ``limit_slow_zone_rad`` of the stop margin (``joint_limit`` − ``limit_stop_margin_rad``)
    in the direction towards that limit."""
    joints = np.asarray(joints, dtype=float)
    caps = speed_fraction * np.asarray(speed_limit, dtype=float)
    room = joint_limit - settings.limit_stop_margin_rad - np.abs(joints)
    slow = room < settings.limit_slow_zone_rad
    zone = caps * np.clip(room / settings.limit_slow_zone_rad, 0.0, 1.0)
    return np.where(slow & (joints > 0), zone, caps), np.where(slow & (joints < 0), zone, caps)


def resolve_rates(model: pin.Model, data: pin.Data, q, linear, angular=None, *,
                  settings: RmrcSettings, speed_limit: np.ndarray, joint_limit: float,
                  mode: str = "position_axis", secondary: Optional[np.ndarray] = None,
                  speed_fraction: Optional[float] = None) -> RmrcResult:
    """Joint rates (rad/s) realising the TCP velocity ``linear`` (m/s, world) and, by ``mode``,
    ``angular`` (rad/s, world; only its part ⊥ the tool axis for ``position_axis``) with the base
    free (zero momentum), under the limits listed in the module docstring.

    ``q``: free-flyer configuration (13,) from odometry and joint states; ``speed_limit``: ω or
    ω40 (rad/s, 6); ``joint_limit``: ±limit (rad); ``secondary``: joint rates (rad/s) wanted in
    the null space (posture, limit repulsion); ``speed_fraction`` overrides the settings'.
    """
    q = dyn.check_q(model, q)
    joints = q[7:]
    frac = settings.speed_fraction if speed_fraction is None else float(speed_fraction)
    gjm = dyn.generalized_jacobian(model, data, q, "tcp")
    _, rot = tcp_pose(model, data, q)
    tool_axis = rot[:, 0]
    jac = task_rows(gjm, tool_axis, mode)
    v = task_vector(linear, angular, tool_axis, mode)
    if not np.all(np.isfinite(v)):
        raise ValueError(f"desired task velocity contains NaN or inf: {v.tolist()}")
    bmap = base_rate_map(model, data, q)[3:]
    weight = np.diag(np.asarray(settings.joint_weights, dtype=float)) \
        + settings.base_rotation_weight * bmap.T @ bmap
    kappa = condition_number(jac, 3, settings.condition_length_m)
    flags = []

    # saturation in the null space: freeze joints that the solution drives through a limit margin
    lim_stop = joint_limit - settings.limit_stop_margin_rad
    active = np.ones(N_JOINTS, dtype=bool)
    rates = np.zeros(N_JOINTS)
    lam = 0.0
    for _ in range(N_JOINTS):
        cols = np.flatnonzero(active)
        if cols.size == 0:
            rates = np.zeros(N_JOINTS)
            break
        sub_w = weight[np.ix_(cols, cols)]
        sol, inv, lam = weighted_dls(jac[:, cols], v, sub_w, settings.damping_max,
                                     settings.sigma_threshold)
        rates = np.zeros(N_JOINTS)
        rates[cols] = sol
        if secondary is not None:
            sec = np.asarray(secondary, dtype=float)[cols]
            null = np.eye(cols.size) - inv @ jac[:, cols]
            rates[cols] += null @ sec
        outward = (np.abs(joints) >= lim_stop) & (np.sign(rates) == np.sign(joints)) & (rates != 0) & active
        if not outward.any():
            break
        active &= ~outward
    frozen = tuple(int(i) for i in np.flatnonzero(~active))
    if frozen:
        flags.append("joint_limit")

    # singularity slow-down / stop, only when moving towards the singularity
    sing = 1.0
    if kappa > settings.condition_slowdown:
        probe = q.copy()
        probe[7:] = joints + rates * settings.condition_probe_s
        jac_probe = task_rows(dyn.generalized_jacobian(model, data, probe, "tcp"),
                              tcp_pose(model, data, probe)[1][:, 0], mode)
        if condition_number(jac_probe, 3, settings.condition_length_m) > kappa:
            sing = singularity_scale(kappa, settings.condition_slowdown, settings.condition_stop)
            flags.append("singular" if sing == 0.0 else "slowdown")
    rates = rates * sing

    # joint-limit slow zone and the uniform speed scaling (ω or ω40)
    upper, lower = joint_rate_caps(joints, speed_limit, settings, joint_limit, frac)
    caps = np.where(rates >= 0, upper, lower)
    in_zone = caps < frac * np.asarray(speed_limit, dtype=float)    # heading into its slow zone
    with np.errstate(divide="ignore", invalid="ignore"):
        ratios = np.where(np.abs(rates) > 1e-12, np.abs(rates) / np.maximum(caps, 1e-12), 0.0)
    worst = float(ratios.max()) if ratios.size else 0.0
    speed = 1.0
    if worst > 1.0:
        speed = 1.0 / worst
        binding = int(np.argmax(ratios))
        flags.append("joint_limit" if in_zone[binding] else "speed_limited")
    rates = rates * speed

    status = "ok"
    for name in ("singular", "joint_limit", "slowdown", "speed_limited"):
        if name in flags:
            status = name
            break
    return RmrcResult(rates=rates, tcp_twist=gjm @ rates, base_angular_velocity=bmap @ rates,
                      condition=kappa, damping=lam, scale=sing * speed, frozen=frozen,
                      status=status, flags=tuple(dict.fromkeys(flags)))


def resolve_rates_advance_last(model: pin.Model, data: pin.Data, q, linear, angular, axis, *,
                               settings: RmrcSettings, speed_limit: np.ndarray, joint_limit: float,
                               mode: str = "full") -> Tuple[RmrcResult, float]:
    """:func:`resolve_rates` for ``linear`` (m/s, world) and ``angular`` (rad/s, world) where,
    when only the joints' speed caps bind (status ``speed_limited``), the part of ``linear``
    along the unit ``axis`` (the advance) gives way first: the rates are those of the rest (the
    alignment across the axis and the rotation) plus the largest share s in [0, 1] of the
    advance's that keeps every joint within its cap, instead of the whole command scaled
    uniformly. The law is linear in the command there (the same Jacobian, damping and active
    joints); when the rest alone exceeds the caps it is scaled and s = 0. Any other status
    (singular, slow-down, joint limit): the plain :func:`resolve_rates`, s = its scale.

    Returns (the result, s: the share of the advance that is realised)."""
    kw = dict(settings=settings, speed_limit=speed_limit, joint_limit=joint_limit, mode=mode)
    full = resolve_rates(model, data, q, linear, angular, **kw)
    if full.status != "speed_limited" or full.scale <= 0.0:
        return full, full.scale
    axis = np.asarray(axis, dtype=float)
    linear = np.asarray(linear, dtype=float)
    cross = resolve_rates(model, data, q, linear - float(np.dot(linear, axis)) * axis, angular, **kw)
    if cross.status == "speed_limited":
        return cross, 0.0
    if cross.status != "ok":
        return full, full.scale
    # each joint's caps as resolve_rates holds them, in both directions: a joint heading into its
    # slow zone has a lower one (whichever joint binds the full command)
    upper, lower = joint_rate_caps(np.asarray(q, dtype=float)[7:], speed_limit, settings, joint_limit,
                                   settings.speed_fraction)
    advance = full.rates / full.scale - cross.rates
    share = 1.0
    for c, d, up, low in zip(cross.rates, advance, upper, lower):
        if d > 1e-12:
            share = min(share, (up - c) / d)
        elif d < -1e-12:
            share = min(share, (-low - c) / d)
    share = float(np.clip(share, 0.0, 1.0))

    def mix(a, b):
        return a + share * (b / full.scale - a)
    return RmrcResult(rates=mix(cross.rates, full.rates), tcp_twist=mix(cross.tcp_twist, full.tcp_twist),
                      base_angular_velocity=mix(cross.base_angular_velocity, full.base_angular_velocity),
                      condition=full.condition, damping=full.damping, scale=share, frozen=(),
                      status=full.status, flags=full.flags), share


def joint_space_rates(current, goal, speed_limit, speed_fraction: float, gain: float,
                      joint_limit: float, margin: float, min_speed_fraction: float = 0.0) -> np.ndarray:
    """Rates (rad/s) moving ``current`` towards ``goal`` (rad) on a straight joint-space line:
    gain · (goal − current), clamped goal inside ±(limit − margin), scaled uniformly so no joint
    exceeds speed_fraction · ``speed_limit`` (all joints arrive together), and (for
    ``min_speed_fraction`` > 0) not below that fraction of it until the goal is reached (no
    slow exponential tail: cruise, then stop within one period)."""
    lim = joint_limit - margin
    goal = np.clip(np.asarray(goal, dtype=float), -lim, lim)
    rates = gain * (goal - np.asarray(current, dtype=float))
    caps = np.asarray(speed_limit, dtype=float)
    ratio = float(np.max(np.abs(rates) / caps))
    if ratio > speed_fraction:
        return rates * (speed_fraction / ratio)
    if 1e-9 < ratio < min_speed_fraction:
        return rates * (min_speed_fraction / ratio)
    return rates


# ----------------------------------------------------------------- inverse kinematics (plan)
def solve_ik(model: pin.Model, data: pin.Data, joints0, target_position, target_axis=None, *,
             settings: IkSettings, joint_limit: float, target_rotation=None,
             base_position=(0.0, 0.0, 0.0), base_quaternion=(0.0, 0.0, 0.0, 1.0)
             ) -> Tuple[np.ndarray, float, float]:
    """Joints (rad) putting the TCP at ``target_position`` with its tool axis along ``target_axis``
    (both in ``world``; the base held at the given pose, default the identity so that both are in
    ``base_link``). With ``target_rotation`` (3×3, same frame) the full orientation is solved
    and the returned angular error is the rotation's. Damped Gauss-Newton on the fixed-base
    Jacobian from ``joints0``, joints kept inside ±(limit − margin).
    Returns (joints, position error m, axis or rotation error rad)."""
    lim = joint_limit - settings.limit_margin_rad
    joints = np.clip(np.asarray(joints0, dtype=float).copy(), -lim, lim)
    target = np.asarray(target_position, dtype=float)
    axis = None if target_axis is None else np.asarray(target_axis, dtype=float) / norm(target_axis)
    rot_goal = None if target_rotation is None else np.asarray(target_rotation, dtype=float)
    fid = dyn.frame_id(model, "tcp")
    weight = settings.axis_weight_m
    # the task rows (position; then the rotation, or the two axis rows ⊥ the tool) and errors
    n_rows = 6 if rot_goal is not None else (5 if axis is not None else 3)
    j = np.empty((n_rows, N_JOINTS))
    e = np.empty(n_rows)
    damping = settings.damping ** 2 * np.eye(n_rows)
    pos_err, ang_err = float("inf"), 0.0
    q = dyn.configuration(base_position, base_quaternion, joints)
    for it in range(settings.iterations + 1):
        q[7:] = joints                      # the base part of q (7) stays
        # the frame Jacobian; it also updates data.oMf[fid] (forward kinematics)
        jac = pin.computeFrameJacobian(model, data, q, fid, dyn.LOCAL_WORLD_ALIGNED)[:, dyn.BASE:]
        pose = data.oMf[fid]
        e[:3] = target - pose.translation
        j[:3] = jac[:3]
        pos_err = norm(e[:3])
        ang_err = 0.0
        if rot_goal is not None:
            e_rot = pin.log3(rot_goal @ pose.rotation.T)
            ang_err = norm(e_rot)
            j[3:] = weight * jac[3:]
            e[3:] = weight * e_rot
        elif axis is not None:
            tool = pose.rotation[:, 0]
            ang_err = axis_angle_error(tool, axis)
            perp = perpendicular_basis(tool)
            j[3:] = weight * perp @ jac[3:]
            e[3:] = weight * perp @ axis_alignment_rate(tool, axis, 1.0, np.pi)
        if (pos_err < settings.position_tolerance_m and ang_err < settings.axis_tolerance_rad) \
                or it == settings.iterations:
            break
        step = j.T @ dyn.small_solve(j @ j.T + damping, e)
        length = norm(step)
        if length > settings.max_step_rad:
            step *= settings.max_step_rad / length
        joints = np.clip(joints + step, -lim, lim)
    return joints, pos_err, ang_err
