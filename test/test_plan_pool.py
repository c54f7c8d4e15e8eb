"""The APPROACH plan in worker processes (procan_ros/plan_pool.py): the same plan as in one
process, to the bit; cancellable; safe from a plain script; no worker outlives its parent.
(approach.plan_workers is validated in test_rmrc.py.)"""
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from procan_ros.capture_phases import CaptureController, ControlInput
from procan_ros.controller_config import load_controller_config
from procan_ros.reach_bound import ReachBound
from procan_ros.robot_config import load_robot_config

ROBOT = load_robot_config()
CFG = load_controller_config()
HEAVY = ROBOT.base_mass("heavy")
REACH = ReachBound(0.0, 0.668, np.zeros(6), np.zeros(6), HEAVY)
ROOT = Path(__file__).resolve().parent.parent
# exp2_1's find pose in the whole graph (benchmarks/plan_benchmark.py): t s, joints rad, base
# position m and quaternion (x y z w), the target fix m (world); the cheapest plan there
_T, _JOINTS, _BASE_P, _BASE_Q, _TARGET = (2.46, [0.0, 2.6, 2.6, 0.3048, -0.7187, 0.0],
                                          [-0.00108, 0.00024, -0.00186],
                                          [-0.0096, -0.00353, 0.01202, 0.99988], [0.2986, 0.0028, 0.3987])
EXP2_1_INPUT = ControlInput(_T, np.array(_JOINTS), np.zeros(6), np.array(_BASE_P),
                            np.array(_BASE_Q) / np.linalg.norm(_BASE_Q), None, False)
EXP2_1_TARGET = np.array(_TARGET)


needs_two_cores = pytest.mark.skipif((os.cpu_count() or 1) < 2,
                                     reason="plans in workers only with two cores or more")


def workers(n):
    return replace(CFG, approach=replace(CFG.approach, plan_workers=n))


def not_here(*_args, **_kwargs):
    raise AssertionError("planned in the test's process, not in the workers")


@needs_two_cores
def test_the_workers_plan_what_one_process_plans():
    here = CaptureController(ROBOT, workers(0), HEAVY, reach=REACH)
    pooled = CaptureController(ROBOT, workers(2), HEAVY, reach=REACH)
    a = here.make_plan(EXP2_1_TARGET, EXP2_1_INPUT)
    pooled.motion_planner.plan_direction = not_here        # (the workers' planners have their own)
    b = pooled.make_plan(EXP2_1_TARGET, EXP2_1_INPUT)
    assert a is not None and b is not None
    assert a.label == b.label
    assert a.score == b.score and a.predicted_rotation == b.predicted_rotation
    assert np.array_equal(a.pre_joints, b.pre_joints) and np.array_equal(a.capture_joints, b.capture_joints)
    assert all(np.array_equal(x, y) for x, y in zip(a.via, b.via)) and len(a.via) == len(b.via)
    assert a.advance_speed == b.advance_speed
    assert here.plan_rejections == pooled.plan_rejections and sum(here.plan_rejections.values()) > 0


@needs_two_cores
def test_a_plan_cancelled_meanwhile_returns_none_and_the_workers_plan_on():
    c = CaptureController(ROBOT, workers(2), HEAVY, reach=REACH)
    c.motion_planner.plan_direction = not_here
    timer = threading.Timer(0.3, c.motion_planner.cancel.set)   # a plan takes seconds
    timer.start()
    try:
        assert c.make_plan(EXP2_1_TARGET, EXP2_1_INPUT) is None
    finally:
        timer.cancel()
    c.motion_planner.cancel.clear()
    plan = c.make_plan(EXP2_1_TARGET, EXP2_1_INPUT)
    assert plan is not None and plan.label.startswith("[0, 0, 1]")


def test_a_script_without_a_main_guard_starts_workers(tmp_path):
    """Spawned workers do not run the parent's main script again (it would start workers of
    its own: multiprocessing's RuntimeError), and they exit with it."""
    script = tmp_path / "plans.py"
    script.write_text(textwrap.dedent(f"""
        import sys
        sys.path.insert(0, {str(ROOT)!r})
        from procan_ros import plan_pool
        pool = plan_pool.shared_pool(2)
        print("answer", pool.executor.submit(int, "7").result(timeout=60))
    """))
    out = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["answer", "7"]
    assert "RuntimeError" not in out.stderr


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except (FileNotFoundError, ProcessLookupError):
        return False


def test_the_workers_exit_when_their_parent_is_killed(tmp_path):
    script = tmp_path / "parent.py"
    script.write_text(textwrap.dedent(f"""
        import os, sys, time
        sys.path.insert(0, {str(ROOT)!r})
        from procan_ros import plan_pool
        pool = plan_pool.shared_pool(2)
        pool.executor.submit(int).result(timeout=60)
        print(*pool.executor._processes, flush=True)
        time.sleep(60)
    """))
    parent = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True)
    pids = []
    try:
        pids = [int(p) for p in parent.stdout.readline().split()]
        assert len(pids) == 2 and all(_alive(p) for p in pids)
        parent.kill()
        parent.wait(timeout=10)
        deadline = time.monotonic() + 10
        while any(_alive(p) for p in pids) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not any(_alive(p) for p in pids), "a worker outlived its killed parent"
    finally:
        parent.kill()
        for p in pids:
            if _alive(p):
                os.kill(p, signal.SIGKILL)
