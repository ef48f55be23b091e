"""Planner benchmark: plans/s and plan quality of the batched MPPI labeller, fast vs exact mode.

Problems: procedural robot-centric scenes (walls with doorways, boxes, steps, ramps, unknown patches;
`lerobot_limo.planning.scenes`), frames failing the D_GEO validity rules skipped, K goals per frame drawn
from the D_GEO Gaussian (docs/DESIGN.md section 4) -- a fixed, seeded set. Timing covers the whole labelling work per
problem (traversability, cost maps, footprint tables, geodesic field, MPPI) with the default parameters.

Quality (docs/DESIGN.md section 5) on the same problems for both modes: success = final waypoint within 1 m
(geodesic) of the goal and no collision; collision = a waypoint centre on an obstacle cell; SPL with the
geodesic start-to-goal distance. The exact mode is slow, so it runs on the first ``--exact-frames`` frames
and the fast mode is scored on that same subset too.

    flock /tmp/limo-bench.lock .venv/bin/python benchmarks/planner.py --threads 2
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time

import torch

from lerobot_limo import metrics
from lerobot_limo.planning import (
    PlannerConfig,
    check_frames,
    plan_paths,
    prepare_maps,
    sample_goals,
)
from lerobot_limo.planning.scenes import benchmark_scenes


def make_problems(seed: int, num_frames: int, goals_per_frame: int):
    """Elevation maps ``(F, 200, 200)``, goals ``(F K, 3)`` and their frame index, all valid frames."""
    maps = []
    candidate_seed = seed
    while len(maps) < num_frames:
        scenes = torch.from_numpy(benchmark_scenes(candidate_seed, num_frames))
        maps += [s for s, reason in zip(scenes, check_frames(scenes), strict=True) if reason is None]
        candidate_seed += 1000
    elevation = torch.stack(maps[:num_frames])
    goals = sample_goals(torch.Generator().manual_seed(seed), goals_per_frame, num_frames=num_frames)
    map_index = torch.arange(num_frames).repeat_interleave(goals_per_frame)
    return elevation, goals.view(-1, 3), map_index


def run(elevation, goals, map_index, config: PlannerConfig, seed: int):
    """Full labelling of the problems (maps prepared inside the timed region).

    Returns the result, wall seconds and this process's CPU seconds (all threads): on a shared machine the
    CPU time says what the work costs, the wall time what it took next to the other jobs.
    """
    t0, c0 = time.perf_counter(), time.process_time()
    maps = prepare_maps(elevation, config)
    result = plan_paths(maps, goals, config, seed=seed, map_index=map_index)
    return result, time.perf_counter() - t0, time.process_time() - c0


def quality(result) -> dict:
    out = metrics.summarize(
        result.reached_mask, result.collided_mask, result.start_distance, result.path_length
    )
    # Goals the horizon can reach at all (geodesic start distance <= 4 m at <= 1 m/s for 5 s, less turning).
    near = result.start_distance <= 4.0
    out["near_goal_problems"] = int(near.sum())
    out["near_goal_success_pct"] = (
        100.0 * float(result.reached_mask[near].float().mean()) if near.any() else 0.0
    )
    return out


def main():
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--frames", type=int, default=25, help="valid frames (maps)")
    parser.add_argument("--goals-per-frame", type=int, default=10)
    parser.add_argument("--exact-frames", type=int, default=3, help="frames planned in exact mode too")
    parser.add_argument("--repeats", type=int, default=3, help="timed repeats of the fast mode (median)")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--json", default=None, help="also write the results to this file")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    device = torch.device(args.device)

    elevation, goals, map_index = make_problems(args.seed, args.frames, args.goals_per_frame)
    elevation, goals, map_index = elevation.to(device), goals.to(device), map_index.to(device)
    n = goals.shape[0]
    fast_cfg = PlannerConfig(mode="fast")
    exact_cfg = PlannerConfig(mode="exact", batch_size=8)

    first = map_index == 0  # warm-up (allocator, kernels) on the first frame's goals, however many it has
    run(elevation[:1], goals[first], map_index[first], fast_cfg, args.seed)
    fast_times, fast_cpu, fast_result = [], [], None
    for _ in range(args.repeats):
        fast_result, seconds, cpu = run(elevation, goals, map_index, fast_cfg, args.seed)
        fast_times.append(seconds)
        fast_cpu.append(cpu)
    fast_s = statistics.median(fast_times)
    load = os.getloadavg()[0]

    report = {
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores (shared), torch "
        f"{torch.__version__}, {args.threads} threads, device {device}, 1-min load average {load:.1f}",
        "problems": n,
        "frames": args.frames,
        "goals_per_frame": args.goals_per_frame,
        "fast": {
            "plans_per_s_median": n / fast_s,
            "plans_per_s_best": n / min(fast_times),  # the repeat least disturbed by other jobs
            "plans_per_cpu_s_median": n / statistics.median(fast_cpu),
            "seconds_per_repeat": fast_times,
            "cpu_seconds_per_repeat": fast_cpu,
            **quality(fast_result),
        },
    }
    if args.exact_frames > 0:
        subset = map_index < args.exact_frames
        sub_n = int(subset.sum())
        sub_args = (elevation[: args.exact_frames], goals[subset], map_index[subset])
        exact_result, exact_s, exact_cpu = run(*sub_args, exact_cfg, args.seed)
        fast_sub_result, fast_sub_s, fast_sub_cpu = run(*sub_args, fast_cfg, args.seed)
        agree = float((exact_result.reached_mask == fast_sub_result.reached_mask).float().mean()) * 100
        report["exact_subset"] = {
            "problems": sub_n,
            "exact_plans_per_s": sub_n / exact_s,
            "exact_plans_per_cpu_s": sub_n / exact_cpu,
            "fast_plans_per_s_same_subset": sub_n / fast_sub_s,
            "fast_plans_per_cpu_s_same_subset": sub_n / fast_sub_cpu,
            "exact": quality(exact_result),
            "fast": quality(fast_sub_result),
            "success_agreement_pct": agree,
            "mean_abs_cost_gap": float((exact_result.cost - fast_sub_result.cost).abs().mean()),
        }

    print(json.dumps(report, indent=2))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(report, f, indent=2)


if __name__ == "__main__":
    main()
