"""How often a straight line meets an obstacle on D_AUG-like goals, per world difficulty (open loop).

The calibration behind the simulator's difficulty presets (docs/DESIGN.md section 5). For each seed it
builds the world and the teleop expert's drive exactly as ``limo-synth`` does, takes the robot's pose at the
camera rate, crops the true heightfield at each pose (the evaluation's ground-truth map), samples the D_GEO
goals the labeller would (same Gaussian, same per-frame random streams), keeps the goals the oracle planner
reaches (the evaluation's filter) and scores the straight line (<= 5 m) and the oracle with the evaluation's
metrics. It needs no rendering, no conversion and no training, so a preset is measured in a minute or two
rather than the hour of ``benchmarks/paper_effect.py``, on the same goals that benchmark evaluates.

    PYTHONPATH=. python benchmarks/world_calibration.py --difficulty mixed open cluttered --seeds 0 1 2 3
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch

from lerobot_limo import metrics
from lerobot_limo.evaluation.core import goal_scorer, ground_truth_maps
from lerobot_limo.evaluation.methods import straight_line_paths
from lerobot_limo.gridmap import robot_centric_crop
from lerobot_limo.planning import PlannerConfig, plan_paths
from lerobot_limo.planning.goals import GoalSamplingConfig, check_frames
from lerobot_limo.planning.labeller import frame_goals_and_seeds
from lerobot_limo.sim.expert import drive_expert
from lerobot_limo.sim.world import WorldConfig, make_world


def measure_world(
    seed: int,
    world_cfg: WorldConfig,
    duration_s: float,
    frame_rate_hz: float,
    goals_per_frame: int,
    planner: PlannerConfig,
) -> dict[str, np.ndarray]:
    """Per kept goal of one mission: straight-line collided / succeeded, oracle reached / collided."""
    world = make_world(seed, world_cfg)
    trajectory = drive_expert(world, duration_s, seed)
    t = np.arange(0.0, float(trajectory.t[-1]), 1.0 / frame_rate_hz)
    poses, _ = trajectory.at(t)
    elevation = torch.from_numpy(np.stack([robot_centric_crop(world, p) for p in poses]).astype(np.float32))
    sampling = GoalSamplingConfig()
    valid = [i for i, reason in enumerate(check_frames(elevation, sampling)) if reason is None]
    # The labeller's goals and planner seeds of each frame (frame id = its position in the drive).
    drawn = [frame_goals_and_seeds(seed, i, goals_per_frame, sampling) for i in valid]
    goals = torch.cat([g for g, _ in drawn])
    seeds = [s for _, frame_seeds in drawn for s in frame_seeds]
    maps = ground_truth_maps(elevation[valid], planner)
    map_index = torch.arange(len(valid)).repeat_interleave(goals_per_frame)
    oracle = plan_paths(maps, goals, planner, seed=seeds, map_index=map_index).paths.float()
    footprint = metrics.footprint_points(planner.footprint_x, planner.footprint_y, planner.map_resolution_m)
    score = goal_scorer(maps, goals, map_index, planner, footprint)
    o = score(oracle)
    s = score(straight_line_paths(goals))
    kept = (o.final_distance <= planner.success_radius_m).numpy()
    return {
        "frames": np.array([len(t), len(valid)]),
        "kept": kept,
        "straight_collided": s.collided.numpy()[kept],
        "straight_success": s.success.numpy()[kept],
        "oracle_success": o.success.numpy()[kept],
        "oracle_collided": o.collided.numpy()[kept],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--difficulty", nargs="+", default=["open", "mixed", "cluttered"])
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3])
    parser.add_argument("--size_m", type=float, default=40.0, help="world side (limo-synth's default: 40 m)")
    parser.add_argument("--duration_s", type=float, default=60.0)
    parser.add_argument("--frame_rate_hz", type=float, default=0.5, help="poses per second of the drive")
    parser.add_argument("--goals_per_frame", type=int, default=10)
    parser.add_argument("--population", type=int, default=128, help="oracle MPPI samples (paper_effect's)")
    parser.add_argument("--iterations", type=int, default=8, help="oracle MPPI iterations")
    parser.add_argument(
        "--override", default="{}", help="JSON of WorldConfig knobs, e.g. '{\"interior_walls\": [2, 4]}'"
    )
    parser.add_argument("--json", default=None, help="also write the table as JSON here")
    args = parser.parse_args()
    torch.manual_seed(0)
    planner = PlannerConfig(population_size=args.population, num_iterations=args.iterations)
    override = {k: tuple(v) for k, v in json.loads(args.override).items()}
    rows = []
    print(
        "| difficulty | seeds | frames (kept) | goals kept / sampled | straight line Col % | Succ % | oracle Succ % | Col % | s |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for difficulty in args.difficulty:
        start = time.perf_counter()
        world_cfg = WorldConfig(size_m=args.size_m, difficulty=difficulty, **override)
        per_seed = [
            measure_world(s, world_cfg, args.duration_s, args.frame_rate_hz, args.goals_per_frame, planner)
            for s in args.seeds
        ]
        cat = {k: np.concatenate([r[k] for r in per_seed]) for k in per_seed[0] if k != "frames"}
        frames = np.sum([r["frames"] for r in per_seed], axis=0)
        col_per_seed = [100 * r["straight_collided"].mean() for r in per_seed if len(r["straight_collided"])]
        row = {
            "difficulty": difficulty,
            "override": override,
            "seeds": args.seeds,
            "frames": int(frames[0]),
            "frames_labelled": int(frames[1]),
            "goals_sampled": int(len(cat["kept"])),
            "goals_kept": int(cat["kept"].sum()),
            "straight_collision_pct": float(100 * cat["straight_collided"].mean()),
            "straight_collision_pct_per_seed": [round(float(v), 1) for v in col_per_seed],
            "straight_success_pct": float(100 * cat["straight_success"].mean()),
            "oracle_success_pct": float(100 * cat["oracle_success"].mean()),
            "oracle_collision_pct": float(100 * cat["oracle_collided"].mean()),
            "seconds": round(time.perf_counter() - start, 1),
        }
        rows.append(row)
        print(
            f"| {difficulty} {override or ''} | {args.seeds} | {row['frames']} ({row['frames_labelled']}) | "
            f"{row['goals_kept']} / {row['goals_sampled']} | {row['straight_collision_pct']:.1f} "
            f"(per seed {row['straight_collision_pct_per_seed']}) | {row['straight_success_pct']:.1f} | "
            f"{row['oracle_success_pct']:.1f} | {row['oracle_collision_pct']:.1f} | {row['seconds']} |",
            flush=True,
        )
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=2)


if __name__ == "__main__":
    main()
