"""Writing `EvalResults`: results.json, results.md (the paper's table II layout) and the plots.

results.json::

    {"d_tel": {METHOD: {"collision": %, "success": %, "spl": %, "n": count, ...}}, "d_aug": {...}, ...}

METHOD is a method's name (policy, straight_line, recorded, planner, or a plug-in's); percentages 0-100.
Beside each method's four keys: ``success_closest`` (open-loop, closest waypoint) and
``mean_final_distance_m``; beside the goal sets: ``goals`` (counts before and after the oracle filter),
``methods`` (display names), ``throughput`` (frames/s and goals/s per method), and the run's settings.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict
from pathlib import Path

from lerobot_limo.evaluation.core import GOAL_SETS, EvalResults
from lerobot_limo.io_utils import write_json

TABLE_KEYS = ("collision", "success", "spl")


def results_json(results: EvalResults) -> dict:
    """The results.json document (see the module docstring)."""
    out: dict = {}
    for spec in GOAL_SETS:
        out[spec.key] = {name: asdict(s) for name, s in results.goal_sets[spec.key].methods.items()}
    out["goals"] = {
        key: {
            "label": g.label,
            "num_goals": g.num_goals,
            "num_goals_before_filter": g.num_goals_before_filter,
            "excluded_by_oracle": g.excluded,
        }
        for key, g in results.goal_sets.items()
    }
    out["methods"] = dict(results.method_labels)
    out["throughput"] = {
        name: {
            "seconds": t.seconds,
            "frames": t.frames,
            "goals": t.goals,
            "frames_per_s": round(t.frames_per_s, 3),
            "goals_per_s": round(t.goals_per_s, 3),
        }
        for name, t in results.timing.items()
    }
    out["num_frames"] = results.num_frames
    out["episodes"] = list(results.episodes)
    out["seed"] = results.seed
    out["wall_seconds"] = results.wall_seconds
    out["config"] = results.config
    return out


def _fmt(value: float | None) -> str:
    return "n/a" if value is None or (isinstance(value, float) and math.isnan(value)) else f"{value:5.1f}"


def _method_table(results: EvalResults, column: str, cell) -> str:
    """A row per method, a column per goal set headed ``"<goal set>: <column>"``; ``cell(scores)`` fills
    it ("-" where the method has no scores on that set)."""
    sets = [results.goal_sets[s.key] for s in GOAL_SETS]
    header = "| method | " + " | ".join(f"{g.label}: {column}" for g in sets) + " |"
    lines = [header, "|---|" + "---|" * len(sets)]
    for name, label in results.method_labels.items():
        cells = ["-" if g.methods.get(name) is None else cell(g.methods[name]) for g in sets]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def format_table(results: EvalResults) -> str:
    """Markdown table like the paper's table II: a row per method, per goal set Col % / Succ % / SPL %."""
    table = _method_table(
        results, "Col % / Succ % / SPL %", lambda m: " / ".join(_fmt(getattr(m, k)) for k in TABLE_KEYS)
    )
    counts = ", ".join(
        f"{g.label}: {g.num_goals} of {g.num_goals_before_filter} goals reached by the oracle"
        for g in (results.goal_sets[s.key] for s in GOAL_SETS)
    )
    return table + f"\n\nEvaluated goals ({counts})."


def format_secondary_table(results: EvalResults) -> str:
    """Open-loop success (closest waypoint within the radius, no collision) and mean final distance."""
    return _method_table(
        results,
        "open-loop Succ % / final dist. m",
        lambda m: f"{_fmt(m.success_closest)} / {m.mean_final_distance_m:.2f}",
    )


def format_throughput(results: EvalResults) -> str:
    lines = ["| method | seconds | frames/s | goals/s |", "|---|---|---|---|"]
    for name, t in results.timing.items():
        label = results.method_labels.get(name, name)
        lines.append(f"| {label} | {t.seconds:.2f} | {t.frames_per_s:.1f} | {t.goals_per_s:.1f} |")
    return "\n".join(lines)


def results_markdown(results: EvalResults, title: str = "limo-eval results", note: str | None = None) -> str:
    planner = results.config.get("planner", {})
    parts = [
        f"# {title}",
        *([f"> {note}"] if note else []),
        f"{results.num_frames} frames of episodes {list(results.episodes)}; seed {results.seed}"
        + (
            f"; policy checkpoint `{results.config['policy_path']}`."
            if results.config.get("policy_path")
            else "."
        ),
        "## Results (collision % / success % / SPL %, paper table II)",
        format_table(results),
        "Success: final waypoint within "
        f"{planner.get('success_radius_m', 1.0):g} m geodesic distance of the goal and no collision (the "
        "robot footprint rotated by each waypoint's yaw over an obstacle cell of the ground-truth map); SPL "
        "weighs success by geodesic start-to-goal distance over path length. Goals count only where the "
        "geometric planner (oracle, ground-truth map) ends within that radius.",
        "## Secondary: open-loop success (closest waypoint) and mean final distance",
        format_secondary_table(results),
        "## Throughput (this run)",
        format_throughput(results),
    ]
    return "\n\n".join(parts) + "\n"


def write_results(
    results: EvalResults,
    output_dir: str | Path,
    cameras: Mapping | None = None,
    plots: bool = True,
    gallery_title: str | None = None,
) -> dict[str, Path]:
    """Write results.json, results.md, success_spl_vs_distance.png and gallery.png into ``output_dir``."""
    from lerobot_limo.evaluation.plots import plot_success_spl_vs_distance, render_gallery

    out = Path(output_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = {"json": out / "results.json", "markdown": out / "results.md"}
    write_json(files["json"], results_json(results))
    files["markdown"].write_text(results_markdown(results))
    if plots:
        resolution = results.config.get("planner", {}).get("map_resolution_m", 0.04)
        files["distance_plot"] = plot_success_spl_vs_distance(out / "success_spl_vs_distance.png", results)
        files["gallery"] = render_gallery(
            out / "gallery.png",
            results.gallery,
            results.method_labels,
            cameras=cameras,
            resolution_m=resolution,
            title=gallery_title,
        )
    return files
