"""``procan experiments``: run the study's scenarios with the whole graph and write a table of our
figures beside the study's (PROCAN.md §7).

Each scenario is one ``procan run`` (:class:`procan_ros.graph_runner.GraphRunner`, commander
``controller``, lock-step by default) into ``<out>/<scenario>/`` (bag, summary.json, plots);
the table goes to ``<out>/experiments.md`` and ``<out>/experiments.json``.

Figures (ours from each run's summary; the study's from the scenario's ``study:`` section):
time to capture (s, sim), max joint torque and its joint (N·m), max base displacement (cm) and
axis, max base attitude (rad) and its Euler axis (α, β, γ about the inertial X, Y, Z) over the
whole run and until the capture (the study's runs ended there: its retraction was not
evaluated), energy (mAh and J), outcome; plus the free-floating reach bound's margin (m, > 0
inside), the fastest 100 ms joint mean against that joint's ω, the robot's contacts with the
CubeSat before it is held (the world's collision events: a touch nudges the cube), and how far
the arm went into itself or the base. Beside the torque, displacement and attitude maxima, their
means as the study gives them (its "means (max)" of the most varying joint or axis: ours until the
capture, the span of its runs, or over the whole run without a capture; the joint or axis with
the largest mean, which need not be the maximum's).

Each row also keeps the settings its run was made with (``settings``: lock-step, the time limit,
the recorder's image rate and every node parameter given, the controller's preset among them), and
the Markdown table opens with them, so that a table made with ``--set`` says so.
"""
from __future__ import annotations

import json
from datetime import datetime
from pathlib import Path
from typing import Dict, List, Optional, Sequence

from procan_ros.graph_runner import GraphRunner, RunError, RunOptions
from procan_ros.robot_config import JOINT_NAMES, load_robot_config
from procan_ros.scenario import load_scenario

STUDY_SCENARIOS = ("exp1", "exp2", "exp2_1", "exp3", "exp4", "exp5", "exp5_1")
AXIS_NAMES = {"alpha": "α", "beta": "β", "gamma": "γ"}


def _max_item(d: Optional[Dict[str, float]]):
    if not d:
        return None, None
    key = max(d, key=lambda k: abs(d[k]))
    return key, float(d[key])


def row_from_summary(name: str, summary: Dict, study: Dict) -> Dict:
    """One table row (plain numbers) from a run summary and the scenario's study figures."""
    joint, torque = _max_item(summary.get("joint_torque_max_nm"))
    axis, attitude = _max_item(summary.get("base_attitude_max_rad"))
    axis_capture, attitude_capture = _max_item(summary.get("base_attitude_max_until_capture_rad"))
    disp_axis, _ = _max_item(summary.get("base_displacement_max_axis_m"))
    # the means the study gives beside its maxima: of the joint or axis with the largest mean
    mean_joint, torque_mean = _max_item(summary.get("joint_torque_mean_nm"))
    mean_disp_axis, disp_mean = _max_item(summary.get("base_displacement_mean_axis_m"))
    mean_axis, attitude_mean = _max_item(summary.get("base_attitude_mean_rad"))
    omega = dict(zip(JOINT_NAMES, load_robot_config().velocity_limit))
    speed_joint, speed_ratio = _max_item({j: v / omega[j] for j, v in
                                          (summary.get("joint_speed_max_100ms_rad_s") or {}).items()})
    captured = bool(summary.get("captured"))
    final = summary.get("final_phase")
    outcome = "captured" if captured else f"not captured ({final or 'no phase'})"
    if summary.get("final_reason") and not captured:
        outcome += f": {summary['final_reason']}"
    if summary.get("error"):
        outcome += f" [run error: {summary['error'].splitlines()[0]}]"
    return {
        "scenario": name,
        "captured": captured,
        "time_to_capture_s": summary.get("time_to_capture_s"),
        "torque_max_nm": torque, "torque_joint": joint,
        "torque_mean_nm": torque_mean, "torque_mean_joint": mean_joint,
        "base_displacement_max_m": summary.get("base_displacement_max_m"), "base_displacement_axis": disp_axis,
        "base_displacement_mean_m": disp_mean, "base_displacement_mean_axis": mean_disp_axis,
        "attitude_max_rad": attitude, "attitude_axis": axis,
        "attitude_until_capture_rad": attitude_capture, "attitude_until_capture_axis": axis_capture,
        "attitude_mean_rad": attitude_mean, "attitude_mean_axis": mean_axis,
        "energy_mah": summary.get("energy_mah"), "energy_j": summary.get("energy_j"),
        "reach_margin_m": summary.get("reach_margin_m"),
        "final_tcp_error_m": summary.get("final_tcp_error_m"),
        "self_overlap_m": summary.get("self_overlap_m"),
        "speed_max_ratio": speed_ratio, "speed_joint": speed_joint,
        "contacts": summary.get("collisions"),
        "outcome": outcome,
        "study": study,
    }


