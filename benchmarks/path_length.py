"""Why trained LiMo paths are long: path shape of predictions and labels, before and after the training fix.

Trains the small LiMo of ``limo-demo`` in this process (AdamW + one-cycle, LiMo's preset, on frames decoded
once) on the train split of a LiMo dataset made by ``limo-demo`` (or benchmarks/paper_effect.py), once per
variant, and measures on the held-out frames, per goal source (teleop, geometric), with collisions and
geodesic distances on the synthetic worlds' true heightfields:

- success, SPL and collisions (all goals, no oracle filter);
- length / geodesic start-to-goal distance on successes (1.0 = no detour);
- jitter: mean norm of the xy second differences of the waypoints (cm; a smooth path has ~0);
- heading error: mean |yaw - direction of travel| over moving segments;
- the same statistics of the dataset labels (recorded teleop paths, MPPI paths) and of the straight line.

Variants (``--variants``, ``+``-joined options): ``before`` = the paper's plain L2 loss and nn.Embedding's
N(0, 1) time embedding (LiMo before the fix), ``after`` = the current defaults (sinusoidal time-embedding
start, waypoint-step loss term of weight 10); ``xN`` multiplies the steps; ``velW`` sets the step-loss
weight; ``randtime`` keeps the N(0, 1) start.

    PYTHONPATH=. python benchmarks/path_length.py --demo_dir=outputs/demo --variants before after \\
        --sources teleop --steps 400
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from lerobot_limo import dataset_schema as schema
from lerobot_limo import metrics


def load_split(dataset, meta: dict, split: str, ground_truth: dict[str, Path]):
    """All frames of ``split``: images, goals, sources, labels and true-heightfield maps, batched."""
    from lerobot_limo.gridmap import robot_centric_crop
    from lerobot_limo.sim.ground_truth import load_ground_truth

    worlds = {}
    image_key = dataset.meta.camera_keys[0]
    out = {k: [] for k in ("image", "goal", "source", "label", "elevation")}
    episodes = [e for e in meta["episodes"] if e["split"] == split]
    ep_col = np.asarray(dataset.hf_dataset["episode_index"])
    for e in episodes:
        mission = e["mission"]
        if mission not in worlds:
            worlds[mission] = load_ground_truth(ground_truth[mission]).world
        for i in np.flatnonzero(ep_col == e["episode_index"]):
            item = dataset[int(i)]
            out["image"].append(item[image_key])
            out["goal"].append(item[schema.GOAL_KEY])
            out["source"].append(item[schema.GOAL_SOURCE_KEY].long())
            out["label"].append(item[schema.ACTION_KEY])
            out["elevation"].append(
                torch.from_numpy(robot_centric_crop(worlds[mission], item[schema.STATE_KEY].numpy()))
            )
    batch = {k: torch.stack(v).float() for k, v in out.items()}
    batch["source"] = batch["source"].long()
    return image_key, batch


def straight_line_paths(goals: torch.Tensor, max_length_m: float = 5.0) -> torch.Tensor:
    """The paper's straight-line baseline: 50 even steps towards the goal, capped at 5 m, facing it."""
    xy = goals[:, :2]
    dist = xy.norm(dim=-1, keepdim=True)
    end = xy * (dist.clamp(max=max_length_m) / dist.clamp_min(1e-9))
    t = torch.arange(1, schema.NUM_WAYPOINTS + 1, dtype=goals.dtype) / schema.NUM_WAYPOINTS
    yaw = torch.atan2(xy[:, 1], xy[:, 0])[:, None, None].expand(-1, schema.NUM_WAYPOINTS, 1)
    return torch.cat([t[None, :, None] * end[:, None], yaw], dim=-1)


def path_stats(paths, goals, obstacle, field, resolution) -> dict:
    """Success/SPL/collision and shape statistics of ``paths (P, 50, 3)`` to ``goals (P, 3)``."""
    p = len(goals)
    origin = torch.zeros(p, 2)
    xy = torch.cat([origin[:, None], paths[..., :2]], dim=1)
    seg = xy[:, 1:] - xy[:, :-1]
    length = seg.norm(dim=-1).sum(-1)
    shortest = metrics.geodesic_distance_to_goal(field, origin[:, None], goals[:, :2], resolution)[:, 0]
    final = metrics.geodesic_distance_to_goal(field, paths[:, -1:, :2], goals[:, :2], resolution)[:, 0]
    collided = metrics.collision_mask(paths, obstacle, resolution)
    success = metrics.success_mask(final, collided, 1.0)
    spl = metrics.spl_terms(success, shortest, length)
    jitter = (xy[:, 2:] - 2 * xy[:, 1:-1] + xy[:, :-2]).norm(dim=-1).mean(-1)
    travel = torch.atan2(seg[..., 1], seg[..., 0])
    heading = torch.remainder(travel - paths[..., 2] + torch.pi, 2 * torch.pi) - torch.pi
    moving = seg.norm(dim=-1) > 0.02
    heading = (heading.abs() * moving).sum(-1) / moving.sum(-1).clamp(min=1)
    ratio = length[success] / shortest[success].clamp_min(1e-3)
    return {
        "n": p,
        "success_pct": 100 * success.float().mean().item(),
        "spl_pct": 100 * spl.mean().item(),
        "collision_pct": 100 * collided.float().mean().item(),
        "length_over_geodesic": ratio.mean().item() if ratio.numel() else float("nan"),
        "jitter_cm": 100 * jitter.mean().item(),
        "heading_error_rad": heading.mean().item(),
        "final_distance_m": final.mean().item(),
    }


