"""What a camera and a laser see of a cube, for many orientation hypotheses at once (ROS-free).

Used by the range-fusion filter (:mod:`procan_ros.target_estimator`): each hypothesis is a
rotation of the cube (``rotations``: (N, 3, 3), cube frame → ``world``) and a centre ``c``
(m, ``world``; (3,) shared or (N, 3) one per hypothesis). Functions return the predicted
measurement per hypothesis and its Jacobian with respect to ``c``; with ``rotation_jacobian=True``
also the one with respect to a small rotation ``δθ`` (rad, about the ``world`` axes) of the
hypothesis, R → exp([δθ]×) R (the filter refines each sampled orientation with it).

Frames and units: camera poses are (position m, rotation matrix) of ``camera_optical`` in
``world`` (z forward, x right, y down); pixels (u right, v down) with the top-left pixel's centre at
(0, 0); the laser beam is the +x axis of the ``laser`` frame; ranges in m from the laser origin.
"""
from __future__ import annotations

import itertools
from typing import Tuple

import numpy as np

CORNER_SIGNS = np.array(list(itertools.product((-1.0, 1.0), repeat=3)))  # (8, 3)
MIN_DEPTH_M = 1e-3


def box_edges(centre: np.ndarray, rotations: np.ndarray, half_edge: float, cam_p: np.ndarray,
              cam_r: np.ndarray, fx: float, fy: float, cx: float, cy: float, rotation_jacobian: bool = False,
              extreme_across: bool = False) -> Tuple[np.ndarray, ...]:
    """The image box of the cube's silhouette per hypothesis.

    Returns ``edges`` (N, 4) = u_min, v_min, u_max, v_max (px), ``jacobian`` (N, 4, 3) of the
    edges w.r.t. the centre in ``world`` (px/m), and ``valid`` (N,) — False when a corner is not in
    front of the camera (the box is then undefined); with ``rotation_jacobian`` also (N, 4, 3) of
    the edges w.r.t. δθ (px/rad): a corner at offset r from the centre moves by δθ × r; with
    ``extreme_across`` last (N, 4) the other coordinate of the corner that makes each edge (v of
    the u_min and u_max corners, u of the v_min and v_max corners, px): where that corner lies
    outside the image, the edge of the silhouette clipped to the image is not this one.
    """
    centre = np.reshape(centre, (-1, 1, 3))  # one centre, or one per hypothesis
    offsets = np.einsum("nij,kj->nki", rotations, half_edge * CORNER_SIGNS)          # (N, 8, 3)
    corners = centre + offsets
    pc = (corners - cam_p) @ cam_r                                                   # camera frame
    z = pc[..., 2]
    valid = np.all(z > MIN_DEPTH_M, axis=1)
    z = np.maximum(z, MIN_DEPTH_M)
    u = fx * pc[..., 0] / z + cx
    v = fy * pc[..., 1] / z + cy
    zero = np.zeros_like(z)
    ju = np.stack([fx / z, zero, -fx * pc[..., 0] / z ** 2], axis=-1) @ cam_r.T   # (N, 8, 3)
    jv = np.stack([zero, fy / z, -fy * pc[..., 1] / z ** 2], axis=-1) @ cam_r.T
    rows = np.arange(len(rotations))
    i_umin, i_umax = np.argmin(u, axis=1), np.argmax(u, axis=1)
    i_vmin, i_vmax = np.argmin(v, axis=1), np.argmax(v, axis=1)
    edges = np.stack([u[rows, i_umin], v[rows, i_vmin], u[rows, i_umax], v[rows, i_vmax]], axis=1)
    jac = np.stack([ju[rows, i_umin], jv[rows, i_vmin], ju[rows, i_umax], jv[rows, i_vmax]], axis=1)
    out = (edges, jac, valid)
    if rotation_jacobian:
        r = np.stack([offsets[rows, i_umin], offsets[rows, i_vmin], offsets[rows, i_umax], offsets[rows, i_vmax]], axis=1)
        out += (np.cross(r, jac),)  # d(J·(δθ × r)) = δθ · (r × J)
    if extreme_across:
        out += (np.stack([v[rows, i_umin], u[rows, i_vmin], v[rows, i_umax], u[rows, i_vmax]], axis=1),)
    return out


def ray_hits(centre: np.ndarray, rotations: np.ndarray, half_edge: float, origin: np.ndarray,
             direction: np.ndarray, rotation_jacobian: bool = False) -> Tuple[np.ndarray, ...]:
    """Where a ray (``origin`` m, unit ``direction``, ``world``) enters the cube per hypothesis.

    Returns ``distance`` (N,) from the origin (m; +inf for a miss), ``jacobian`` (N, 3) of that
    distance w.r.t. the centre (dt/dc = n / (n·d) for the entry face's outward normal n; zero for
    a miss) and ``hit`` (N,) bool; with ``rotation_jacobian`` also (N, 3) w.r.t. δθ (m/rad): the
    entry face turns about the centre, dt/dδθ = ((p − c) × n) / (n·d) at the entry point p. Slab
    method in each hypothesis' cube frame.
    """
    rel = np.broadcast_to(origin - np.reshape(centre, (-1, 3)), (len(rotations), 3))
    o = np.einsum("nji,nj->ni", rotations, rel)       # Rᵀ (origin − c)
    d = np.einsum("nji,j->ni", rotations, direction)  # Rᵀ direction
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (-half_edge - o) / d
        t2 = (half_edge - o) / d
    lo = np.minimum(t1, t2)
    hi = np.maximum(t1, t2)
    parallel = np.abs(d) < 1e-12                       # inside the slab: no bound; outside: miss
    inside = np.abs(o) <= half_edge
    lo = np.where(parallel, np.where(inside, -np.inf, np.inf), lo)
    hi = np.where(parallel, np.where(inside, np.inf, -np.inf), hi)
    axis = np.argmax(lo, axis=1)
    rows = np.arange(len(rotations))
    near = lo[rows, axis]
    far = np.min(hi, axis=1)
    hit = (near <= far) & (near > 0.0)
    sign = -np.sign(d[rows, axis])                     # the face turned towards the ray
    normal = rotations[rows, :, axis] * sign[:, None]  # (N, 3) in world
    n_dot_d = normal @ direction
    with np.errstate(divide="ignore", invalid="ignore"):
        jac = np.nan_to_num(np.where(hit[:, None], normal / n_dot_d[:, None], 0.0))
    dist = np.where(hit, near, np.inf)
    if not rotation_jacobian:
        return dist, jac, hit
    entry = origin + np.where(hit, near, 0.0)[:, None] * direction - np.reshape(centre, (-1, 3))  # p − c
    return dist, jac, hit, np.where(hit[:, None], np.cross(entry, normal) / np.where(hit, n_dot_d, 1.0)[:, None], 0.0)
