"""Where a lerobot-train step's time goes on a CPU, and training samples/s in fp32 and bf16 side by side.

The step is lerobot-train's own (lerobot/scripts/lerobot_train.py, 0.6.1): a batch from a torch DataLoader
over the LeRobotDataset (video decoding happens here), the LiMo preprocessor, ``policy.forward`` under the
autocast Accelerate uses for ``--policy.use_amp=true`` (bf16 on a CPU), backward, gradient clipping and the
AdamW step. Each stage is timed separately; the forward pass is split into the backbone (DINOv2) and the
rest (goal tokens, decoder, loss) with forward hooks. fp32 and bf16 run round-robin on the same batches,
so load from other processes hits both alike; medians per stage.

bf16 is timed as bf16 also on a CPU that only emulates it (``LIMO_CPU_BF16=force``; plain use_amp falls
back to fp32 there, lerobot_limo/cpu_features.py), and the report names the CPU's bf16 flags.

    # a dataset to train on: a few synthetic missions converted with planner goals (about 3 minutes)
    .venv/bin/limo-synth --output_dir=/tmp/tt/synth --missions=2 --duration_s=40 --image_height=240 \\
        --image_width=360 --camera_rate_hz=3 --elevation_rate_hz=5
    .venv/bin/limo-convert --source.type=grandtour_bags --source.path=/tmp/tt/synth/bags \\
        --repo_id=local/tt --root=/tmp/tt/dataset --geometric.goals_per_frame=4 \\
        --writer.image_height=112 --writer.image_width=168 --writer.fps=3
    PYTHONPATH=. .venv/bin/python benchmarks/train_throughput.py --root=/tmp/tt/dataset --network=small
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
from collections import defaultdict
from contextlib import nullcontext
from pathlib import Path

os.environ.setdefault("LIMO_CPU_BF16", "force")  # time bf16 itself, also where it is emulated

import torch  # noqa: E402

STAGES = ("data", "preprocess", "forward: backbone", "forward: decoder + loss", "backward", "optimizer")


def small_network() -> dict:
    """The demo's small network (random DINOv2-shaped backbone), as limo-demo trains it."""
    from dataclasses import asdict

    from lerobot_limo.pipeline.demo import DemoPolicyConfig

    return asdict(DemoPolicyConfig())


def build(root: Path, network: str, batch_size: int, num_workers: int):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_pre_post_processors
    from lerobot.utils.feature_utils import dataset_to_policy_features

    from lerobot_limo.configuration_limo import LimoConfig
    from lerobot_limo.modeling_limo import LimoPolicy
    from lerobot_limo.video_backend import video_backend

    dataset = LeRobotDataset("local/train_throughput", root=root, video_backend=video_backend())
    features = dataset_to_policy_features(dataset.meta.features)
    inputs = {k: f for k, f in features.items() if k != "action"}
    outputs = {"action": features["action"]}
    overrides = small_network() if network == "small" else {"pretrained_backbone": ""}
    config = LimoConfig(device="cpu", input_features=inputs, output_features=outputs, **overrides)
    policy = LimoPolicy(config).train()
    preprocessor, _ = make_pre_post_processors(config, dataset_stats=dataset.meta.stats)
    loader = torch.utils.data.DataLoader(
        dataset, batch_size=batch_size, shuffle=True, num_workers=num_workers, drop_last=True
    )
    optimizer = torch.optim.AdamW(policy.get_optim_params(), lr=config.optimizer_lr)
    return dataset, policy, preprocessor, loader, optimizer


class BackboneTimer:
    """Forward time of the backbone, from hooks on its module."""

    def __init__(self, module: torch.nn.Module):
        self.seconds = 0.0
        self._start = 0.0
        module.register_forward_pre_hook(self._pre)
        module.register_forward_hook(self._post)

    def _pre(self, *_):
        self._start = time.perf_counter()

    def _post(self, *_):
        self.seconds += time.perf_counter() - self._start


