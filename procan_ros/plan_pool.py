"""Worker processes for the APPROACH plan (ROS-free).

A plan (:meth:`procan_ros.motion_planner.MotionPlanner.make_plan`) tries some fifty approach
directions; each one's IK and free-floating path predictions
(:meth:`~procan_ros.motion_planner.MotionPlanner.plan_direction`) depend on nothing the
others compute. Python runs one thread at a time, so a planner thread uses one core however many
there are: here each direction is planned in a worker process instead (``approach.plan_workers``
of them), and the results are taken back in the directions' order, so the plan is the one a
single process finds, to the bit (``test/test_plan_pool.py``).

The workers are started with ``spawn`` (a fresh interpreter: nothing of the parent's threads,
DDS participants or locks is inherited; nor its main script), once per process and worker count
(:func:`shared_pool`), and each builds the planner it plans with once, from the pickled robot
description, configuration and base mass (:func:`_plan_direction`).
"""
from __future__ import annotations

import dataclasses
import multiprocessing
import os
import pickle
import signal
import sys
import threading
import types
from concurrent.futures import Future, ProcessPoolExecutor, TimeoutError as FutureTimeout
from concurrent.futures.process import BrokenProcessPool
from typing import Dict, List, Optional, Sequence

_planners: Dict[bytes, object] = {}   # in a worker: the planner of each setup it was sent


def _plan_direction(setup: bytes, target_axes, unit, target_world, q0, joints, limit, seeds):
    """In a worker: :meth:`MotionPlanner.plan_direction` on the planner of ``setup`` (pickled
    (robot, config, base mass kg): :func:`setup_bytes`), built on its first use here."""
    planner = _planners.get(setup)
    if planner is None:
        from procan_ros.motion_planner import MotionPlanner
        robot, config, base_mass = pickle.loads(setup)
        if len(_planners) >= 4:        # a test session plans for many set-ups
            _planners.clear()
        # (planning here, in this process: a worker starts no workers)
        config = dataclasses.replace(config, approach=dataclasses.replace(config.approach, plan_workers=0))
        planner = _planners[setup] = MotionPlanner(robot, config, base_mass)
    planner.target_axes = target_axes
    return planner.plan_direction(unit, target_world, q0, joints, limit, seeds)


def _started() -> bool:
    return True


def _worker_start() -> None:
    """In a worker (the pool's initializer): exit when the process that started it is gone,
    however it ended (a node killed after its SIGINT hung leaves no worker behind); leave a
    terminal's Ctrl-C to the parent (which stops the pool); yield the cores to the control cycle
    and the simulation (nice +5)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        os.nice(5)
    except OSError:  # pragma: no cover - not allowed here: plan at the same priority
        pass
    parent = multiprocessing.parent_process()
    if parent is not None:
        threading.Thread(target=lambda: (parent.join(), os._exit(0)), daemon=True).start()


class PlanPool:
    """``workers`` spawned processes planning approach directions (:meth:`map`)."""

    def __init__(self, workers: int):
        self.workers = int(workers)
        self.executor = ProcessPoolExecutor(max_workers=self.workers,
                                            mp_context=multiprocessing.get_context("spawn"),
                                            initializer=_worker_start)
        self.broken = False
        # start them all now (each imports numpy and Pinocchio, ~1-2 s), not in the first plan;
        # with the main module hidden: a spawned worker runs the parent's main script again
        # unless it is guarded by `if __name__ == "__main__"` (a plain script that plans would
        # start workers from its workers), and the workers need nothing of it
        main = sys.modules.get("__main__")
        sys.modules["__main__"] = types.ModuleType("__main__")
        try:
            for _ in range(self.workers):
                self.executor.submit(_started)
        finally:
            sys.modules["__main__"] = main

    def map(self, setup: bytes, target_axes, units: Sequence, target_world, q0, joints, limit,
            seeds, cancel: threading.Event) -> Optional[List]:
        """:meth:`MotionPlanner.plan_direction` of each of ``units``, in their order; None
        when ``cancel`` is set meanwhile (the units not started are dropped)."""
        futures: List[Future] = []
        results = []
        try:
            for unit in units:
                futures.append(self.executor.submit(_plan_direction, setup, target_axes, unit,
                                                    target_world, q0, joints, limit, seeds))
            for future in futures:
                while True:
                    if cancel.is_set():
                        return None
                    try:
                        results.append(future.result(timeout=0.1))
                        break
                    except FutureTimeout:
                        continue
        except BrokenProcessPool:   # a worker died: the next plan gets a new pool
            self.broken = True
            raise
        finally:     # cancelled, interrupted or failed: the directions not started are dropped
            for f in futures:
                f.cancel()
        return results


_pools: Dict[int, PlanPool] = {}
_pools_lock = threading.Lock()


def shared_pool(workers: int) -> PlanPool:
    """This process's pool of ``workers`` processes (started on the first call; a broken one,
    a worker having died, is replaced)."""
    with _pools_lock:
        pool = _pools.get(workers)
        if pool is None or pool.broken:
            pool = _pools[workers] = PlanPool(workers)
        return pool


def setup_bytes(robot, config, base_mass: float) -> bytes:
    """What a worker builds its planner from (the key of its cache)."""
    return pickle.dumps((robot, config, float(base_mass)))