def train_variant(
    config, preprocessor, train, image_key, variant: str, steps: int, batch_size: int, lr: float, seed
):
    from lerobot_limo.modeling_limo import LimoPolicy

    opts = variant.split("+")
    config.path_velocity_loss_weight = 10.0
    randtime = False
    for o in opts:
        if o == "before":
            config.path_velocity_loss_weight, randtime = 0.0, True
        elif o == "randtime":
            randtime = True
        elif o.startswith("vel"):
            config.path_velocity_loss_weight = float(o[3:])
        elif o.startswith("x"):
            steps = int(steps * float(o[1:]))
        elif o != "after":
            raise ValueError(f"unknown variant option {o!r}")
    torch.manual_seed(seed)
    policy = LimoPolicy(config)
    if randtime:
        torch.nn.init.normal_(policy.model.time_embed.weight)
    optimizer = torch.optim.AdamW(
        policy.get_optim_params(), lr=lr, weight_decay=config.optimizer_weight_decay
    )
    schedule = torch.optim.lr_scheduler.OneCycleLR(
        optimizer,
        max_lr=lr,
        total_steps=steps,
        pct_start=config.scheduler_pct_start,
        div_factor=config.scheduler_div_factor,
        final_div_factor=config.scheduler_final_div_factor,
    )
    gen = torch.Generator().manual_seed(seed)
    n = len(train["goal"])
    order, pos, losses = torch.randperm(n, generator=gen), 0, []
    policy.train()
    for _ in range(steps):
        if pos + batch_size > n:
            order, pos = torch.randperm(n, generator=gen), 0
        idx = order[pos : pos + batch_size]
        pos += batch_size
        batch = preprocessor(
            {
                image_key: train["image"][idx],
                schema.GOAL_KEY: train["goal"][idx],
                schema.GOAL_SOURCE_KEY: train["source"][idx],
                schema.ACTION_KEY: train["label"][idx],
            }
        )
        loss, logs = policy.forward(batch)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        schedule.step()
        losses.append(logs.get("loss_teleop", float(loss)))
    return policy.eval(), steps, float(np.mean(losses[-20:]))


@torch.no_grad()
def predict(policy, preprocessor, postprocessor, test, image_key, batch_size: int = 16) -> torch.Tensor:
    out = []
    goals = torch.nan_to_num(test["goal"])
    for lo in range(0, len(goals), batch_size):
        obs = preprocessor(
            {image_key: test["image"][lo : lo + batch_size], schema.GOAL_KEY: goals[lo : lo + batch_size]}
        )
        out.append(postprocessor(policy.predict_goal_set(obs)).float())
    return torch.cat(out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--demo_dir", type=Path, default=Path("outputs/demo"), help="a limo-demo output folder"
    )
    parser.add_argument("--variants", nargs="+", default=["before", "after"])
    parser.add_argument("--sources", default="teleop", help="train_goal_sources, comma separated")
    parser.add_argument("--steps", type=int, default=400)
    parser.add_argument("--batch_size", type=int, default=8)
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--output", type=Path, default=None, help="JSON lines of the results")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_limo.configuration_limo import LimoConfig
    from lerobot_limo.planning import PlannerConfig, goal_distance_field, prepare_maps

    demo = args.demo_dir
    root = demo / "dataset"
    meta = json.loads((root / "meta" / "limo.json").read_text())
    ground_truth = {p.stem: p for p in (demo / "synthetic" / "ground_truth").glob("*.npz")}
    dataset = LeRobotDataset(meta.get("repo_id", "local/limo_demo"), root=root)
    image_key, train = load_split(dataset, meta, "train", ground_truth)
    _, test = load_split(dataset, meta, "test", ground_truth)
    checkpoint = next(demo.glob("train_*/checkpoints/last/pretrained_model"))
    planner = PlannerConfig()
    maps = prepare_maps(test["elevation"], planner)
    f, g = test["source"].shape
    frame_of = torch.arange(f)[:, None].expand(f, g)

    def report(name: str, paths: torch.Tensor, extra: dict) -> dict:
        row = {"method": name, **extra}
        for source, label in ((schema.SOURCE_TELEOP, "teleop"), (schema.SOURCE_GEOMETRIC, "geometric")):
            keep = test["source"] == source
            if not keep.any():
                continue
            goals, mi = test["goal"][keep], frame_of[keep]
            field = goal_distance_field(
                maps.gdf_obstacle[mi], goals[:, :2], torch.zeros(len(goals), 2), planner
            ).field
            row[label] = path_stats(paths[keep], goals, maps.obstacle[mi], field, planner.map_resolution_m)
        print(json.dumps(row), flush=True)
        if args.output:
            with args.output.open("a") as fh:
                fh.write(json.dumps(row) + "\n")
        return row

    report("dataset labels", test["label"], {})
    report(
        "straight line", straight_line_paths(torch.nan_to_num(test["goal"]).view(-1, 3)).view(f, g, -1, 3), {}
    )
    for variant in args.variants:
        config = LimoConfig.from_pretrained(checkpoint)
        config.pretrained_backbone = ""
        config.train_goal_sources = tuple(args.sources.split(","))
        pre, post = make_pre_post_processors(config, pretrained_path=str(checkpoint))
        start = time.perf_counter()
        policy, steps, loss = train_variant(
            config, pre, train, image_key, variant, args.steps, args.batch_size, args.lr, args.seed
        )
        paths = predict(policy, pre, post, test, image_key)
        report(
            f"LiMo {variant}",
            paths,
            {
                "sources": args.sources,
                "steps": steps,
                "train_s": round(time.perf_counter() - start),
                "last_l2": loss,
            },
        )


if __name__ == "__main__":
    main()
