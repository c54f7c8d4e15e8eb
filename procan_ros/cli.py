"""The ``procan`` command line: what a user runs.

  procan run [--scenario NAME_OR_YAML] [--out DIR]   spawn the graph, run to the end, record, summarize
  procan replay BAG [--rate R] [--topics ..]          play a bag onto its topics (the player node)
  procan report BAG_OR_RUN_DIR                        summary of a recorded run
  procan experiments [exp ...] [--set N.P=V]         the study's scenarios, our figures beside the study's
  procan scenarios                                    list the shipped scenarios
  procan validate                                     the dynamics model checked against PyBullet
  procan urdf                                         regenerate urdf/* from config/robot.yaml
  procan detector-data / train-detector / eval-detector   the CubeSat detector's data, training, figures
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np


def _cmd_urdf(args) -> int:
    from procan_ros.robot_config import load_robot_config
    from procan_ros.urdf_builder import (CUBESAT_MESH, build_cubesat_urdf, build_robot_urdf,
                                         build_unit_cube_obj)

    cfg = load_robot_config(args.config)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "procan.urdf").write_text(build_robot_urdf(cfg))
    (out / "cubesat_1u.urdf").write_text(build_cubesat_urdf(cfg))
    (out / CUBESAT_MESH).write_text(build_unit_cube_obj())
    print(f"wrote {out / 'procan.urdf'} and {out / 'cubesat_1u.urdf'}")
    return 0


def _cmd_validate(args) -> int:
    from procan_ros import dynamics_validation

    return dynamics_validation.main(quick=args.quick)


def _cmd_scenarios(args) -> int:
    from procan_ros.scenario import list_scenarios, load_scenario

    for name in list_scenarios():
        sc = load_scenario(name)
        print(f"{name:<8} target {np.round(sc.target_position, 3).tolist()} m, base {sc.base_mass_label}, "
              f"study: {sc.study.get('outcome', '?')}")
    return 0


def parse_overrides(items) -> dict:
    """['world.camera.rate_hz=5', ...] -> {'world': {'camera.rate_hz': 5}} (values parsed as YAML)."""
    import yaml

    out: dict = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        node, dot, param = key.partition(".")
        if not sep or not dot or not param:
            raise ValueError(f"--set expects NODE.PARAM=VALUE, got {item!r}")
        out.setdefault(node, {})[param] = yaml.safe_load(value)
    return out


def _print_summary(summary: dict) -> None:
    keys = ("scenario", "captured", "time_to_capture_s", "final_tcp_error_m", "base_displacement_max_m",
            "base_attitude_max_rad", "joint_torque_max_nm", "joint_speed_max_rad_s", "energy_mah",
            "energy_j", "collisions", "self_overlap_m", "sim_time_s", "wall_time_s", "final_phase", "error")
    for k in keys:
        if k in summary:
            v = summary[k]
            if isinstance(v, float):
                v = round(v, 4)
            elif isinstance(v, dict):
                v = {kk: round(vv, 4) if isinstance(vv, float) else vv for kk, vv in v.items()}
            print(f"  {k:<24} {v}")


def _cmd_run(args) -> int:
    from procan_ros.graph_runner import GraphRunner, RunError, RunOptions
    from procan_ros.scenario import load_scenario

    scenario = load_scenario(args.scenario)  # errors before any node starts
    opts = RunOptions(commander=args.commander, lockstep=args.lockstep, real_time_factor=args.rtf,
                      time_limit_s=args.time_limit, image_max_rate_hz=args.image_rate,
                      overrides=parse_overrides(args.set))
    runner = GraphRunner(scenario, Path(args.out) if args.out else None, opts)
    print(f"procan run: scenario {scenario.name} -> {runner.run_dir}")
    try:
        summary = runner.run()
    except RunError as exc:
        print(f"procan run: error: {exc}", file=sys.stderr)
        print(f"(run directory kept: {runner.run_dir})", file=sys.stderr)
        return 1
    print(f"procan run: done ({runner.run_dir / 'summary.json'})")
    _print_summary(summary)
    return 0


def _cmd_experiments(args) -> int:
    from procan_ros.experiments import STUDY_SCENARIOS, markdown_table, run_experiments

    names = args.scenarios or list(STUDY_SCENARIOS)
    rows = run_experiments(names, Path(args.out) if args.out else None, lockstep=args.lockstep,
                           preset=args.preset, time_limit=args.time_limit, image_rate=args.image_rate,
                           overrides=parse_overrides(args.set))
    print(markdown_table(rows))
    return 0


def _cmd_report(args) -> int:
    import json

    from procan_ros.run_summary import summarize
    from procan_ros.scenario import load_scenario

    path = Path(args.path)
    bag = path / "bag" if (path / "bag").is_dir() else path
    scenario = None
    saved = path / "summary.json"
    if args.scenario:
        scenario = load_scenario(args.scenario)
    elif saved.is_file():
        info = json.loads(saved.read_text())
        ref = info.get("scenario_path") or info.get("scenario")
        try:
            scenario = load_scenario(ref) if ref else None
        except ValueError as exc:
            print(f"procan report: scenario {ref!r} not available ({exc}); no TCP error", file=sys.stderr)
    _print_summary(summarize(bag, scenario))
    if args.plots:
        from procan_ros.run_plots import write_plots

        out = Path(args.plots)
        out.mkdir(parents=True, exist_ok=True)
        for f in write_plots(bag, out, scenario):
            print(f"  plot: {f}")
    return 0


def _cmd_replay(args) -> int:
    import subprocess

    from procan_ros import ros_env

    ros_args = ["--ros-args", "-p", f"bag:={args.bag}", "-p", f"rate:={args.rate}",
                "-p", f"start_offset_s:={args.start}", "-p", f"loop:={str(args.loop).lower()}",
                "-p", f"publish_clock:={str(args.clock).lower()}"]
    if args.topics:
        ros_args += ["-p", "topics:=[" + ",".join(args.topics) + "]"]
    if "ROS_DOMAIN_ID" not in os.environ:
        print("procan replay: ROS_DOMAIN_ID is not set: using 0 on localhost", file=sys.stderr)
    env = ros_env.isolated_environment(int(os.environ.get("ROS_DOMAIN_ID", "0")))
    return subprocess.call([sys.executable, "-m", "procan_ros.nodes.player", *ros_args], env=env)


def _cmd_detector_data(args) -> int:
    from procan_ros.detection import dataset as ds

    splits = ds.SPLITS if args.split == "all" else (args.split,)
    size = None if args.full_size else tuple(int(x) for x in args.size.lower().split("x"))
    for split in splits:
        n = args.n if args.n is not None else {"train": 8000, "test": 600, "shifted": 600}[split]
        seed = args.seed if args.seed is not None else ds.DEFAULT_SEEDS[split]
        out = Path(args.out) / split
        print(f"procan detector-data: {n} {split} images (seed {seed}) -> {out}")
        meta = ds.write_set(out, split, seed, n, size, workers=args.workers,
                            log=lambda s: print(s, flush=True))
        print(f"  done in {meta['seconds']:.0f} s")
    return 0


def _cmd_train_detector(args) -> int:
    from procan_ros.detection.train import train

    command = "procan " + " ".join(sys.argv[1:]) if sys.argv and "train-detector" in sys.argv else "procan train-detector"
    train(args.data, args.out, epochs=args.epochs, batch=args.batch, lr=args.lr, seed=args.seed,
          val=args.val, threads=args.threads, limit=args.limit, command=command,
          refine_epochs=args.refine_epochs, backbone=args.backbone, log=lambda s: print(s, flush=True))
    return 0


def _cmd_eval_detector(args) -> int:
    import json

    from procan_ros.detection.evaluate import evaluate
    from procan_ros.detection.weights import WeightsError

    try:
        results = evaluate(args.weights, args.splits, args.n, args.data, args.score_threshold, args.threads,
                           args.tta_views)
    except WeightsError as exc:
        print(f"procan eval-detector: error: {exc}", file=sys.stderr)
        return 2
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2))
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="procan", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("run", help="run a capture scenario with the whole graph")
    p.add_argument("--scenario", default="exp2_1", help="scenario name or YAML path (default exp2_1)")
    p.add_argument("--out", default=None, help="run directory (default runs/<scenario>-<time>)")
    p.add_argument("--commander", default="controller",
                   help="node sending /controller/commands: controller (default; with detector and "
                        "range_fusion) or scripted_motion (a joint sweep, no perception)")
    p.add_argument("--lockstep", action=argparse.BooleanOptionalAction, default=True,
                   help="lock-step world (default): each period waits for its command and its perception; "
                        "--no-lockstep runs against the clock (real-time factor --rtf)")
    p.add_argument("--rtf", type=float, default=None, help="real-time factor (0: as fast as possible)")
    p.add_argument("--time-limit", type=float, default=None, help="sim-time limit (s), default the scenario's")
    p.add_argument("--image-rate", type=float, default=0.0, help="record images at most at this rate (Hz)")
    p.add_argument("--set", action="append", metavar="NODE.PARAM=VALUE", help="parameter override")
    p.set_defaults(func=_cmd_run)
    p = sub.add_parser("experiments", help="run the study's scenarios and write our figures beside the study's")
    p.add_argument("scenarios", nargs="*", help="scenario names (default: all of the study's)")
    p.add_argument("--out", default=None, help="output directory (default runs/experiments-<time>)")
    p.add_argument("--preset", default="default", help="controller preset (default, study)")
    p.add_argument("--lockstep", action=argparse.BooleanOptionalAction, default=True)
    p.add_argument("--time-limit", type=float, default=None, help="sim-time limit per scenario (s)")
    p.add_argument("--image-rate", type=float, default=1.0, help="record images at most at this rate (Hz)")
    p.add_argument("--set", action="append", metavar="NODE.PARAM=VALUE",
                   help="parameter override for every scenario (as procan run --set)")
    p.set_defaults(func=_cmd_experiments)
    p = sub.add_parser("replay", help="play a bag onto its topics")
    p.add_argument("bag")
    p.add_argument("--rate", type=float, default=1.0)
    p.add_argument("--start", type=float, default=0.0, help="start offset (s)")
    p.add_argument("--topics", nargs="*", default=None)
    p.add_argument("--loop", action="store_true")
    p.add_argument("--clock", action="store_true", help="publish /clock from the bag")
    p.set_defaults(func=_cmd_replay)
    p = sub.add_parser("report", help="summary of a recorded run")
    p.add_argument("path", help="run directory or bag directory")
    p.add_argument("--scenario", default=None, help="scenario of a bare bag (for the TCP error)")
    p.add_argument("--plots", default=None, metavar="DIR", help="also write the plots into DIR")
    p.set_defaults(func=_cmd_report)
    p = sub.add_parser("validate", help="check the dynamics model against PyBullet")
    p.add_argument("--quick", action="store_true", help="fewer samples (for smoke tests)")
    p.set_defaults(func=_cmd_validate)
    p = sub.add_parser("urdf", help="regenerate the URDFs from config/robot.yaml")
    p.add_argument("--config", default=None, help="robot YAML (default: config/robot.yaml)")
    p.add_argument("--out", default="urdf", help="output directory (default: urdf)")
    p.set_defaults(func=_cmd_urdf)
    p = sub.add_parser("scenarios", help="list the shipped scenarios")
    p.set_defaults(func=_cmd_scenarios)
    p = sub.add_parser("detector-data", help="render the detector's synthetic YOLO sets")
    p.add_argument("--split", default="all", choices=["all", "train", "test", "shifted"])
    p.add_argument("--n", type=int, default=None, help="images per split (default 8000 train, 600 test/shifted)")
    p.add_argument("--seed", type=int, default=None, help="seed (default train 1, test 2, shifted 3)")
    p.add_argument("--out", default=".data/detector", help="root directory (one sub-directory per split)")
    p.add_argument("--size", default="320x192", help="stored image size WxH (default the network input)")
    p.add_argument("--full-size", action="store_true", help="store the 853x480 renders instead")
    p.add_argument("--workers", type=int, default=2, help="rendering processes")
    p.set_defaults(func=_cmd_detector_data)
    p = sub.add_parser("train-detector", help="train the CubeSat detector from scratch (CPU)")
    p.add_argument("--data", default=".data/detector/train", help="YOLO directory from detector-data")
    p.add_argument("--out", default="models/cubesat_detector_v2.pt", help="weights file to write")
    p.add_argument("--epochs", type=int, default=None)
    p.add_argument("--batch", type=int, default=None)
    p.add_argument("--lr", type=float, default=None)
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--val", type=int, default=None, help="last N images held out for monitoring")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads (default 1)")
    p.add_argument("--limit", type=int, default=None, help="use only the first N images")
    p.add_argument("--refine-epochs", type=int, default=None,
                   help="stage 2 (edge refiner) epochs (default 12; 0 = one-stage network only)")
    p.add_argument("--backbone", default=None,
                   help="take stage 1 from this weights file (v1 or v2) and train stage 2 only")
    p.set_defaults(func=_cmd_train_detector)
    p = sub.add_parser("eval-detector", help="mAP, recall and box errors of the detector weights")
    p.add_argument("--weights", default=None, help="weights file (default the shipped models/cubesat_detector_v2.pt)")
    p.add_argument("--splits", nargs="+", default=["test", "shifted"], choices=["train", "test", "shifted"])
    p.add_argument("--n", type=int, default=600, help="images per split")
    p.add_argument("--data", default=None, help="root of detector-data sets (default: render on the fly)")
    p.add_argument("--score-threshold", type=float, default=None, help="operating threshold (default the detector's 0.3)")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--tta-views", type=int, default=1, choices=[1, 2, 4],
                   help="test-time mirrored views averaged (the node's tta_views; default 1)")
    p.add_argument("--json", default=None, help="also write the figures to this JSON file")
    p.set_defaults(func=_cmd_eval_detector)
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, FileNotFoundError) as exc:  # ConfigError, ModelError: say it plainly
        print(f"procan {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
