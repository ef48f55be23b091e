"""Can the policy's backbone learn from a dataset's images where the obstacles are? (issue 19's probe)

LiMo must see an obstacle in its image to plan around it. This probe asks that question alone, without
paths or goals: an encoder reads a frame's front image and the obstacle-map head of
``--policy.obstacle_map_loss_weight`` (lerobot_limo/modeling_limo.py `ObstacleMapHead`) predicts which cells of
a coarse grid ahead of the robot hold an obstacle of the frame's own elevation map (the planner's obstacle
cells, lerobot_limo/obstacle_loss.py `ObstacleMapTarget`). It trains on some episodes of a LiMo dataset and
reports, on held-out episodes, the class-balanced cross-entropy and the intersection over union of the
predicted obstacle cells (all of the grid, and the cells within 2 m ahead), against the best a predictor
can do without the image: each cell's obstacle frequency over the training frames.

Encoders: ``limo`` is the small network of limo-demo and paper_effect.py (a random 4-layer width-96 DINOv2,
`lerobot_limo.small_network.SmallNetworkConfig`); ``cnn`` is a plain 4-layer convolutional reference of
similar width (convolutions know that neighbouring pixels belong together, a ViT from scratch must learn it).
The ablations of issue 19 that multiply a training step's cost are options here, where they cost minutes:
``--image_size`` (the images are resized to it), ``--backbone_hidden_size`` / ``--backbone_num_layers`` /
``--backbone_num_heads`` (the small DINOv2's width and depth) and ``--cameras front left right`` (the three
views' tokens side by side, as LimoNet.encode does; benchmarks/obstacle_probe_dataset.py builds a dataset with
them).

    # the 4000-step run's seed 0 dataset (3 training missions + 1 held-out, 716 frames, benchmarks/RESULTS.md)
    PYTHONPATH=. .venv/bin/python benchmarks/obstacle_probe.py --repo_id=local/paper_effect \\
        --root=/tmp/train/pe4000/seed_0/convert/dataset --test_episodes 3 --steps=2000 \\
        --output_dir=outputs/obstacle_probe
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import time
from dataclasses import asdict
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

NEAR_M = 2.0  # the cells that matter most: what the next two metres of a path run through


def load_frames(
    repo_id: str,
    root: Path,
    block: int,
    image_hw: tuple[int, int],
    progress: bool,
    cameras: tuple[str, ...] = ("front",),
):
    """Images (N, V, 3, H, W) uint8 of the V ``cameras`` (a quarter of float's memory: three cameras at
    224 x 336 are 1.4 GB for 2000 frames), obstacle-map targets (N, rows, cols) float and episode indices (N,).

    Reads one episode at a time and decodes only the chosen cameras' videos, each in one forward pass: going
    through ``dataset[i]`` decodes every stored camera and seeks again for every frame."""
    import numpy as np
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.datasets.video_utils import decode_video_frames
    from tqdm import tqdm

    from lerobot_limo.dataset_schema import ELEVATION_KEY, image_key
    from lerobot_limo.obstacle_loss import ObstacleMapTarget
    from lerobot_limo.video_backend import video_backend

    backend = video_backend()
    dataset = LeRobotDataset(repo_id, root=root, video_backend=backend)
    meta = dataset.meta
    if ELEVATION_KEY not in meta.features:
        raise SystemExit(f"{root}: the dataset has no {ELEVATION_KEY!r}; the probe's targets come from it")
    if missing := [c for c in cameras if image_key(c) not in meta.features]:
        stored = sorted(k for k in meta.features if k.startswith("observation.images."))
        raise SystemExit(f"--cameras: {root} has no images of {missing} (it stores {stored})")
    targets_of = ObstacleMapTarget(block)  # map cells per grid cell (LimoConfig.obstacle_map_grid)
    table = dataset.hf_dataset
    episode_of_row = np.asarray(table["episode_index"])
    timestamp_of_row = np.asarray(table["timestamp"])

    def column(key: str, rows: list[int]) -> torch.Tensor:  # one column: a row would convert them all
        return torch.stack(table.select_columns([key])[rows][key])

    def views_of(episode: int, rows: list[int], key: str) -> torch.Tensor:
        if key not in meta.video_keys:  # stored as images in the parquet files
            return column(key, rows).float()
        start = meta.episodes[episode][f"videos/{key}/from_timestamp"]
        timestamps = [start + float(t) for t in timestamp_of_row[rows]]
        path = root / meta.get_video_file_path(episode, key)
        return decode_video_frames(path, timestamps, dataset.tolerance_s, backend)

    images, targets, episodes = [], [], []
    for episode in tqdm(sorted(set(episode_of_row.tolist())), desc="episodes", disable=not progress):
        rows = np.flatnonzero(episode_of_row == episode).tolist()
        views = torch.stack(
            [views_of(episode, rows, image_key(c)) for c in cameras], dim=1
        )  # (T, V, 3, h, w)
        for start in range(0, len(rows), 64):  # float copies of a few frames at a time
            chunk = views[start : start + 64].float()
            if tuple(chunk.shape[-2:]) != image_hw:
                # antialias: a downsized image keeps what a camera of that resolution would see
                t, v = chunk.shape[:2]
                chunk = F.interpolate(
                    chunk.flatten(0, 1), size=image_hw, mode="bilinear", align_corners=False, antialias=True
                ).unflatten(0, (t, v))
            images.append((chunk * 255).round().clamp(0, 255).to(torch.uint8))
        targets.append(targets_of(column(ELEVATION_KEY, rows)))
        episodes.append(torch.full((len(rows),), episode))
    return torch.cat(images), torch.cat(targets), torch.cat(episodes)


class ConvEncoder(nn.Module):
    """A 4-layer CNN (stride 16) with learned position and view embeddings: images (B, V, 3, H, W) -> tokens
    (B, V * N, dim)."""

    def __init__(self, dim: int, image_hw: tuple[int, int], views: int = 1):
        super().__init__()
        self.layers = nn.Sequential(
            nn.Conv2d(3, 32, 5, 2, 2), nn.ReLU(),
            nn.Conv2d(32, 64, 3, 2, 1), nn.ReLU(),
            nn.Conv2d(64, dim, 3, 2, 1), nn.ReLU(),
            nn.Conv2d(dim, dim, 3, 2, 1),
        )  # fmt: skip
        grid = [math.ceil(s / 16) for s in image_hw]
        self.position = nn.Parameter(torch.zeros(1, dim, *grid))
        self.view = nn.Parameter(torch.zeros(views, 1, dim))

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        batch, views = images.shape[:2]
        tokens = (self.layers(images.flatten(0, 1)) + self.position).flatten(2).transpose(1, 2)
        return (tokens.unflatten(0, (batch, views)) + self.view[:views]).flatten(1, 2)


def network_config(args: argparse.Namespace, cell_m: float | None = None):
    """The probe's LimoConfig: the small network with the command's size, image and camera options."""
    from lerobot_limo.configuration_limo import LimoConfig
    from lerobot_limo.small_network import SmallNetworkConfig

    small = asdict(SmallNetworkConfig())
    for name in ("backbone_hidden_size", "backbone_num_layers", "backbone_num_heads"):
        small[name] = getattr(args, name) or small[name]
    small["image_size"] = tuple(args.image_size or small["image_size"])
    return LimoConfig(
        **small,
        cameras=tuple(args.cameras),
        obstacle_map_loss_weight=1.0,
        obstacle_map_cell_m=args.cell_m if cell_m is None else cell_m,
    )


def make_probe(encoder: str, config) -> tuple[nn.Module, nn.Module]:
    """(encoder: images (B, V, 3, H, W) -> tokens, head: tokens -> logits (B, rows, cols)) for ``config``."""
    from lerobot_limo.modeling_limo import LimoNet, ObstacleMapHead

    if encoder == "limo":
        net = LimoNet(config)
        net.backbone.requires_grad_(True)  # random weights are trained, as lerobot-train does
        mask_token = getattr(net.backbone.dinov2.embeddings, "mask_token", None)
        if mask_token is not None:  # never masked, never trained (as LimoPolicy)
            mask_token.requires_grad_(False)

        class LimoEncoder(nn.Module):
            def __init__(self):
                super().__init__()
                self.net = net

            def forward(self, images):
                return self.net.encode(images)

        head = net.obstacle_head
        net.obstacle_head = None  # the head is returned on its own
        return LimoEncoder(), head
    if encoder == "cnn":
        dim = config.backbone_hidden_size
        return ConvEncoder(dim, config.image_size, len(config.cameras)), ObstacleMapHead(
            dim, config.n_heads, config.obstacle_map_grid[:2]
        )
    raise SystemExit(f"--encoders: unknown encoder {encoder!r}; expected limo or cnn")


def balanced_bce(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """The head's training loss in LimoPolicy.forward, over all frames."""
    from lerobot_limo.obstacle_loss import balanced_obstacle_bce

    return balanced_obstacle_bce(logits, target).mean()


