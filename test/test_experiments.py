"""The experiments table: our figures beside the study's."""
from procan_ros.experiments import markdown_table, row_from_summary
from procan_ros.scenario import load_scenario


def test_table_puts_our_figures_beside_the_study():
    summary = {"captured": True, "time_to_capture_s": 11.4, "final_phase": "DONE",
               "joint_torque_max_nm": {"j1": 0.2, "j2": -3.2, "j3": 0.1},
               "base_attitude_max_rad": {"alpha": 0.05, "beta": 0.36, "gamma": 0.07},
               "base_attitude_max_until_capture_rad": {"alpha": 0.01, "beta": 0.22, "gamma": 0.02},
               "base_displacement_max_m": 0.0032, "base_displacement_max_axis_m": {"x": 0.001, "y": 0.0, "z": 0.003},
               "energy_mah": 2.5, "energy_j": 66.0, "reach_margin_m": 0.179, "self_overlap_m": 0.0123,
               "joint_speed_max_100ms_rad_s": {"j1": 0.2, "j2": 0.5, "j3": 0.7, "j4": 0.1, "j5": 1.0, "j6": 0.0},
               "collisions": 2}
    study = load_scenario("exp2_1").study
    row = row_from_summary("exp2_1", summary, study)
    assert row["torque_joint"] == "j2" and row["torque_max_nm"] == -3.2
    assert row["attitude_axis"] == "beta" and row["base_displacement_axis"] == "z"
    table = markdown_table([row])
    ours, theirs = table.strip().splitlines()[2:4]
    assert "| exp2_1 | ours | captured | 11.4 |" in ours and "0.360 β | 0.220 β |" in ours
    # j3's 0.7 rad/s is 0.910 of its ω (0.769), above j2's 0.5 / 0.581 = 0.861; 2 contacts
    assert "+0.179 | 0.910 j3 | 2 | 1.2 |" in ours
    assert theirs.count("|") == ours.count("|")
    assert "| study | captured, CubeSat at the TCP | 43.3 |" in theirs and "0.535 β" in theirs and "234 mAh" in theirs


def test_a_failed_run_says_why():
    row = row_from_summary("exp4", {"captured": False, "final_phase": "ABORT", "final_reason": "no feasible approach"},
                           load_scenario("exp4").study)
    assert row["outcome"] == "not captured (ABORT): no feasible approach"
    assert "—" in markdown_table([row])


def test_the_table_names_the_parameters_its_runs_were_made_with(tmp_path, monkeypatch):
    import json

    from procan_ros import experiments

    seen = []

    class StubRunner:                      # no graph: what run_experiments hands the runner
        def __init__(self, scenario, run_dir, opts):
            seen.append(opts)

        def run(self):
            return {"captured": True, "time_to_capture_s": 6.3, "final_phase": "DONE"}

    monkeypatch.setattr(experiments, "GraphRunner", StubRunner)
    rows = experiments.run_experiments(["exp2_1", "exp3"], tmp_path, time_limit=60.0,
                                       overrides={"world": {"seed": 3}})
    assert [o.overrides for o in seen] == [{"world": {"seed": 3}, "controller": {"preset": "default"}}] * 2
    table = (tmp_path / "experiments.md").read_text()
    assert table.startswith("Runs: lock-step, time limit 60 s, images recorded at ≤ 1 Hz; "
                            "parameters: controller.preset=default, world.seed=3\n\n| exp |")
    saved = json.loads((tmp_path / "experiments.json").read_text())
    assert [r["settings"]["parameters"]["world"] for r in saved] == [{"seed": 3}] * 2
    assert saved[0]["settings"]["time_limit_s"] == 60.0 and saved[0]["settings"]["lockstep"] is True
    # rows of different runs put side by side: the table does not claim one setting for them
    rows[1]["settings"] = dict(rows[1]["settings"], time_limit_s=None)
    assert experiments.markdown_table(rows).startswith("Runs: the rows' settings differ")


def test_a_run_summary_gives_the_means_the_study_gives_beside_its_maxima():
    from procan_ros.resources import share_dir
    from procan_ros.run_summary import summarize

    # the sample run ends before a capture (4.6 s, SERVO): its means are over the whole run
    s = summarize(share_dir() / "bags" / "sample_exp2_1" / "bag", load_scenario("exp2_1"))
    assert not s["captured"]
    for mean, peak in (("joint_torque_mean_nm", "joint_torque_max_nm"),
                       ("base_displacement_mean_axis_m", "base_displacement_max_axis_m"),
                       ("base_attitude_mean_rad", "base_attitude_max_rad")):
        assert s[mean].keys() == s[peak].keys()
        assert all(0.0 < s[mean][k] < s[peak][k] for k in s[mean]), (mean, s[mean], s[peak])
    # the arm's rise pitches the base: β is the most varying axis, as in the study's exp2_1
    row = row_from_summary("exp2_1", s, load_scenario("exp2_1").study)
    assert row["attitude_mean_axis"] == "beta" and row["torque_mean_joint"] in ("j2", "j3")
    ours, theirs = markdown_table([row]).strip().splitlines()[2:4]
    assert f"· mean {row['attitude_mean_rad']:.3f} β |" in ours
    assert "0.083 j2 · mean 0.005 j2 |" in theirs and "0.535 β · mean 0.161 β |" in theirs


def test_the_study_row_shows_a_larger_attitude_its_text_gives():
    # exp3: the study's table gives 0.308 rad γ, its text a β variation of 0.525 rad (§5.3)
    study = load_scenario("exp3").study
    row = row_from_summary("exp3", {"captured": True, "time_to_capture_s": 9.1, "final_phase": "DONE"}, study)
    theirs = markdown_table([row]).strip().splitlines()[3]
    assert "0.308 γ · mean 0.303 γ; text: 0.525 β |" in theirs
    assert "text:" not in markdown_table([row_from_summary("exp2_1", {}, load_scenario("exp2_1").study)])