def step(policy, preprocessor, batches, optimizer, bf16: bool, backbone: BackboneTimer) -> dict[str, float]:
    times = {}
    t0 = time.perf_counter()
    batch = next(batches)
    t1 = time.perf_counter()
    batch = preprocessor(batch)
    t2 = time.perf_counter()
    backbone.seconds = 0.0
    with torch.autocast("cpu", dtype=torch.bfloat16) if bf16 else nullcontext():
        loss, _ = policy.forward(batch)
    t3 = time.perf_counter()
    optimizer.zero_grad()
    loss.backward()
    t4 = time.perf_counter()
    torch.nn.utils.clip_grad_norm_(policy.parameters(), 1.0)
    optimizer.step()
    t5 = time.perf_counter()
    times["data"] = t1 - t0
    times["preprocess"] = t2 - t1
    times["forward: backbone"] = backbone.seconds
    times["forward: decoder + loss"] = (t3 - t2) - backbone.seconds
    times["backward"] = t4 - t3
    times["optimizer"] = t5 - t4
    return times


def endless(loader):
    while True:
        yield from loader


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--root", type=Path, required=True, help="a LiMo dataset (limo-convert's output)")
    parser.add_argument("--network", choices=("small", "default"), default="small", help="demo's or paper's")
    parser.add_argument("--batch_size", type=int, default=8)
    parser.add_argument("--num_workers", type=int, default=0, help="DataLoader workers (0: decode inline)")
    parser.add_argument("--steps", type=int, default=12, help="timed steps per precision")
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--threads", type=int, default=2, help="torch intra-op threads")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    from lerobot_limo.cpu_features import cpu_bf16_description

    dataset, policy, preprocessor, loader, optimizer = build(
        args.root, args.network, args.batch_size, args.num_workers
    )
    backbone = BackboneTimer(policy.model.backbone)
    batches = endless(loader)
    results: dict[str, dict[str, list[float]]] = {"fp32": defaultdict(list), "bf16": defaultdict(list)}
    for i in range(args.warmup + args.steps):
        for name in ("fp32", "bf16"):
            times = step(policy, preprocessor, batches, optimizer, name == "bf16", backbone)
            if i >= args.warmup:
                for stage, seconds in times.items():
                    results[name][stage].append(seconds)

    load = os.getloadavg()[0]
    params = sum(p.numel() for p in policy.parameters())
    trainable = sum(p.numel() for p in policy.get_optim_params())
    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, CPU bf16: "
        f"{cpu_bf16_description()}, torch {torch.__version__}, {args.threads} threads, 1-min load {load:.1f}; "
        f"network {args.network} ({params / 1e6:.2f} M parameters, {trainable / 1e6:.2f} M trained), "
        f"images {tuple(policy.config.image_size)}, batch {args.batch_size}, {args.num_workers} workers, "
        f"{len(dataset)} frames; {args.steps} steps per precision after {args.warmup} warm-up, round-robin, medians"
    )
    print("| stage | fp32 ms | bf16 ms | fp32 share | bf16 / fp32 |")
    print("|---|---|---|---|---|")
    medians = {n: {s: statistics.median(r[s]) * 1e3 for s in STAGES} for n, r in results.items()}
    total = {n: sum(m.values()) for n, m in medians.items()}
    for stage in STAGES:
        fp32, bf16 = medians["fp32"][stage], medians["bf16"][stage]
        ratio = f"{bf16 / fp32:.2f}" if fp32 > 0.05 else "-"
        print(f"| {stage} | {fp32:.1f} | {bf16:.1f} | {100 * fp32 / total['fp32']:.0f} % | {ratio} |")
    print(
        f"| **step** | **{total['fp32']:.1f}** | **{total['bf16']:.1f}** | 100 % | "
        f"**{total['bf16'] / total['fp32']:.2f}** |"
    )
    for name in ("fp32", "bf16"):
        print(f"{name}: {1e3 * args.batch_size / total[name]:.1f} training samples/s")


if __name__ == "__main__":
    main()