def scores(logits: torch.Tensor, target: torch.Tensor, near_rows: int) -> dict:
    predicted, actual = logits > 0, target > 0

    def iou(p, a):
        union = (p | a).sum().item()
        return (p & a).sum().item() / union if union else float("nan")

    return {
        "bce": balanced_bce(logits, target).item(),
        "iou": iou(predicted, actual),
        "iou_near": iou(predicted[:, :near_rows], actual[:, :near_rows]),
        "predicted_obstacle_share": predicted.float().mean().item(),
    }


def prior_logits(train_targets: torch.Tensor, n: int) -> torch.Tensor:
    """Each cell's training frequency as the balanced loss' best constant logit: no image needed."""
    from lerobot_limo.obstacle_loss import obstacle_pos_weight

    frequency = train_targets.mean(0).clamp(1e-4, 1 - 1e-4)
    pos_weight = obstacle_pos_weight(train_targets)
    return torch.log(pos_weight * frequency / (1 - frequency)).expand(n, -1, -1)


def as_float(images: torch.Tensor) -> torch.Tensor:
    return images.float() / 255


def train_probe(encoder_name, images, targets, train_idx, test_idx, args, near_rows, config) -> list[dict]:
    torch.manual_seed(args.seed)
    encoder, head = make_probe(encoder_name, config)
    params = [p for p in list(encoder.parameters()) + list(head.parameters()) if p.requires_grad]
    optimiser = torch.optim.AdamW(params, lr=args.learning_rate)
    generator = torch.Generator().manual_seed(args.seed)
    curve, start = [], time.perf_counter()

    def evaluate(step, train_loss):
        encoder.eval(), head.eval()
        with torch.no_grad():
            logits = torch.cat([head(encoder(as_float(images[b]))) for b in test_idx.split(64)])
        encoder.train(), head.train()
        row = {"step": step, "train_bce": train_loss, **scores(logits, targets[test_idx], near_rows)}
        row["seconds"] = time.perf_counter() - start
        curve.append(row)
        print(
            f"{encoder_name} step {step}: held-out bce {row['bce']:.3f} iou {row['iou']:.3f} "
            f"(near {row['iou_near']:.3f}), train bce {train_loss:.3f}, {row['seconds']:.0f} s",
            flush=True,
        )

    recent = []
    evaluate(0, float("nan"))
    for step in range(1, args.steps + 1):
        batch = train_idx[torch.randint(len(train_idx), (args.batch_size,), generator=generator)]
        loss = balanced_bce(head(encoder(as_float(images[batch]))), targets[batch])
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        recent = [*recent[-(args.eval_every - 1) :], loss.item()]
        if step % args.eval_every == 0 or step == args.steps:
            evaluate(step, sum(recent) / len(recent))
    return curve


