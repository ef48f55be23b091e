"""Closed-loop benchmark: baselines on limo_nav worlds of each difficulty, and the environment's speed.

For each difficulty, runs the straight line (<= 5 m) and optionally the oracle planner through
`lerobot_limo.envs.rollout` (lerobot-eval's own loop) on held-out worlds (seeds from --seed on; limo-synth
missions use seeds 0, 1, ...), and times the environment alone (reset, and step = render + follower +
collision check, the policy excluded) with the straight line driving.

    python benchmarks/closed_loop.py --episodes 40 --image 64 96 --time-env 0      # calibration (the
                                                  # straight line and the planner ignore the image)
    python benchmarks/closed_loop.py --episodes 0 --time-env 5 --difficulties mixed   # env speed, 308 x 476
    python benchmarks/closed_loop.py --episodes 10 --planner --planner-population 128 --planner-iterations 8
    python benchmarks/closed_loop.py --episodes 0 --time-env 0 --picture docs/closed_loop.png \
        --picture-checkpoint RUN/checkpoints/last/pretrained_model --picture-seed 100007 --image 112 168
                                                  # the straight line and a trained LiMo on one world
    python benchmarks/closed_loop.py --episodes 0 --time-env 0 --picture docs/images/closed_loop_d_aug.png \
        --picture-from /tmp/train/pe/run/seed_0 --image 112 168 --picture-scale 2
                                                  # the same from a paper_effect.py seed folder: its D_AUG
                                                  # checkpoint, on the first closed-loop world where the
                                                  # straight line collided and that policy succeeded
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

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


def save_comparison(
    path: str, checkpoint: str, seed: int, config: LimoNavConfig, label: str, scale: int = 3
) -> dict[str, str]:
    """One world and goal (episode ``seed``), the straight line and the LiMo ``checkpoint`` driving it closed
    loop (`rollout`, lerobot-eval's loop): a north-up map of the world around the start and the goal with
    the way each drove (the episode records' ``trail_xy``), ``scale`` map pixels per cell, as a PNG.
    Returns each method's outcome."""
    from lerobot_limo.baselines.configuration_limo_straight_line import LimoStraightLineConfig
    from lerobot_limo.baselines.modeling_limo_straight_line import LimoStraightLinePolicy
    from lerobot_limo.evaluation.methods import load_policy

    policy, pre, post = load_policy(checkpoint, "cpu")
    runs = [
        ("straight line (<= 5 m)", LimoStraightLinePolicy(LimoStraightLineConfig(device="cpu")), None, None),
        (label, policy, pre, post),
    ]
    records = {}
    for name, method, method_pre, method_post in runs:
        out = rollout(
            method, config, n_episodes=1, seed=seed, preprocessor=method_pre, postprocessor=method_post
        )
        records[name] = out["limo_nav"]["per_episode"][0]
    env = LimoNavEnv(config)
    env.reset(seed=seed)
    image = draw_trails(env.world, records, scale)
    import cv2

    cv2.imwrite(path, image[..., ::-1], [cv2.IMWRITE_PNG_COMPRESSION, 9])
    return {name: record["outcome"] for name, record in records.items()}


TRAIL_COLOURS = [(235, 80, 30), (40, 110, 255)]  # RGB: the straight line, the policy


def draw_trails(world, records: dict[str, dict], scale: int = 3, margin_m: float = 2.5) -> np.ndarray:
    """RGB map of ``world`` (terrain, obstacles darkened) around the start, the goal and every record's
    ``trail_xy``: each trail in its colour with a cross where it collided, the start (white) and the goal
    circle (red), a legend with each record's outcome above."""
    import cv2

    first = next(iter(records.values()))
    points = np.concatenate([np.asarray(r["trail_xy"]) for r in records.values()] + [[first["goal"][:2]]])
    res, (ox, oy) = world.resolution, world.origin_xy
    lo = np.floor((points.min(0) - margin_m - (ox, oy)) / res).astype(int).clip(0)
    hi = np.ceil((points.max(0) + margin_m - (ox, oy)) / res).astype(int).clip(None, world.obstacle.shape)
    terrain = world.map_rgb()[lo[0] : hi[0], lo[1] : hi[1]]
    # Cells are (x index, y index): north-up means columns = x, rows = y flipped.
    panel = np.ascontiguousarray(terrain.transpose(1, 0, 2)[::-1])
    panel = cv2.resize(panel, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
    rows = panel.shape[0]

    def to_px(xy) -> np.ndarray:
        xy = np.atleast_2d(np.asarray(xy, dtype=np.float64))
        col = ((xy[:, 0] - ox) / res - lo[0]) * scale
        row = rows - ((xy[:, 1] - oy) / res - lo[1]) * scale
        return np.stack([col, row], axis=1).round().astype(np.int32)

    radius = max(3, int(1.0 / res * scale))  # the 1 m success radius
    cv2.circle(panel, tuple(to_px(first["goal"][:2])[0]), radius, (230, 30, 30), 2, cv2.LINE_AA)
    for record, colour in zip(records.values(), TRAIL_COLOURS, strict=False):
        trail = to_px(record["trail_xy"])
        cv2.polylines(panel, [trail], False, colour, 3, cv2.LINE_AA)
        if record["outcome"] == "collision":
            x, y = trail[-1]
            cv2.line(panel, (x - 9, y - 9), (x + 9, y + 9), colour, 3, cv2.LINE_AA)
            cv2.line(panel, (x - 9, y + 9), (x + 9, y - 9), colour, 3, cv2.LINE_AA)
    cv2.circle(panel, tuple(to_px(first["trail_xy"][0])[0]), 6, (255, 255, 255), -1, cv2.LINE_AA)
    legend = np.full((28 * len(records), panel.shape[1], 3), 255, np.uint8)
    for i, ((name, record), colour) in enumerate(zip(records.items(), TRAIL_COLOURS, strict=False)):
        cv2.line(legend, (8, 14 + 28 * i), (40, 14 + 28 * i), colour, 4)
        text = f"{name}: {record['outcome']}, {record['distance_driven_m']:.1f} m driven"
        cv2.putText(legend, text, (48, 19 + 28 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    return np.concatenate([legend, panel], axis=0)


def pick_world(seed_folder: str | Path) -> tuple[str, int, int]:
    """From a paper_effect.py seed folder: the D_AUG-trained checkpoint, and the episode seed and index of
    the first closed-loop world (``closed_loop/stage.json``) where the straight line collided and that
    policy succeeded."""
    folder = Path(seed_folder)
    record = json.loads((folder / "closed_loop" / "stage.json").read_text())["result"]
    line = record["methods"]["straight_line"]["outcomes"]
    limo = record["methods"]["limo_d_aug"]["outcomes"]
    for i, (a, b) in enumerate(zip(line, limo, strict=True)):
        if a == "collision" and b == "success":
            checkpoints = sorted(folder.glob("train_k*/stage.json"))
            trained = [json.loads(c.read_text()) for c in checkpoints]
            k = max(t["settings"]["k"] for t in trained)
            checkpoint = next(t["result"]["checkpoint"] for t in trained if t["settings"]["k"] == k)
            return checkpoint, record["start_seed"] + i, i
    raise ValueError(f"{folder}: no closed-loop episode where the straight line collided and D_AUG succeeded")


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
    parser.add_argument(
        "--picture", default=None, help="save the straight line and --picture-checkpoint on one world here"
    )
    parser.add_argument("--picture-checkpoint", default=None, help="a LiMo pretrained_model folder")
    parser.add_argument("--picture-seed", type=int, default=1000, help="the episode seed of that world")
    parser.add_argument("--picture-label", default="LiMo trained on D_AUG", help="the checkpoint's title")
    parser.add_argument("--picture-world-m", type=float, default=40.0, help="world side (paper_effect: 40)")
    parser.add_argument(
        "--picture-from",
        default=None,
        help="a paper_effect.py seed folder: its D_AUG checkpoint and the first closed-loop world where the "
        "straight line collided and that policy succeeded (sets --picture-checkpoint and --picture-seed)",
    )
    parser.add_argument("--picture-scale", type=int, default=3, help="enlargement of the picture's frames")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    if args.picture_from:
        args.picture_checkpoint, args.picture_seed, index = pick_world(args.picture_from)
        print(f"picture world: closed-loop episode {index} of {args.picture_from} (seed {args.picture_seed})")
    if args.picture and not args.picture_checkpoint:
        parser.error("--picture needs --picture-checkpoint (a LiMo pretrained_model folder)")

    from lerobot_limo.baselines.configuration_limo_planner import LimoPlannerConfig
    from lerobot_limo.baselines.configuration_limo_straight_line import LimoStraightLineConfig
    from lerobot_limo.baselines.modeling_limo_planner import LimoPlannerPolicy
    from lerobot_limo.baselines.modeling_limo_straight_line import LimoStraightLinePolicy
    from lerobot_limo.planning import PlannerConfig

    if args.frame:
        save_frame(args.frame, args.seed)
    if args.picture:
        config = LimoNavConfig(
            difficulty="mixed",
            image_height=args.image[0],
            image_width=args.image[1],
            world_size_m=args.picture_world_m,
        )
        outcomes = save_comparison(
            args.picture,
            args.picture_checkpoint,
            args.picture_seed,
            config,
            args.picture_label,
            scale=args.picture_scale,
        )
        print(
            f"picture {args.picture} (episode seed {args.picture_seed}): {json.dumps(outcomes)}", flush=True
        )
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
