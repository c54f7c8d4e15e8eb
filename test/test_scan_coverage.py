"""The first SCAN sees a close target whole before the cage reaches it (test/scan_sweep.py: the
scan with no estimate and the cube's collisions off, replayed against the study's targets).
~15 s wall."""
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
    sweep before it comes no closer than 5 mm (1.4 cm measured; 2 mm with the 15 cm cage when the
    sweep's j4 went on to 0.0 instead of stopping at 0.1)."""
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
    """The sweep this replaced came within 1 cm of exp5's cube (2.8 s) and never saw it whole
    before (it hit it at 8.1 s)."""
    _, old = heavy_scans
    v = first_view(old, _target("exp5_1"))
    assert v.touched_at_s is not None and v.touched_at_s < 3.5, v
    assert v.time_s is None or v.time_s > v.touched_at_s + 5.0
