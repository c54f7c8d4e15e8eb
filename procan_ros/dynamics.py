"""Free-floating PROCaN dynamics on Pinocchio: frame poses, momentum blocks, the Generalized Jacobian.

Conventions (Pinocchio's free-flyer root):
* configuration ``q`` (13,) = [base position in ``world`` (m), base quaternion x y z w, j1..j6 (rad)];
* velocity ``v`` (12,) = [base twist in ``base_link`` axes (v0 in m/s, w0 in rad/s), j1..j6 rates];
* ``H_b`` (6×6), ``H_bm`` (6×6), ``H_m`` (6×6) are blocks of the joint-space mass matrix (CRBA);
  their first rows give the system's spatial momentum expressed in ``base_link`` at its origin;
* Jacobians default to ``LOCAL_WORLD_ALIGNED``: linear velocity of the frame origin and angular
  velocity, both in ``world`` axes.

With zero external force, ``H_b V_b + H_bm θ̇ = L0``, so ``V_b = H_b⁻¹(L0 − H_bm θ̇)`` and the
end-effector twist is ``J* θ̇ + J_b H_b⁻¹ L0`` with ``J* = J_m − J_b H_b⁻¹ H_bm`` (Umetani &
Yoshida); ``H* = H_m − H_bmᵀ H_b⁻¹ H_bm`` is the free-flying inertia (Xu & Kanade).
"""
from __future__ import annotations

import functools
import math
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Optional, Tuple

import numpy as np
import pinocchio as pin

from procan_ros.resources import urdf_path
from procan_ros.robot_config import N_JOINTS, ConfigError, check_mass

BASE = 6  # number of base coordinates in v
LOCAL_WORLD_ALIGNED = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED

try:  # numpy's LAPACK gufuncs (gesv), which np.linalg.solve wraps
    from numpy.linalg import _umath_linalg as _lapack_gufuncs
except ImportError:  # pragma: no cover - a numpy without them: the public call only
    _lapack_gufuncs = None


class ModelError(ValueError):
    """The robot description or an input vector is invalid; the message says which."""


def robot_urdf_text(base_mass: Optional[float] = None, urdf: Path | str | None = None) -> str:
    """URDF text of the robot with the base link's mass set to ``base_mass`` (kg).

    The base inertia tensor is scaled with the mass (same geometry), so Pinocchio and
    PyBullet, both loading this text, see the same base. ``urdf`` defaults to the shipped
    ``urdf/procan.urdf``.
    """
    path = Path(urdf) if urdf is not None else urdf_path("procan.urdf")
    try:
        root = ET.fromstring(path.read_text())
    except FileNotFoundError:
        raise ModelError(f"URDF not found: {path}") from None
    except ET.ParseError as exc:
        raise ModelError(f"URDF {path} is not valid XML: {exc}") from None
    if root.tag != "robot":
        raise ModelError(f"URDF {path}: root element is <{root.tag}>, expected <robot>")
    if base_mass is None:
        return ET.tostring(root, encoding="unicode")
    try:
        base_mass = check_mass("base_mass", base_mass)
    except ConfigError as exc:
        raise ModelError(str(exc)) from None
    base = root.find("link[@name='base_link']")
    mass_el = base.find("inertial/mass") if base is not None else None
    inertia_el = base.find("inertial/inertia") if base is not None else None
    if mass_el is None or inertia_el is None:
        raise ModelError(f"URDF {path}: base_link has no <inertial> with mass and inertia")
    scale = base_mass / float(mass_el.get("value"))
    mass_el.set("value", repr(base_mass))
    for key in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz"):
        inertia_el.set(key, repr(float(inertia_el.get(key, "0")) * scale))
    return ET.tostring(root, encoding="unicode")


def build_model(base_mass: Optional[float] = None, urdf: Path | str | None = None) -> pin.Model:
    """Pinocchio model of PROCaN with a free-flyer root (see :func:`robot_urdf_text`)."""
    text = robot_urdf_text(base_mass, urdf)
    try:
        model = pin.buildModelFromXML(text, pin.JointModelFreeFlyer())
    except (RuntimeError, ValueError) as exc:
        raise ModelError(f"Pinocchio cannot build the URDF: {exc}") from None
    if model.nv != BASE + N_JOINTS:
        raise ModelError(f"expected a free-flyer + {N_JOINTS} revolute joints, got nv = {model.nv}")
    return model


