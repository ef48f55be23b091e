"""Where a lerobot-train step's time goes on a CPU, and training samples/s in fp32 and bf16 side by side.

The step is lerobot-train's own (lerobot/scripts/lerobot_train.py, 0.6.1): a batch from a torch DataLoader
over the LeRobotDataset (video decoding happens here), the LiMo preprocessor, ``policy.forward`` under the
autocast Accelerate uses for ``--policy.use_amp=true`` (bf16 on a CPU), backward, gradient clipping and the
AdamW step. Each stage is timed separately; the forward pass is split into the backbone (DINOv2) and the
rest (goal tokens, decoder, loss) with forward hooks. Every case (precision x DataLoader workers) runs
round-robin, so load from other processes hits all alike; medians per stage. fp32 and bf16 share batches
of one loader.

bf16 is timed as bf16 also on a CPU that only emulates it (``LIMO_CPU_BF16=force``; plain use_amp falls
back to fp32 there, lerobot_limo/cpu_features.py), and the report names the CPU's bf16 flags.

    # a dataset to train on: a few synthetic missions converted with planner goals (about 3 minutes)
    .venv/bin/limo-synth --output_dir=/tmp/tt/synth --missions=2 --duration_s=40 --image_height=240 \\
        --image_width=360 --camera_rate_hz=3 --elevation_rate_hz=5
    .venv/bin/limo-convert --source.type=grandtour_bags --source.path=/tmp/tt/synth/bags \\
        --repo_id=local/tt --root=/tmp/tt/dataset --geometric.goals_per_frame=4 \\
        --writer.image_height=112 --writer.image_width=168 --writer.fps=3
    PYTHONPATH=. .venv/bin/python benchmarks/train_throughput.py --root=/tmp/tt/dataset --network=small \\
        --num_workers 0 1
    # the same dataset against lerobot-train's copy without the elevation maps, side by side
    PYTHONPATH=. .venv/bin/python benchmarks/train_throughput.py --root=/tmp/tt/dataset --network=small \
        --without_maps --precisions fp32
"""

from __future__ import annotations

import argparse
import atexit
import os
import platform
import shutil
import statistics
import time
from collections import defaultdict
from contextlib import nullcontext
from pathlib import Path

os.environ.setdefault("LIMO_CPU_BF16", "force")  # time bf16 itself, also where it is emulated

import torch  # noqa: E402

CLOCK = {"now": time.perf_counter}  # --cpu_time: time.process_time

STAGES = ("data", "preprocess", "forward: backbone", "forward: decoder + loss", "backward", "optimizer")


def small_network() -> dict:
    """The demo's small network (random DINOv2-shaped backbone), as limo-demo trains it."""
    from dataclasses import asdict

    from lerobot_limo.pipeline.demo import DemoPolicyConfig

    return asdict(DemoPolicyConfig())


class RandomFrames(torch.utils.data.Dataset):
    """Random frames in the dataset's layout (image, goal slots, their sources, target paths), for timing the
    network without a dataset (``--root`` left out): the data stage then costs nothing."""

    def __init__(self, config, num_frames: int, slots: int):
        self.config, self.num_frames, self.slots = config, num_frames, slots

    def __len__(self) -> int:
        return self.num_frames

    def __getitem__(self, index: int) -> dict:
        from lerobot_limo.dataset_schema import GOAL_KEY, GOAL_SOURCE_KEY

        gen = torch.Generator().manual_seed(index)
        sources = torch.ones(self.slots, dtype=torch.int64)
        sources[0] = 0  # the teleop slot, then geometric ones
        sample = {
            key: torch.rand(3, *self.config.image_size, generator=gen) for key in self.config.image_keys
        }
        sample[GOAL_KEY] = torch.randn(self.slots, 3, generator=gen) * 3
        sample[GOAL_SOURCE_KEY] = sources
        sample["action"] = torch.randn(self.slots, self.config.num_waypoints, 3, generator=gen)
        return sample


