"""Where a trained LiMo loses to the straight line: outcome per goal, by geodesic distance (issue 19).

paper_effect.py reports means over a goal set. This script evaluates one of its seeds again, on the same
held-out D_AUG goals with the same ground truth and oracle filter, and splits every method's goals into
three outcomes: reached (last waypoint within the success radius, no collision), collided, and short of
the goal (neither: the path ends outside the radius without touching an obstacle). Per bin of geodesic
start-to-goal distance it prints each outcome's share, and for the policy's short-of-goal goals how far
their paths went (length over the geodesic distance), how far they ended from the goal, and whether the
label and the straight line reached them. That tells a policy that cannot see the boxes (it collides where
the line does) from one that does not go far enough (short of the goal where the line arrives).

    # a paper_effect.py output folder (its seed's synth, convert and train_k<K> stages)
    OMP_NUM_THREADS=2 PYTHONPATH=. .venv/bin/python benchmarks/goal_outcomes.py \\
        --run_dir=/tmp/train/pe_side --seed=0 --output_dir=outputs/goal_outcomes
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

BINS_M = (0.0, 2.0, 3.0, 4.0, 6.0)
OUTCOMES = ("reached", "collided", "short")


def outcomes(success: np.ndarray, collided: np.ndarray) -> np.ndarray:
    """Per goal one of OUTCOMES (reached, collided, short of the goal) as an index into it."""
    return np.where(success, 0, np.where(collided, 1, 2))


def outcome_table(outcome: np.ndarray, shortest_m: np.ndarray, chosen: np.ndarray, bins=BINS_M) -> list[dict]:
    """Per geodesic-distance bin [lo, hi) of the chosen goals: their number and each outcome's percent."""
    rows = []
    for lo, hi in zip(bins[:-1], bins[1:], strict=True):
        in_bin = chosen & (shortest_m >= lo) & (shortest_m < hi)
        n = int(in_bin.sum())
        row = {"bin_m": [lo, hi], "goals": n}
        for i, name in enumerate(OUTCOMES):
            row[f"{name}_pct"] = 100.0 * float((outcome[in_bin] == i).sum()) / max(n, 1)
        rows.append(row)
    return rows


def quantiles(values: np.ndarray) -> list[float]:
    return [round(float(q), 2) for q in np.quantile(values, [0.1, 0.5, 0.9])] if values.size else []


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--run_dir", type=Path, required=True, help="a benchmarks/paper_effect.py --output_dir"
    )
    parser.add_argument("--seed", type=int, default=0, help="the seed folder to evaluate (seed_<N>)")
    parser.add_argument("--policy", default="train_k3", help="the training stage folder of the policy")
    parser.add_argument("--frame_stride", type=int, default=2, help="as paper_effect's --eval_frame_stride")
    parser.add_argument("--planner_population", type=int, default=512, help="the oracle's MPPI population")
    parser.add_argument("--planner_iterations", type=int, default=15, help="the oracle's MPPI iterations")
    parser.add_argument("--output_dir", type=Path, default=None, help="write goal_outcomes.json there")
    args = parser.parse_args(argv)

    seed_dir = args.run_dir / f"seed_{args.seed}"
    stage = seed_dir / args.policy / "stage.json"
    if not stage.is_file():
        raise SystemExit(
            f"error: {stage} not found; expected a finished paper_effect.py training stage there"
        )
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import paper_effect as pe

    from lerobot_limo import dataset_schema as schema
    from lerobot_limo.evaluation import policy_method
    from lerobot_limo.evaluation.methods import resolve_methods
    from lerobot_limo.planning import PlannerConfig

    synth = json.loads((seed_dir / "synth" / "stage.json").read_text())["result"]
    checkpoint = json.loads(stage.read_text())["result"]["checkpoint"]
    methods = [policy_method(checkpoint, "cpu", name="limo", label="LiMo")]
    methods += resolve_methods(["straight_line", "labels"], None, "cpu", 5.0)
    planner = PlannerConfig(population_size=args.planner_population, num_iterations=args.planner_iterations)
    ds = pe.held_out_dataset(seed_dir / "convert" / "dataset")
    # paper_effect's own evaluation call: the same goals, seed and ground truth
    results = pe.held_out_evaluation(ds, synth, methods, args.seed, args.frame_stride, planner, "cpu", True)
    rec = results.records
    d_aug = rec.kept & np.isin(rec.source, [schema.SOURCE_TELEOP, schema.SOURCE_GEOMETRIC])
    report: dict = {"run_dir": str(args.run_dir), "seed": args.seed, "checkpoint": checkpoint, "methods": {}}
    for name, scores in rec.scores.items():
        chosen = d_aug & scores.scored
        outcome = outcomes(scores.success, scores.collided)
        report["methods"][name] = {
            "goals": int(chosen.sum()),
            "by_distance": outcome_table(outcome, rec.shortest_m, chosen),
        }
    limo, line, labels = rec.scores["limo"], rec.scores["straight_line"], rec.scores["labels"]
    short = d_aug & limo.scored & (outcomes(limo.success, limo.collided) == 2)
    report["limo_short_of_goal"] = {
        "goals": int(short.sum()),
        "geodesic_m_q10_50_90": quantiles(rec.shortest_m[short]),
        "length_over_geodesic_q10_50_90": quantiles(
            limo.length_m[short] / np.maximum(rec.shortest_m[short], 1e-3)
        ),
        "final_distance_m_q10_50_90": quantiles(limo.final_distance_m[short]),
        "label_reached_pct": 100.0 * float(labels.success[short].mean()) if short.any() else float("nan"),
        "line_reached_pct": 100.0 * float(line.success[short].mean()) if short.any() else float("nan"),
    }

    print(
        f"seed {args.seed}, {int(d_aug.sum())} D_AUG goals the oracle reaches; reached / collided / short %"
    )
    print("| geodesic (m) | goals | " + " | ".join(rec.scores) + " |")
    print("|---|---|" + "---|" * len(rec.scores))
    for i, lo_hi in enumerate(zip(BINS_M[:-1], BINS_M[1:], strict=True)):
        cells = []
        for name in rec.scores:
            row = report["methods"][name]["by_distance"][i]
            cells.append(" / ".join(f"{row[f'{o}_pct']:.0f}" for o in OUTCOMES))
        goals = report["methods"]["limo"]["by_distance"][i]["goals"]
        print(f"| {lo_hi[0]:g}-{lo_hi[1]:g} | {goals} | " + " | ".join(cells) + " |")
    print("LiMo short of the goal:", json.dumps(report["limo_short_of_goal"]))
    if args.output_dir is not None:
        args.output_dir.mkdir(parents=True, exist_ok=True)
        (args.output_dir / "goal_outcomes.json").write_text(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
