"""The first SCAN sees a close target whole before the cage reaches it (test/scan_sweep.py: the
scan with no estimate and the cube's collisions off, replayed against the study's targets).
~15 s wall."""
import dataclasses
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from procan_ros.controller_config import load_controller_config  # noqa: E402
from procan_ros.robot_config import load_robot_config  # noqa: E402
from procan_ros.scenario import load_scenario  # noqa: E402
from scan_sweep import first_view, record_scan, with_scan  # noqa: E402


def _target(name):
    return load_scenario(name, load_robot_config()).target_position


@pytest.fixture(scope="module")
def heavy_scans():
    cfg = load_controller_config()
    old = with_scan(cfg, cfg.scan.rescan_joints, cfg.scan.rescan_waypoints)   # the wrist-only sweep
    return record_scan("exp5_1", 11.0), record_scan("exp5_1", 11.0, config=old)


def test_the_look_out_sees_exp5_whole_before_the_cage_reaches_it(heavy_scans):
    """exp5's cube (0.25 m from the stowed camera) is seen whole from the look-out fold; the front
    sweep before it comes no closer than 5 mm (1.0 cm measured, 1.4 at the scan's former gain 3/s;
    2 mm with the 15 cm cage when the sweep's j4 went on to 0.0 instead of stopping at 0.1)."""
    shipped, _ = heavy_scans
    v = first_view(shipped, _target("exp5_1"))
    assert v.time_s is not None and v.time_s < 10.0, v
    assert v.least_clearance_m > 0.005


def test_the_front_sweep_still_finds_exp2_1_first(heavy_scans):
    """exp2_1's cube is seen whole in the front sweep at the stowed fold (2.4 s), as before."""
    shipped, old = heavy_scans
    for record in (shipped, old):
        v = first_view(record, _target("exp2_1"))
        assert v.time_s is not None and v.time_s < 3.0, v
        assert v.least_clearance_m > 0.015


def test_the_wrist_only_sweep_reached_exp5_before_seeing_it(heavy_scans):
    """The sweep this replaced came within 1 cm of exp5's cube (2.8 s at the scan's former gain
    3/s, 2.5 s at 10) and saw it whole only seconds later (6.9 s at 10; it hit it at 8.1 s)."""
    _, old = heavy_scans
    v = first_view(old, _target("exp5_1"))
    assert v.touched_at_s is not None and v.touched_at_s < 3.5, v
    assert v.time_s is None or v.time_s > v.touched_at_s + 4.0


@pytest.fixture(scope="module")
def light_scans():
    cfg = load_controller_config()
    heavy_way = dataclasses.replace(cfg, scan=dataclasses.replace(cfg.scan, light_base_max_kg=0.0))
    return record_scan("exp1", 10.0), record_scan("exp1", 3.0, config=heavy_way)


def test_the_light_base_rises_first_and_sees_exp1_whole_before_the_cage_reaches_it(light_scans):
    """exp1's cube, 15 cm in front of the light base's face: the light base's scan
    (scan.light_waypoints) sees it whole from up there (the second view, ~8.8 s) and comes no
    closer than 1 cm on the way (1.5 cm predicted)."""
    shipped, _ = light_scans
    v = first_view(shipped, _target("exp1"))
    assert v.time_s is not None and v.time_s < 10.0, v
    assert v.least_clearance_m > 0.01, v
    assert v.touched_at_s is None


def test_the_front_sweep_on_the_light_base_reaches_exp1_before_seeing_it(light_scans):
    """The heavy base's scan (the front sweep at the stowed fold first) on the light base: its
    cage reaches exp1's cube at ~1.2 s without a whole view of it before."""
    _, front = light_scans
    v = first_view(front, _target("exp1"))
    assert v.time_s is None and v.touched_at_s is not None and v.touched_at_s < 1.5, v