def _f(value, fmt: str, scale: float = 1.0, suffix: str = "") -> str:
    return "—" if value is None else f"{value * scale:{fmt}}{suffix}"


def _axis(name: Optional[str]) -> str:
    """An attitude axis as the table writes it (α, β, γ; "" for None)."""
    return AXIS_NAMES.get(name, name or "")


def _mean(value, name, fmt: str, scale: float = 1.0) -> str:
    """The text put after a maximum: " · mean V NAME" ("" when there is no mean)."""
    return "" if value is None else f" · mean {value * scale:{fmt}} {name or ''}".rstrip()


def settings_line(settings: Optional[Dict]) -> str:
    """One line naming a run's settings (a row's ``settings``): "" for None."""
    if not settings:
        return ""
    limit = settings.get("time_limit_s")
    parts = ["lock-step" if settings.get("lockstep") else "free-running",
             f"time limit {limit:g} s" if limit is not None else "the scenario's time limit",
             f"images recorded at ≤ {settings.get('image_rate_hz'):g} Hz"]
    params = [f"{node}.{name}={value}" for node, values in sorted((settings.get("parameters") or {}).items())
              for name, value in sorted(values.items())]
    return "Runs: " + ", ".join(parts) + "; parameters: " + (", ".join(params) or "defaults") + "\n\n"


def _text_attitude(study: Dict) -> str:
    """The text put after the study's tabled attitude where its text gives a larger excursion on
    another axis (``attitude_text_rad``, ``attitude_text_axis``): "; text: 0.525 β" ("" if none)."""
    value = study.get("attitude_text_rad")
    return "" if value is None else f"; text: {value:.3f} {_axis(study.get('attitude_text_axis'))}".rstrip()


