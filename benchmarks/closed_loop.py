"""Closed-loop benchmark: baselines on limo_nav worlds of each difficulty, and the environment's speed.

For each difficulty, runs the straight line (<= 5 m) and optionally the oracle planner through
`lerobot_limo.envs.rollout` (lerobot-eval's own loop) on held-out worlds (seeds from --seed on; limo-synth
missions use seeds 0, 1, ...), and times the environment alone (reset, and step = render + follower +
collision check, the policy excluded) with the straight line driving.

    python benchmarks/closed_loop.py --episodes 40 --image 64 96 --time-env 0      # calibration (the
                                                  # straight line and the planner ignore the image)
    python benchmarks/closed_loop.py --episodes 0 --time-env 5 --difficulties mixed   # env speed, 308 x 476
    python benchmarks/closed_loop.py --episodes 10 --planner --planner-population 128 --planner-iterations 8
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch

from lerobot_limo.envs import LimoNavConfig, rollout
from lerobot_limo.envs.limo_nav import LimoNavEnv
from lerobot_limo.evaluation.methods import straight_line_paths


def time_env(config: LimoNavConfig, episodes: int, seed: int) -> dict:
    """Env-only timings with the straight line driving (its cost, microseconds, is left out)."""
    env = LimoNavEnv(config)
    resets, steps = [], []
    for k in range(episodes):
        t = time.perf_counter()
        obs, _ = env.reset(seed=seed + k)
        resets.append(time.perf_counter() - t)
        done = False
        while not done:
            action = straight_line_paths(torch.from_numpy(obs["goal"][None]))[0].numpy().ravel()
            t = time.perf_counter()
            obs, _, terminated, truncated, _ = env.step(action)
            steps.append(time.perf_counter() - t)
            done = terminated or truncated
    return {
        "episodes": episodes,
        "steps": len(steps),
        "step_ms_median": 1000 * float(np.median(steps)),
        "env_steps_per_s": 1.0 / float(np.median(steps)),
        "reset_s_median": float(np.median(resets)),
        "episodes_per_min_env_only": 60.0 * episodes / (sum(steps) + sum(resets)),
    }


def save_frame(path: str, seed: int, step: int = 12) -> None:
    """A video frame (camera + bird's-eye) of the straight line on a mixed world, as a PNG (README)."""
    import cv2

    env = LimoNavEnv(LimoNavConfig(difficulty="mixed"))
    obs, _ = env.reset(seed=seed)
    for _ in range(step):
        action = straight_line_paths(torch.from_numpy(obs["goal"][None]))[0].numpy().ravel()
        obs, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            break
    cv2.imwrite(path, env.render()[..., ::-1], [cv2.IMWRITE_PNG_COMPRESSION, 9])


def main(argv=None):
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--seed", type=int, default=1000)
    parser.add_argument("--difficulties", nargs="+", default=["open", "mixed", "cluttered"])
    parser.add_argument("--image", type=int, nargs=2, default=[308, 476], metavar=("H", "W"))
    parser.add_argument("--planner", action="store_true", help="also run the oracle planner (slow on CPU)")
    parser.add_argument("--planner-population", type=int, default=512)
    parser.add_argument("--planner-iterations", type=int, default=15)
    parser.add_argument("--planner-episodes", type=int, default=None, help="default: --episodes")
    parser.add_argument("--time-env", type=int, default=5, help="episodes of env-only timing (0: skip)")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--output", default=None, help="write the results as JSON here")
    parser.add_argument("--frame", default=None, help="also save a video frame PNG here (README)")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)

    from lerobot_limo.baselines.configuration_limo_planner import LimoPlannerConfig
    from lerobot_limo.baselines.configuration_limo_straight_line import LimoStraightLineConfig
    from lerobot_limo.baselines.modeling_limo_planner import LimoPlannerPolicy
    from lerobot_limo.baselines.modeling_limo_straight_line import LimoStraightLinePolicy
    from lerobot_limo.planning import PlannerConfig

    if args.frame:
        save_frame(args.frame, args.seed)
    results = {"args": vars(args), "difficulties": {}}
    for difficulty in args.difficulties:
        config = LimoNavConfig(difficulty=difficulty, image_height=args.image[0], image_width=args.image[1])
        entry = {}
        policies = [
            (
                "straight line (<= 5 m)",
                LimoStraightLinePolicy(LimoStraightLineConfig(device="cpu")),
                args.episodes,
            )
        ]
        if args.planner:
            planner = PlannerConfig(
                population_size=args.planner_population, num_iterations=args.planner_iterations
            )
            policy = LimoPlannerPolicy(LimoPlannerConfig(device="cpu", planner=planner))
            policies.append(
                ("geometric planner (oracle map)", policy, args.planner_episodes or args.episodes)
            )
        for name, policy, n in policies:
            if n <= 0:
                continue
            t = time.perf_counter()
            out = rollout(policy, config, n_episodes=n, seed=args.seed)
            wall = time.perf_counter() - t
            metrics = {k: v for k, v in out["limo_nav"].items() if k != "per_episode"}
            metrics["pc_success_lerobot"] = out["lerobot"]["aggregated"]["pc_success"]
            metrics["wall_s"] = wall
            metrics["episodes_per_min"] = 60.0 * n / wall
            entry[name] = metrics
            print(
                f"{difficulty:9s} {name:32s} n={n:3d} collision {metrics['collision_pct']:5.1f} % "
                f"success {metrics['success_pct']:5.1f} % SPL {metrics['spl_pct']:5.1f} % "
                f"({metrics['episodes_per_min']:.1f} episodes/min)",
                flush=True,
            )
        if args.time_env:
            entry["env_timing"] = time_env(config, args.time_env, args.seed)
            print(f"{difficulty:9s} env only: {json.dumps(entry['env_timing'])}", flush=True)
        results["difficulties"][difficulty] = entry
    if args.output:
        with open(args.output, "w") as f:
            json.dump(results, f, indent=2)
    return results


if __name__ == "__main__":
    main()