def plot(curves: dict, prior: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for name, curve in curves.items():
        steps = [r["step"] for r in curve]
        (line,) = axes[0].plot(steps, [r["bce"] for r in curve], label=f"{name}: held out")
        axes[0].plot(
            steps, [r["train_bce"] for r in curve], ls=":", color=line.get_color(), label=f"{name}: train"
        )
        axes[1].plot(steps, [r["iou"] for r in curve], color=line.get_color(), label=f"{name}: all cells")
        axes[1].plot(
            steps, [r["iou_near"] for r in curve], ls="--", color=line.get_color(), label=f"{name}: < 2 m"
        )
    for ax, key in ((axes[0], "bce"), (axes[1], "iou")):
        ax.axhline(prior[key], color="grey", ls="-.", label="per-cell prior (no image)")
        ax.set_xlabel("training step")
        ax.legend(fontsize=7)
    axes[0].set_ylabel("balanced cross-entropy")
    axes[1].set_ylabel("IoU of predicted obstacle cells")
    fig.suptitle("Where are the obstacles? The obstacle-map head on held-out frames")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run_name(report: dict, encoder: str) -> str:
    """A run's line label from what its network options were (the reports of issue 19's ablations)."""
    net = report.get("network", {})
    cameras = "+".join(net.get("cameras", ["front"]))
    size = "x".join(str(v) for v in net.get("image_size", []))
    width, depth = net.get("backbone_hidden_size", "?"), net.get("backbone_num_layers", "?")
    return f"{encoder}, {cameras}, {size}, width {width} depth {depth}"


def compare(paths: list[Path], out: Path) -> dict:
    """One figure of several probe runs on the same held-out frames; refuses runs that held out others."""
    reports = []
    for path in paths:
        try:
            reports.append(json.loads(path.read_text()))
        except (OSError, ValueError) as e:
            raise SystemExit(f"--compare: {path} is not a readable report.json ({e})") from None
    frames = {json.dumps(r["frames"], sort_keys=True) for r in reports}
    if len(frames) > 1:
        raise SystemExit("--compare: the reports held out different frames; their curves do not compare")
    curves = {run_name(r, enc): curve for r in reports for enc, curve in r["curves"].items()}
    out.mkdir(parents=True, exist_ok=True)
    plot(curves, reports[0]["prior"], out / "compare.png")
    print(f"picture: {out / 'compare.png'}")
    return curves


def test_split(root: Path) -> list[int]:
    """The episodes of the dataset's ``test`` split (meta/limo.json, limo-convert's --split_file), or []."""
    meta = root / "meta" / "limo.json"
    if not meta.is_file():
        return []
    return sorted(
        e["episode_index"]
        for e in json.loads(meta.read_text()).get("episodes", [])
        if e.get("split") == "test"
    )


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--repo_id", default="local/limo", help="dataset repo id (with --root: read from there)"
    )
    parser.add_argument(
        "--root", type=Path, default=None, help="local LiMo dataset with observation.elevation (required)"
    )
    parser.add_argument(
        "--compare", type=Path, nargs="+", default=None, metavar="REPORT",
        help="instead of training: draw the curves of these report.json files (same held-out frames) into "
        "<output_dir>/compare.png, one line per run, named by its network options",
    )  # fmt: skip
    parser.add_argument(
        "--test_episodes",
        type=int,
        nargs="+",
        default=None,
        help="held out (default: the dataset's test split in meta/limo.json, else the last episode)",
    )
    parser.add_argument("--train_episodes", type=int, nargs="+", default=None, help="default: all the others")
    parser.add_argument("--encoders", nargs="+", default=["limo", "cnn"], help="limo and/or cnn")
    parser.add_argument("--steps", type=int, default=2000, help="training steps per encoder")
    parser.add_argument("--batch_size", type=int, default=8, help="frames per step (paper_effect's batch)")
    parser.add_argument("--learning_rate", type=float, default=1e-3, help="AdamW, constant")
    parser.add_argument("--eval_every", type=int, default=200, help="steps between held-out evaluations")
    parser.add_argument("--cell_m", type=float, default=0.4, help="the head's grid cells (m)")
    parser.add_argument(
        "--cameras", nargs="+", default=["front"], help="views fed to the encoder: front, or front left right"
    )
    parser.add_argument(
        "--image_size", type=int, nargs=2, default=None, metavar=("H", "W"),
        help="images resized to H x W, multiples of the patch (default: the small network's 112 168)",
    )  # fmt: skip
    for name, what in (("hidden_size", "width"), ("num_layers", "depth"), ("num_heads", "attention heads")):
        parser.add_argument(
            f"--backbone_{name}", type=int, default=None, help=f"the small DINOv2's {what} (default: its own)"
        )
    parser.add_argument("--seed", type=int, default=0, help="initialisation and batch order")
    parser.add_argument(
        "--output_dir", type=Path, default=Path("outputs/obstacle_probe"), help="report.json, probe.png"
    )
    parser.add_argument(
        "--progress", action=argparse.BooleanOptionalAction, default=True, help="progress bar"
    )
    args = parser.parse_args(argv)
    if args.root is None and args.compare is None:
        parser.error("--root is required (or --compare REPORT ...)")
    for name in ("steps", "batch_size", "eval_every"):
        if getattr(args, name) < 1:
            parser.error(f"--{name} must be >= 1, got {getattr(args, name)}")
    return args