def build(
    root: Path | None, network: str, batch_size: int, workers: list[int], slots: int, view: Path | None
):
    from lerobot.configs import FeatureType, PolicyFeature
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_limo.configuration_limo import LimoConfig
    from lerobot_limo.dataset_schema import ELEVATION_KEY, GOAL_KEY, GOAL_SOURCE_KEY
    from lerobot_limo.modeling_limo import LimoPolicy

    overrides = small_network() if network == "small" else {"pretrained_backbone": ""}
    if root is None:
        size = LimoConfig(**overrides).image_size
        inputs = {
            "observation.images.front": PolicyFeature(FeatureType.VISUAL, (3, *size)),
            GOAL_KEY: PolicyFeature(FeatureType.STATE, (slots, 3)),
            GOAL_SOURCE_KEY: PolicyFeature(FeatureType.STATE, (slots,)),
        }
        outputs = {"action": PolicyFeature(FeatureType.ACTION, (slots, LimoConfig().num_waypoints, 3))}
        stats = None
    else:
        from lerobot.datasets.lerobot_dataset import LeRobotDataset
        from lerobot.utils.feature_utils import dataset_to_policy_features

        from lerobot_limo.video_backend import video_backend

        dataset = LeRobotDataset("local/train_throughput", root=root, video_backend=video_backend())
        features = dataset_to_policy_features(dataset.meta.features)
        features.pop(ELEVATION_KEY, None)  # a map, never a policy input (as lerobot-train on the copy)
        inputs = {k: f for k, f in features.items() if k != "action"}
        outputs = {"action": features["action"]}
        stats = dataset.meta.stats
    config = LimoConfig(device="cpu", input_features=inputs, output_features=outputs, **overrides)
    if root is None:
        dataset = RandomFrames(config, num_frames=64 * batch_size, slots=slots)
    policy = LimoPolicy(config).train()
    preprocessor, _ = make_pre_post_processors(config, dataset_stats=stats)
    datasets = {"with maps" if view else "": dataset}
    if view is not None:
        datasets["without maps"] = LeRobotDataset(
            "local/train_throughput", root=view, video_backend=video_backend()
        )
    loaders = {
        (name, n): torch.utils.data.DataLoader(
            data,
            batch_size=batch_size,
            shuffle=True,
            num_workers=n,
            drop_last=True,
            persistent_workers=n > 0,
        )
        for name, data in datasets.items()
        for n in workers
    }
    optimizer = torch.optim.AdamW(policy.get_optim_params(), lr=config.optimizer_lr)
    return dataset, policy, preprocessor, loaders, optimizer


class BackboneTimer:
    """Forward time of the backbone, from hooks on its module."""

    def __init__(self, module: torch.nn.Module):
        self.seconds = 0.0
        self._start = 0.0
        module.register_forward_pre_hook(self._pre)
        module.register_forward_hook(self._post)

    def _pre(self, *_):
        self._start = CLOCK["now"]()

    def _post(self, *_):
        self.seconds += CLOCK["now"]() - self._start


