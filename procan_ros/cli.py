"""The ``procan`` command line: what a user runs.

Subcommands so far:
  procan validate      check the free-floating dynamics model against PyBullet (prints figures)
  procan urdf          regenerate urdf/*.urdf from config/robot.yaml
  procan scenarios     list the shipped scenarios
The graph runner (``procan run``), ``replay`` and ``report`` arrive with the world issue.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path


def _cmd_urdf(args) -> int:
    from procan_ros.robot_config import load_robot_config
    from procan_ros.urdf_builder import build_cubesat_urdf, build_robot_urdf

    cfg = load_robot_config(args.config)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "procan.urdf").write_text(build_robot_urdf(cfg))
    (out / "cubesat_1u.urdf").write_text(build_cubesat_urdf(cfg))
    print(f"wrote {out / 'procan.urdf'} and {out / 'cubesat_1u.urdf'}")
    return 0


def _cmd_validate(args) -> int:
    from procan_ros import dynamics_validation

    return dynamics_validation.main(quick=args.quick)


def _cmd_scenarios(args) -> int:
    from procan_ros.resources import config_path

    names = sorted(p.stem for p in config_path("scenarios").glob("*.yaml"))
    print("\n".join(names) if names else "(no scenarios shipped yet)")
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="procan", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("validate", help="check the dynamics model against PyBullet")
    p.add_argument("--quick", action="store_true", help="fewer samples (for smoke tests)")
    p.set_defaults(func=_cmd_validate)
    p = sub.add_parser("urdf", help="regenerate the URDFs from config/robot.yaml")
    p.add_argument("--config", default=None, help="robot YAML (default: config/robot.yaml)")
    p.add_argument("--out", default="urdf", help="output directory (default: urdf)")
    p.set_defaults(func=_cmd_urdf)
    p = sub.add_parser("scenarios", help="list the shipped scenarios")
    p.set_defaults(func=_cmd_scenarios)
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, FileNotFoundError) as exc:  # ConfigError, ModelError: say it plainly
        print(f"procan {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