def main(argv=None) -> dict:
    args = parse_args(argv)
    if args.compare:
        return compare(args.compare, args.output_dir)
    # First with the default cells, so the error names the flags that caused it: the network's, then --cell_m.
    try:
        network_config(args, cell_m=0.4)
    except ValueError as e:  # a bad --cameras, --image_size or backbone size
        raise SystemExit(f"network options: {e}") from None
    try:
        config = network_config(args)
    except ValueError as e:
        raise SystemExit(f"--cell_m: {e}") from None
    rows, cols, block = config.obstacle_map_grid
    images, targets, episodes = load_frames(
        args.repo_id, args.root, block, config.image_size, args.progress, config.cameras
    )
    known = sorted(set(episodes.tolist()))
    test = args.test_episodes or test_split(args.root) or known[-1:]
    train = args.train_episodes or [e for e in known if e not in test]
    for name, chosen in (("--test_episodes", test), ("--train_episodes", train)):
        if missing := sorted(set(chosen) - set(known)):
            raise SystemExit(f"{name}: episodes {missing} are not in the dataset (it has {known})")
    if set(test) & set(train) or not train:
        raise SystemExit(
            f"--train_episodes {train} and --test_episodes {test} must be disjoint and non-empty"
        )
    train_idx = torch.nonzero(torch.isin(episodes, torch.tensor(train))).squeeze(1)
    test_idx = torch.nonzero(torch.isin(episodes, torch.tensor(test))).squeeze(1)
    near_rows = max(1, round(NEAR_M / args.cell_m))
    prior = scores(prior_logits(targets[train_idx], len(test_idx)), targets[test_idx], near_rows)
    print(
        f"{len(train_idx)} training / {len(test_idx)} held-out frames, grid {rows} x {cols} of {args.cell_m} m, "
        f"obstacle share {targets[test_idx].mean():.3f}; per-cell prior: bce {prior['bce']:.3f} "
        f"iou {prior['iou']:.3f} (near {prior['iou_near']:.3f})",
        flush=True,
    )
    curves = {
        name: train_probe(name, images, targets, train_idx, test_idx, args, near_rows, config)
        for name in args.encoders
    }
    report = {
        "args": {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()},
        "machine": {"cpu": platform.processor() or platform.machine(), "threads": torch.get_num_threads(),
                    "cores": os.cpu_count()},
        "frames": {"train": len(train_idx), "test": len(test_idx), "train_episodes": train, "test_episodes": test},
        "grid": {"rows": rows, "cols": cols, "cell_m": args.cell_m, "block": block},
        "network": {"cameras": list(config.cameras), "image_size": list(config.image_size),
                    "backbone_hidden_size": config.backbone_hidden_size,
                    "backbone_num_layers": config.backbone_num_layers,
                    "backbone_num_heads": config.backbone_num_heads},
        "prior": prior,
        "curves": curves,
    }  # fmt: skip
    args.output_dir.mkdir(parents=True, exist_ok=True)
    (args.output_dir / "report.json").write_text(json.dumps(report, indent=1))
    plot(curves, prior, args.output_dir / "probe.png")
    print("| encoder | held-out bce | IoU | IoU < 2 m | train bce |\n|---|---|---|---|---|")
    print(
        f"| per-cell prior (no image) | {prior['bce']:.3f} | {prior['iou']:.3f} | {prior['iou_near']:.3f} | - |"
    )
    for name, curve in curves.items():
        last = curve[-1]
        print(
            f"| {name} ({last['step']} steps, {last['seconds']:.0f} s) | {last['bce']:.3f} | {last['iou']:.3f} "
            f"| {last['iou_near']:.3f} | {last['train_bce']:.3f} |"
        )
    print(f"report: {args.output_dir / 'report.json'}, picture: {args.output_dir / 'probe.png'}")
    return report


if __name__ == "__main__":
    main()