def small_solve(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.linalg.solve(a, b)`` for the small float64 systems of the control and planning loops
    (6×6: the base reaction, the IK's damped normal equations): the same LAPACK gufunc called
    without the wrapper's per-call dispatch and error-state set-up, so the same result to the bit
    at under half the cost (~4 µs against ~10 µs; one plan solves ~10⁵ of them). A result that
    is not finite (a singular or non-finite ``a``; numpy then also warns) is solved again by
    ``np.linalg.solve``, which raises ``LinAlgError``."""
    if _lapack_gufuncs is not None and a.dtype == np.float64 and b.dtype == np.float64:
        x = (_lapack_gufuncs.solve1 if b.ndim == 1 else _lapack_gufuncs.solve)(a, b)
        if math.isfinite(x.sum()):
            return x
    return np.linalg.solve(a, b)


def frame_id(model: pin.Model, name: str) -> int:
    if not model.existFrame(name):
        raise ModelError(f"frame {name!r} not in the model")
    return model.getFrameId(name)


def configuration(base_position=(0.0, 0.0, 0.0), base_quaternion=(0.0, 0.0, 0.0, 1.0),
                  joints=np.zeros(N_JOINTS)) -> np.ndarray:
    """Pack q (13,) from base position (m, world), base quaternion (x y z w) and joints (rad)."""
    pos = _finite("base_position", base_position, 3)
    quat = _finite("base_quaternion", base_quaternion, 4)
    norm = np.linalg.norm(quat)
    if norm < 1e-9:
        raise ModelError("base_quaternion has zero norm")
    return np.concatenate([pos, quat / norm, joint_vector("joints", joints)])


def joint_vector(name: str, value) -> np.ndarray:
    """Validate a j1..j6 vector (rad or rad/s): length 6, finite."""
    return _finite(name, value, N_JOINTS)


def _finite(name: str, value, length: int) -> np.ndarray:
    try:
        v = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ModelError(f"{name} must be {length} numbers, got {value!r}") from None
    if v.shape != (length,):
        raise ModelError(f"{name} must have {length} values, got {v.shape[0]}")
    if not np.isfinite(v).all():
        raise ModelError(f"{name} contains NaN or inf: {v.tolist()}")
    return v


def check_q(model: pin.Model, q) -> np.ndarray:
    """Validate a configuration vector (length nq, finite, unit quaternion)."""
    if not (isinstance(q, np.ndarray) and q.dtype == np.float64 and q.shape == (model.nq,)
            and math.isfinite(q.sum())):      # the loops' own vectors pass without the copies
        q = _finite("q", q, model.nq)
    x, y, z, w = q[3:7].tolist()
    if abs(math.sqrt(x * x + y * y + z * z + w * w) - 1.0) > 1e-6:
        raise ModelError(f"q's base quaternion is not unit (norm {np.linalg.norm(q[3:7]):.6g})")
    return q


def frame_pose(model: pin.Model, data: pin.Data, q, frame: str) -> pin.SE3:
    """Pose of ``frame`` in ``world`` at configuration ``q``."""
    fid = frame_id(model, frame)
    pin.forwardKinematics(model, data, check_q(model, q))
    return pin.updateFramePlacement(model, data, fid)


def _symmetric(upper: np.ndarray) -> np.ndarray:
    """The symmetric matrix whose upper triangle is ``upper``'s (CRBA fills only that one; what
    lies below it is not part of the result)."""
    full = np.array(upper)
    lower = _lower_indices(full.shape[0])
    full[lower] = full.T[lower]
    return full


@functools.lru_cache(maxsize=None)
def _lower_indices(n: int) -> Tuple[np.ndarray, np.ndarray]:
    return np.tril_indices(n, -1)


def mass_matrix(model: pin.Model, data: pin.Data, q) -> np.ndarray:
    """Full symmetric joint-space mass matrix (12×12) at ``q`` (CRBA fills the upper triangle)."""
    return _symmetric(pin.crba(model, data, check_q(model, q)))


def base_blocks(model: pin.Model, data: pin.Data, q) -> Tuple[np.ndarray, np.ndarray]:
    """(H_b 6×6, H_bm 6×n): the base rows of the mass matrix at ``q`` (what the zero-momentum
    base reaction needs, without the arm block)."""
    upper = pin.crba(model, data, check_q(model, q))
    return _symmetric(upper[:BASE, :BASE]), upper[:BASE, BASE:].copy()


def base_rate_maps(model: pin.Model, data: pin.Data, joints) -> np.ndarray:
    """−H_b⁻¹ H_bm (n × 6 × n_joints) at each row of ``joints`` (n × 6, rad): the zero-momentum
    base twist (``base_link`` axes: v0 m/s, w0 rad/s) per joint rate, as
    :func:`procan_ros.rmrc.base_rate_map` gives it at each configuration, to the bit, in one
    batched solve. The base's pose does not enter: a free-flyer's joint-space inertia depends on
    the joints only (Pinocchio's CRBA works in local frames; checked to the bit)."""
    rows = np.asarray(joints, dtype=float).reshape(-1, N_JOINTS)
    if not np.isfinite(rows).all():
        raise ModelError("joints contain NaN or inf")
    q = configuration()
    h_b = np.empty((len(rows), BASE, BASE))
    h_bm = np.empty((len(rows), BASE, N_JOINTS))
    for k, row in enumerate(rows):
        q[-N_JOINTS:] = row
        upper = pin.crba(model, data, q)
        h_b[k] = upper[:BASE, :BASE]
        h_bm[k] = upper[:BASE, BASE:]
    lower = _lower_indices(BASE)
    h_b[:, lower[0], lower[1]] = h_b[:, lower[1], lower[0]]   # CRBA fills the upper triangle
    return -np.linalg.solve(h_b, h_bm)


def momentum_blocks(model: pin.Model, data: pin.Data, q) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(H_b 6×6, H_bm 6×n, H_m n×n): base, coupling and arm blocks of the mass matrix."""
    m = mass_matrix(model, data, q)
    return m[:BASE, :BASE], m[:BASE, BASE:], m[BASE:, BASE:]


def jacobian_blocks(model: pin.Model, data: pin.Data, q, frame: str = "tcp",
                    reference=LOCAL_WORLD_ALIGNED) -> Tuple[np.ndarray, np.ndarray]:
    """(J_b 6×6, J_m 6×n): the frame Jacobian split into base-twist and joint-rate columns.

    J_m alone is the fixed-base Jacobian (the base held still).
    """
    fid = frame_id(model, frame)
    pin.computeJointJacobians(model, data, check_q(model, q))
    jac = pin.getFrameJacobian(model, data, fid, reference)
    return jac[:, :BASE], jac[:, BASE:]


def generalized_jacobian(model: pin.Model, data: pin.Data, q, frame: str = "tcp",
                         reference=LOCAL_WORLD_ALIGNED) -> np.ndarray:
    """J* (6×n): twist of ``frame`` per joint rate with the base free and zero momentum."""
    q = check_q(model, q)
    h_b, h_bm = base_blocks(model, data, q)
    pin.computeJointJacobians(model, data, q)
    jac = pin.getFrameJacobian(model, data, frame_id(model, frame), reference)
    return jac[:, BASE:] - jac[:, :BASE] @ small_solve(h_b, h_bm)


def free_flying_inertia(model: pin.Model, data: pin.Data, q) -> np.ndarray:
    """H* = H_m − H_bmᵀ H_b⁻¹ H_bm (n×n): joint-space inertia of the arm with the base free."""
    h_b, h_bm, h_m = momentum_blocks(model, data, q)
    return h_m - h_bm.T @ small_solve(h_b, h_bm)


def momentum_in_base(model: pin.Model, q, momentum_world) -> np.ndarray:
    """Express a spatial momentum [P; L] given in ``world`` (L about the world origin) in
    ``base_link`` axes about the base origin, as the first rows of M v are."""
    q = check_q(model, q)
    h = pin.Force(_finite("momentum_world", momentum_world, 6))
    world_to_base = pin.XYZQUATToSE3(q[:7])
    return world_to_base.actInv(h).vector


def base_twist(model: pin.Model, data: pin.Data, q, joint_rates,
               momentum_world=None) -> np.ndarray:
    """Base twist V_b = H_b⁻¹(L0 − H_bm θ̇) in ``base_link`` axes (v0 m/s, w0 rad/s).

    ``momentum_world``: the system's conserved spatial momentum [P; L] in ``world`` (L about
    the world origin); ``None`` for a system that started at rest.
    """
    rates = joint_vector("joint_rates", joint_rates)
    h_b, h_bm, _ = momentum_blocks(model, data, q)
    rhs = -h_bm @ rates
    if momentum_world is not None:
        rhs = rhs + momentum_in_base(model, q, momentum_world)
    return small_solve(h_b, rhs)


def base_twist_world(model: pin.Model, q, twist_local) -> np.ndarray:
    """Rotate a base twist from ``base_link`` axes to ``world`` axes (same base origin)."""
    rot = pin.XYZQUATToSE3(check_q(model, q)[:7]).rotation
    t = np.asarray(twist_local, dtype=float)
    return np.concatenate([rot @ t[:3], rot @ t[3:]])


def system_momentum(model: pin.Model, data: pin.Data, q, v) -> np.ndarray:
    """Spatial momentum [P; L] of the whole system in ``world`` (L about the world origin)."""
    q = check_q(model, q)
    v = _finite("v", v, model.nv)
    h_local = mass_matrix(model, data, q)[:BASE] @ v
    world_to_base = pin.XYZQUATToSE3(q[:7])
    return world_to_base.act(pin.Force(h_local)).vector


def center_of_mass(model: pin.Model, data: pin.Data, q) -> np.ndarray:
    """System centre of mass in ``world`` (m)."""
    return pin.centerOfMass(model, data, check_q(model, q)).copy()


def total_mass(model: pin.Model) -> float:
    return float(sum(inertia.mass for inertia in model.inertias))
