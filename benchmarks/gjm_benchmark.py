#!/usr/bin/env python3
"""Benchmark the Generalized Jacobian J* (Pinocchio) against a plain-numpy implementation.

The numpy reference reads the same URDF text with ElementTree and computes, with no Pinocchio
call, the link poses (joint origins × rotations about z), each body's COM Jacobian w.r.t. the
free-flyer velocity [v0, w0 in base axes, θ̇], the mass matrix M = Σ Jvᵀ m Jv + Jwᵀ I Jw, and
J* = J_m − J_b H_b⁻¹ H_bm for the TCP (world-aligned). It also agrees-checks Pinocchio.

Usage: .venv/bin/python benchmarks/gjm_benchmark.py [--calls N] [--base light|heavy|KG]
Prints median time per call over N calls (default 10000) for each, and the max difference.
"""
from __future__ import annotations

import argparse
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from procan_ros import dynamics as dyn  # noqa: E402
from procan_ros.robot_config import load_robot_config  # noqa: E402


def _rpy(r, p, y):
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


def _skew(v):
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


class NumpyGJM:
    """J* of a free-floating serial chain parsed from URDF text (revolute + fixed joints)."""

    def __init__(self, urdf_text: str, frame: str = "tcp"):
        root = ET.fromstring(urdf_text)
        self.inertial = {}
        for link in root.findall("link"):
            el = link.find("inertial")
            xyz = np.array([float(x) for x in el.find("origin").get("xyz").split()])
            i = el.find("inertia")
            inertia = np.diag([float(i.get(k)) for k in ("ixx", "iyy", "izz")])
            self.inertial[link.get("name")] = (float(el.find("mass").get("value")), xyz, inertia)
        self.joints = []  # (child, parent, origin R, origin p, revolute index or None)
        n_rev = 0
        for j in root.findall("joint"):
            o = j.find("origin")
            rot = _rpy(*[float(x) for x in o.get("rpy").split()])
            pos = np.array([float(x) for x in o.get("xyz").split()])
            rev = None
            if j.get("type") == "revolute":
                rev, n_rev = n_rev, n_rev + 1
            self.joints.append((j.find("child").get("link"), j.find("parent").get("link"),
                                rot, pos, rev))
        self.n = n_rev
        self.frame = frame

    def __call__(self, q: np.ndarray) -> np.ndarray:
        """q = [base pos (3), quat xyzw (4), joints (n)] -> J* (6×n) of ``frame``, world axes."""
        x, y, z, w = q[3:7]
        r0 = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                       [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                       [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
        p0 = q[:3]
        nv = 6 + self.n
        # pose and the revolute ancestors' (axis, origin) for each link
        pose = {"base_link": (r0, p0, [])}
        for child, parent, ro, po, rev in self.joints:
            rp, pp, anc = pose[parent]
            r = rp @ ro
            p = pp + rp @ po
            if rev is not None:
                c, s = np.cos(q[7 + rev]), np.sin(q[7 + rev])
                r = r @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
                anc = anc + [(rev, r[:, 2].copy(), p.copy())]
            pose[child] = (r, p, anc)

        def point_jacobian(link, point):
            jv, jw = np.zeros((3, nv)), np.zeros((3, nv))
            jv[:, :3] = r0
            jv[:, 3:6] = -_skew(point - p0) @ r0
            jw[:, 3:6] = r0
            for rev, axis, origin in pose[link][2]:
                jv[:, 6 + rev] = np.cross(axis, point - origin)
                jw[:, 6 + rev] = axis
            return jv, jw

        m = np.zeros((nv, nv))
        for link, (mass, com, inertia) in self.inertial.items():
            r, p, _ = pose[link]
            jv, jw = point_jacobian(link, p + r @ com)
            m += mass * jv.T @ jv + jw.T @ (r @ inertia @ r.T) @ jw
        r, p, _ = pose[self.frame]
        jv, jw = point_jacobian(self.frame, p)
        jac = np.vstack([jv, jw])
        return jac[:, 6:] - jac[:, :6] @ np.linalg.solve(m[:6, :6], m[:6, 6:])


def time_calls(fn, args_list, calls: int) -> np.ndarray:
    times = np.empty(calls)
    for k in range(calls):
        a = args_list[k % len(args_list)]
        t0 = time.perf_counter()
        fn(a)
        times[k] = time.perf_counter() - t0
    return times


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=10000)
    parser.add_argument("--base", default="heavy", help="base preset or mass in kg")
    args = parser.parse_args(argv)
    cfg = load_robot_config()
    mass = cfg.base_mass(args.base) if not args.base.replace(".", "").isdigit() else float(args.base)
    model = dyn.build_model(mass)
    data = model.createData()
    reference = NumpyGJM(dyn.robot_urdf_text(mass))
    rng = np.random.default_rng(0)
    qs = []
    for _ in range(200):
        quat = rng.normal(size=4)
        qs.append(dyn.configuration(rng.uniform(-0.3, 0.3, 3), quat, rng.uniform(-np.pi, np.pi, 6)))

    diff = max(np.abs(dyn.generalized_jacobian(model, data, q) - reference(q)).max() for q in qs)
    t_pin = time_calls(lambda q: dyn.generalized_jacobian(model, data, q), qs, args.calls)
    t_np = time_calls(reference, qs, max(1000, args.calls // 10))
    print(f"GJM (J*, TCP, LOCAL_WORLD_ALIGNED), base {mass:g} kg, median over calls")
    print(f"{'implementation':<34} {'calls':>7} {'median us':>10} {'p95 us':>9}")
    for name, t in (("pinocchio (procan_ros.dynamics)", t_pin), ("plain numpy reference", t_np)):
        print(f"{name:<34} {len(t):>7} {np.median(t) * 1e6:>10.1f} {np.percentile(t, 95) * 1e6:>9.1f}")
    print(f"speed-up: {np.median(t_np) / np.median(t_pin):.1f}x; "
          f"max |J*_pin - J*_numpy| over {len(qs)} configurations: {diff:.2e}")
    goal = 50e-6
    print(f"goal <= 50 us per GJM: {'met' if np.median(t_pin) <= goal else 'NOT met'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