def step(policy, preprocessor, batches, optimizer, bf16: bool, backbone: BackboneTimer) -> dict[str, float]:
    times = {}
    t0 = CLOCK["now"]()
    batch = next(batches)
    t1 = CLOCK["now"]()
    batch = preprocessor(batch)
    t2 = CLOCK["now"]()
    backbone.seconds = 0.0
    with torch.autocast("cpu", dtype=torch.bfloat16) if bf16 else nullcontext():
        loss, _ = policy.forward(batch)
    t3 = CLOCK["now"]()
    optimizer.zero_grad()
    loss.backward()
    t4 = CLOCK["now"]()
    torch.nn.utils.clip_grad_norm_(policy.parameters(), 1.0)
    optimizer.step()
    t5 = CLOCK["now"]()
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
    parser.add_argument(
        "--root",
        type=Path,
        help="a LiMo dataset (limo-convert's output); left out: random frames (no decoding)",
    )
    parser.add_argument(
        "--without_maps",
        action="store_true",
        help="with --root: also time the copy lerobot-train reads in limo-demo and paper_effect.py (the "
        "dataset without its elevation maps, lerobot_limo/pipeline/training_view.py), side by side",
    )
    parser.add_argument("--goal_slots", type=int, default=11, help="goal slots per random frame (no --root)")
    parser.add_argument("--network", choices=("small", "default"), default="small", help="demo's or paper's")
    parser.add_argument("--batch_size", type=int, default=8)
    parser.add_argument(
        "--num_workers",
        type=int,
        nargs="+",
        default=[0],
        help="DataLoader workers (0: decode inline); several values are timed side by side, e.g. 0 1",
    )
    parser.add_argument(
        "--precisions",
        nargs="+",
        choices=("fp32", "bf16"),
        default=["fp32", "bf16"],
        help="timed side by side",
    )
    parser.add_argument("--steps", type=int, default=12, help="timed steps per case")
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--threads", type=int, default=2, help="torch intra-op threads")
    parser.add_argument(
        "--cpu_time",
        action="store_true",
        help="time with this process's CPU time (a shared machine; DataLoader workers' decoding not counted)",
    )
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    if args.cpu_time:
        CLOCK["now"] = time.process_time

    from lerobot_limo.cpu_features import cpu_bf16_description, cpu_flags

    if args.without_maps and args.root is None:
        parser.error("--without_maps needs --root (the dataset to copy without its maps)")
    view = None
    if args.without_maps:
        import tempfile

        from lerobot_limo.pipeline.training_view import training_view
        from lerobot_limo.video_backend import video_backend

        scratch = tempfile.mkdtemp(prefix="train_throughput_")
        atexit.register(shutil.rmtree, scratch, ignore_errors=True)
        view = training_view(args.root, "local/train_throughput", Path(scratch) / "view", video_backend())
        if view == args.root:
            parser.error(f"--without_maps: {args.root} has no elevation maps to leave out")
    dataset, policy, preprocessor, loaders, optimizer = build(
        args.root, args.network, args.batch_size, args.num_workers, args.goal_slots, view
    )
    backbone = BackboneTimer(policy.model.backbone)
    batches = {key: endless(loader) for key, loader in loaders.items()}
    cases = [(d, p, n) for d, n in loaders for p in args.precisions]
    results: dict[tuple, dict[str, list[float]]] = {case: defaultdict(list) for case in cases}
    for i in range(args.warmup + args.steps):
        for data, precision, workers in cases:
            times = step(
                policy, preprocessor, batches[(data, workers)], optimizer, precision == "bf16", backbone
            )
            if i >= args.warmup:
                for stage, seconds in times.items():
                    results[(data, precision, workers)][stage].append(seconds)

    load = os.getloadavg()[0]
    params = sum(p.numel() for p in policy.parameters())
    trainable = sum(p.numel() for p in policy.get_optim_params())
    flags = sorted(cpu_flags() & {"avx2", "avx512f", "avx512_bf16", "amx_bf16", "amx_tile", "avx512_vnni"})
    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, CPU flags "
        f"{' '.join(flags) or '-'}, CPU bf16: {cpu_bf16_description()}, torch {torch.__version__}, "
        f"{args.threads} threads, 1-min load {load:.1f}; network {args.network} ({params / 1e6:.2f} M parameters, "
        f"{trainable / 1e6:.2f} M trained), images {tuple(policy.config.image_size)}, batch {args.batch_size}, "
        f"{len(dataset)} {'dataset' if args.root else 'random'} frames; {args.steps} steps per case after {args.warmup} warm-up, round-robin, medians of {'process CPU time' if args.cpu_time else 'wall time'}"
    )
    names = [f"{d + ', ' if d else ''}{p}, {n} workers" for d, p, n in cases]
    medians = {c: {s: statistics.median(r[s]) * 1e3 for s in STAGES} for c, r in results.items()}
    total = {c: sum(m.values()) for c, m in medians.items()}
    first = cases[0]
    print("| stage | " + " | ".join(f"{n} ms" for n in names) + f" | share ({names[0]}) |")
    print("|---|" + "---|" * (len(cases) + 1))
    for stage in STAGES:
        cells = [f"{medians[c][stage]:.1f}" for c in cases]
        print(
            f"| {stage} | " + " | ".join(cells) + f" | {100 * medians[first][stage] / total[first]:.0f} % |"
        )
    print("| **step** | " + " | ".join(f"**{total[c]:.1f}**" for c in cases) + " | 100 % |")
    for case, name in zip(cases, names, strict=True):
        print(
            f"{name}: {1e3 * args.batch_size / total[case]:.2f} training samples/s "
            f"(step time {total[case] / total[first]:.2f}x {names[0]}'s)"
        )


if __name__ == "__main__":
    main()