def markdown_table(rows: Sequence[Dict]) -> str:
    """Ours beside the study's, one scenario per row pair, after the runs' settings (when the rows
    have the same)."""
    kept = [r["settings"] for r in rows if r.get("settings")]
    if not kept or all(k == kept[0] for k in kept):
        runs = settings_line(kept[0] if kept else None)
    else:
        runs = "Runs: the rows' settings differ (each row's `settings` in experiments.json)\n\n"
    head = runs + ("| exp | who | outcome | time to capture (s) | max torque (N·m, joint) · mean "
                   "| max base displacement (cm, axis) · mean | max attitude (rad, axis) | until capture · mean "
                   "| energy | reach margin (m) | fastest 100 ms joint mean (× ω) "
                   "| contacts with the CubeSat | arm into itself or the base (cm) |\n"
                   "|---|---|---|---|---|---|---|---|---|---|---|---|---|\n")
    lines = []
    for r in rows:
        s = r["study"] or {}
        ax, axc = _axis(r["attitude_axis"]), _axis(r.get("attitude_until_capture_axis"))
        lines.append(
            f"| {r['scenario']} | ours | {r['outcome']} | {_f(r['time_to_capture_s'], '.1f')} "
            f"| {_f(r['torque_max_nm'], '.3f')} {r['torque_joint'] or ''}"
            f"{_mean(r.get('torque_mean_nm'), r.get('torque_mean_joint'), '.3f')} "
            f"| {_f(r['base_displacement_max_m'], '.2f', 100)} {(r['base_displacement_axis'] or '').upper()}"
            f"{_mean(r.get('base_displacement_mean_m'), (r.get('base_displacement_mean_axis') or '').upper(), '.2f', 100)} "
            f"| {_f(r['attitude_max_rad'], '.3f')} {ax} "
            f"| {_f(r.get('attitude_until_capture_rad'), '.3f')} {axc}"
            f"{_mean(r.get('attitude_mean_rad'), _axis(r.get('attitude_mean_axis')), '.3f')} "
            f"| {_f(r['energy_mah'], '.1f', suffix=' mAh')} / {_f(r['energy_j'], '.0f', suffix=' J')} "
            f"| {_f(r['reach_margin_m'], '+.3f')} | {_f(r.get('speed_max_ratio'), '.3f')} {r.get('speed_joint') or ''} "
            f"| {_f(r.get('contacts'), '.0f')} | {_f(r.get('self_overlap_m'), '.1f', 100)} |")
        sax = _axis(s.get("attitude_axis"))
        lines.append(
            f"| | study | {s.get('outcome', '—')} | {_f(s.get('time_s'), '.1f')} "
            f"| {_f(s.get('torque_max_nm'), '.3f')} {s.get('torque_joint') or ''}"
            f"{_mean(s.get('torque_mean_nm'), s.get('torque_joint'), '.3f')} "
            f"| {_f(s.get('base_displacement_max_m'), '.2f', 100)} {(s.get('base_displacement_axis') or '').upper()}"
            f"{_mean(s.get('base_displacement_mean_m'), (s.get('base_displacement_axis') or '').upper(), '.2f', 100)} "
            f"| {_f(s.get('attitude_max_rad'), '.3f')} {sax}{_mean(s.get('attitude_mean_rad'), sax, '.3f')}"
            f"{_text_attitude(s)} "
            f"| (run ends there) "
            f"| {_f(s.get('consumption_mah'), '.0f', suffix=' mAh')} | | | | |")
    return head + "\n".join(lines) + "\n"


def run_experiments(names: Sequence[str] = STUDY_SCENARIOS, out: Optional[Path] = None,
                    lockstep: bool = True, preset: str = "default", time_limit: Optional[float] = None,
                    image_rate: float = 1.0, progress: Optional[bool] = None,
                    overrides: Optional[Dict[str, Dict]] = None) -> List[Dict]:
    """Run each scenario of ``names`` with the whole graph into ``out``/NAME and write
    ``experiments.json`` and ``experiments.md`` (our figures beside the study's) there.
    ``overrides``: node parameters for every run ({node: {param: value}}, as ``procan run
    --set``); the controller's ``preset`` is ``preset`` unless they name one."""
    params: Dict[str, Dict] = {node: dict(values) for node, values in (overrides or {}).items()}
    params.setdefault("controller", {}).setdefault("preset", preset)
    out = Path(out) if out else Path("runs") / f"experiments-{datetime.now().strftime('%Y%m%d-%H%M%S')}"
    out.mkdir(parents=True, exist_ok=True)
    settings = {"lockstep": bool(lockstep), "time_limit_s": time_limit, "image_rate_hz": float(image_rate),
                "parameters": params}
    rows = []
    for name in names:
        scenario = load_scenario(name)
        opts = RunOptions(commander="controller", lockstep=lockstep, time_limit_s=time_limit,
                          image_max_rate_hz=image_rate, overrides=params,
                          progress=progress)
        runner = GraphRunner(scenario, out / name, opts)
        try:
            summary = runner.run()
        except RunError:
            summary = json.loads((out / name / "summary.json").read_text())
        rows.append(row_from_summary(name, summary, scenario.study))
        rows[-1]["settings"] = settings
        print(f"{name}: {rows[-1]['outcome']}, time to capture {rows[-1]['time_to_capture_s']}")
    (out / "experiments.json").write_text(json.dumps(rows, indent=2) + "\n")
    (out / "experiments.md").write_text(markdown_table(rows))
    return rows
