"""Evaluation throughput: frames/s and goals/s of each method inside `lerobot_limo.evaluation.evaluate`.

Runs the library (as limo-eval does) ``--repeats`` times on the chosen episodes of a LiMo dataset and
reports, per method, the median wall time it spent producing paths; plus the whole evaluation's frames/s
(data loading, ground-truth maps, oracle, every method, metrics).

    flock /tmp/limo-bench.lock .venv/bin/python benchmarks/eval.py --root=/work/artifacts/demo/dataset \\
        --split=test --policy_path=/work/artifacts/demo/train_d_aug/checkpoints/last/pretrained_model
"""

from __future__ import annotations

import argparse
import platform
import statistics

import torch


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--root", required=True, help="LiMo dataset folder")
    parser.add_argument("--split", default="test")
    parser.add_argument("--policy_path", default=None, help="LiMo checkpoint (adds the policy method)")
    parser.add_argument("--batch_size", type=int, default=8)
    parser.add_argument("--frame_stride", type=int, default=1)
    parser.add_argument("--population", type=int, default=512, help="oracle MPPI population (released: 512)")
    parser.add_argument("--iterations", type=int, default=15, help="oracle MPPI iterations (released: 15)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args()

    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_limo.evaluation import EvalConfig, evaluate
    from lerobot_limo.planning import PlannerConfig
    from lerobot_limo.video_backend import video_backend

    torch.set_num_threads(args.threads)
    dataset = LeRobotDataset("local/bench", root=args.root, video_backend=video_backend())
    methods = (["policy"] if args.policy_path else []) + ["straight_line", "recorded", "planner"]
    config = EvalConfig(
        split=args.split,
        batch_size=args.batch_size,
        frame_stride=args.frame_stride,
        device=args.device,
        planner=PlannerConfig(population_size=args.population, num_iterations=args.iterations),
        gallery_frames=0,
        progress=False,
    )
    runs = [evaluate(dataset, methods, config, policy_path=args.policy_path) for _ in range(args.repeats)]
    first = runs[0]
    frames, goals = first.num_frames, next(iter(first.timing.values())).goals
    print(
        f"machine: {platform.machine()} {platform.processor() or ''}, torch {torch.__version__}, "
        f"{args.threads} threads, device {args.device}"
    )
    print(
        f"{frames} frames, {goals} goal slots (batch {args.batch_size}), oracle MPPI {args.population} x "
        f"{args.iterations}, {args.repeats} repeats (medians)\n"
    )
    print("| method | seconds | frames/s | goals/s |\n|---|---|---|---|")
    for name in first.timing:
        sec = statistics.median(r.timing[name].seconds for r in runs)
        if sec < 1e-3:  # copies of stored paths or closed-form lines: below the clock's use
            print(f"| {name} | < 0.001 | > {frames / 1e-3:.0f} | > {goals / 1e-3:.0f} |")
        else:
            print(f"| {name} | {sec:.3f} | {frames / sec:.1f} | {goals / sec:.1f} |")
    wall = statistics.median(r.wall_seconds for r in runs)
    print(
        f"| whole evaluation (loading, maps, oracle, methods, metrics) | {wall:.2f} | {frames / wall:.1f} | "
        f"{goals / wall:.1f} |"
    )
    d_tel, d_aug = first.goal_sets["d_tel"], first.goal_sets["d_aug"]
    print(
        f"\nkept goals: D_TEL {d_tel.num_goals} of {d_tel.num_goals_before_filter}, "
        f"D_AUG {d_aug.num_goals} of {d_aug.num_goals_before_filter}"
    )


if __name__ == "__main__":
    main()
