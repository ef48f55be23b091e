"""LiMo inference on a CPU: fp32, bf16 (``--policy.use_amp``) and ONNX Runtime side by side, and how close
the reduced-precision paths stay to fp32 on a trained model.

Speed: the default architecture (DINOv2 ViT-S/14 + 4-layer decoder, 31.6 M parameters), random weights (no
download), image to paths through the same backends as ``limo-infer`` (a uint8 camera image of
``--source_hw`` pixels, resized and normalised by the preprocessor, then the network, then the paths as
numpy), 1 goal and a set of ``--goals`` goals, all cases timed round-robin so that load from other
processes hits them alike; medians. ``--reference_loop`` adds the reference implementation's loop (the
whole network once per goal).

Quality (``--checkpoint`` and ``--dataset_root``): on the held-out (test split) frames of a LiMo dataset,
every backend's paths for the frame's goal slots against fp32 PyTorch: per frame the largest xy distance
over goals and waypoints, then the median (and worst) over frames. With ``--spl=true`` also the open-loop
success / SPL of fp32, bf16 and ONNX paths (lerobot_limo.evaluation, MPPI oracle filter).

    flock /tmp/limo-bench.lock .venv/bin/python benchmarks/inference.py --threads 2 --goals 10 --int8
    flock /tmp/limo-bench.lock .venv/bin/python benchmarks/inference.py --skip_speed --int8 --spl \\
        --checkpoint /work/artifacts/demo/train_d_aug/checkpoints/last/pretrained_model \\
        --dataset_root /work/artifacts/demo/dataset
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import platform
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

# The bf16 column measures bf16 itself, also where the CPU only emulates it (use_amp alone falls back to fp32
# there: lerobot_limo/cpu_features.py); the report names the CPU's bf16 flags beside the numbers.
os.environ.setdefault("LIMO_CPU_BF16", "force")
from lerobot.configs import FeatureType, PolicyFeature

from lerobot_limo.configuration_limo import LimoConfig
from lerobot_limo.cpu_features import cpu_bf16_description
from lerobot_limo.dataset_schema import GOAL_KEY, GOAL_SOURCE_KEY
from lerobot_limo.modeling_limo import LimoPolicy
from lerobot_limo.runtime.backends import OnnxPaths, TorchPaths
from lerobot_limo.runtime.export import export_onnx, quantize_dynamic_int8


def interleaved_medians_ms(
    cases: dict, repeats: int, warmup: int, clock=time.perf_counter
) -> dict[str, float]:
    """Median time of each case, timed round-robin so that load from other processes hits all alike.

    ``clock``: wall time (``time.perf_counter``) or the process's CPU time (``time.process_time``: on a
    machine shared with other jobs, CPU time counts only this process's work)."""
    for fn in cases.values():
        for _ in range(warmup):
            fn()
    times: dict[str, list[float]] = {name: [] for name in cases}
    for _ in range(repeats):
        for name, fn in cases.items():
            start = clock()
            fn()
            times[name].append((clock() - start) * 1e3)
    return {name: statistics.median(t) for name, t in times.items()}


def make_backends(policy: LimoPolicy, work: Path, threads: int, int8: bool) -> dict:
    """fp32 / bf16 torch backends on the same weights, ONNX Runtime fp32 (and int8) of the same model."""
    fp32 = copy.deepcopy(policy)
    fp32.config.use_amp = False
    amp = copy.deepcopy(policy)
    amp.config.use_amp = True
    onnx_path = work / "model.onnx"
    export_onnx(fp32, onnx_path, verify_goal_counts=(1, 10))
    backends = {
        "torch fp32": TorchPaths(fp32),
        "torch bf16 (use_amp)": TorchPaths(amp),
        "onnx runtime fp32": OnnxPaths(onnx_path, tuple(policy.config.image_size), threads=threads),
    }
    if int8:
        int8_path = quantize_dynamic_int8(onnx_path)
        backends["onnx runtime int8"] = OnnxPaths(int8_path, tuple(policy.config.image_size), threads=threads)
    return backends


def speed(args) -> None:
    torch.manual_seed(0)
    features = {
        "observation.images.front": PolicyFeature(FeatureType.VISUAL, (3, 308, 476)),
        GOAL_KEY: PolicyFeature(FeatureType.STATE, (args.goals, 3)),
        GOAL_SOURCE_KEY: PolicyFeature(FeatureType.STATE, (args.goals,)),
    }
    config = LimoConfig(pretrained_backbone="", device="cpu", input_features=features)
    policy = LimoPolicy(config).eval()
    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, (*args.source_hw, 3), dtype=np.uint8)
    goals = (rng.normal(size=(args.goals, 3)) * [3.0, 3.0, 1.0]).astype(np.float32)
    with tempfile.TemporaryDirectory() as work:
        backends = make_backends(policy, Path(work), args.threads, args.int8)
        cases = {}
        for name, backend in backends.items():
            cases[(name, 1)] = lambda b=backend: b([image], goals[:1])
            cases[(name, args.goals)] = lambda b=backend: b([image], goals)
        fp32_backend = backends["torch fp32"]

        def autocast_only(count):  # what plain autocast costs: every weight cast to bf16 on every call
            with torch.autocast("cpu", dtype=torch.bfloat16):
                return fp32_backend([image], goals[:count])

        cases[("torch bf16, plain autocast (weights cast every call)", 1)] = lambda: autocast_only(1)
        if args.reference_loop:
            fp32 = backends["torch fp32"]
            cases[("torch fp32, re-encode per goal (reference loop)", args.goals)] = lambda: [
                fp32([image], goals[g : g + 1]) for g in range(args.goals)
            ]
        clock = time.process_time if args.cpu_time else time.perf_counter
        medians = interleaved_medians_ms(cases, args.repeats, args.warmup, clock)
        reference = backends["torch fp32"]([image], goals)
        one_by_one = np.concatenate(
            [backends["torch fp32"]([image], goals[g : g + 1]) for g in range(args.goals)]
        )
        deviation = {n: float(np.abs(b([image], goals) - reference).max()) for n, b in backends.items()}

    load = os.getloadavg()[0]
    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, torch {torch.__version__}, "
        f"{args.threads} threads, 1-min load average {load:.1f} at the end; default LiMo architecture, random "
        f"weights; uint8 image {args.source_hw[0]}x{args.source_hw[1]} -> {config.image_size[0]}x{config.image_size[1]}; "
        f"{args.repeats} rounds, medians of {'process CPU time' if args.cpu_time else 'wall time'}; "
        f"CPU bf16 flags: {cpu_bf16_description()}"
    )
    g = args.goals
    one_fp32 = medians[("torch fp32", 1)]
    print(
        f"| backend | 1 goal ms | {g} goals ms | {g} goals / 1 goal | 1 goal vs torch fp32 | max abs diff to fp32 (random weights) |"
    )
    print("|---|---|---|---|---|---|")
    for name in backends:
        one, many = medians[(name, 1)], medians[(name, g)]
        print(
            f"| {name} | {one:.1f} | {many:.1f} | {many / one:.2f} | {one_fp32 / one:.2f}x | {deviation[name]:.2e} |"
        )
    for (name, count), ms in medians.items():
        if name not in backends:
            print(f"| {name}, {count} goal(s) | {ms:.1f} | | | {one_fp32 / ms:.2f}x | |")
    print(f"goal set = one by one (torch fp32): max diff {np.abs(reference - one_by_one).max():.2e} m")


class _OnnxAsPolicy(torch.nn.Module):
    """An ONNX Runtime backend behind LimoPolicy's select_action, for the evaluation library's policy method (images
    arrive at the policy's image size, RGB in [0, 1]; the graph normalises them itself)."""

    def __init__(self, backend: OnnxPaths):
        super().__init__()
        self.backend = backend

    def select_action(self, batch):
        images = batch["observation.images.front"][:, None].numpy().astype(np.float32)
        goals = batch[GOAL_KEY].numpy().astype(np.float32)
        return torch.from_numpy(self.backend.session.run(None, {"images": images, "goals": goals})[0])


def quality(args) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    policy = LimoPolicy.from_pretrained(args.checkpoint).eval()
    meta = json.loads((Path(args.dataset_root) / "meta" / "limo.json").read_text())
    test_episodes = [e["episode_index"] for e in meta["episodes"] if e["split"] == "test"]
    dataset = LeRobotDataset(
        meta.get("repo_id") or "local/limo", root=args.dataset_root, video_backend="pyav"
    )
    episode_col = np.asarray(dataset.hf_dataset["episode_index"])
    rows = np.flatnonzero(np.isin(episode_col, test_episodes))[:: args.frame_stride]
    with tempfile.TemporaryDirectory() as work:
        backends = make_backends(policy, Path(work), args.threads, args.int8)
        errors = {name: [] for name in backends if name != "torch fp32"}
        num_goals = 0
        for row in rows:
            item = dataset[int(row)]
            used = item[GOAL_SOURCE_KEY].reshape(-1) >= 0
            if not used.any():
                continue
            goals = item[GOAL_KEY].reshape(-1, 3)[used].numpy()
            num_goals += len(goals)
            image = (item["observation.images.front"].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
            reference = backends["torch fp32"]([image], goals)
            for name in errors:
                paths = backends[name]([image], goals)
                errors[name].append(float(np.linalg.norm(paths[..., :2] - reference[..., :2], axis=-1).max()))
        print(
            f"quality: {args.checkpoint} on {len(errors[next(iter(errors))])} held-out frames ({num_goals} goals) "
            f"of {args.dataset_root} (test episodes {test_episodes}, every {args.frame_stride}. frame)"
        )
        print(
            "| backend | median over frames of max xy deviation from fp32 (cm) | 95th percentile (cm) | worst frame (cm) |"
        )
        print("|---|---|---|---|")
        for name, values in errors.items():
            v = np.array(values) * 100
            print(f"| {name} | {np.median(v):.2f} | {np.percentile(v, 95):.2f} | {v.max():.2f} |")
        if args.spl:
            spl(args, policy, backends, dataset, test_episodes)


def spl(args, policy, backends, dataset, test_episodes) -> None:
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_limo.evaluation import EvalConfig, Method, evaluate
    from lerobot_limo.evaluation.methods import PolicyPredictor

    methods = []
    for name in ("torch fp32", "torch bf16 (use_amp)"):
        candidate = backends[name].policy
        pre, post = make_pre_post_processors(candidate.config, pretrained_path=args.checkpoint)
        methods.append(Method(name, PolicyPredictor(candidate, pre, post)))
    for name in [n for n in backends if n.startswith("onnx")]:
        onnx = PolicyPredictor(_OnnxAsPolicy(backends[name]), lambda obs: obs, lambda p: p)
        methods.append(Method(name, onnx))
    config = EvalConfig(episodes=list(test_episodes), frame_stride=args.frame_stride, gallery_frames=0)
    result = evaluate(dataset, methods, config)
    print("| goal set | backend | goals | collision % | success % | SPL % | SPL change vs fp32 (points) |")
    print("|---|---|---|---|---|---|---|")
    for goal_set in result.goal_sets.values():
        if not goal_set.methods:
            continue
        base = goal_set.methods["torch fp32"].spl
        for method in methods:
            m = goal_set.methods[method.name]
            print(
                f"| {goal_set.label} | {method.name} | {goal_set.num_goals} | {m.collision:.1f} | {m.success:.1f} | "
                f"{m.spl:.2f} | {m.spl - base:+.2f} |"
            )


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--threads", type=int, default=2, help="torch and ONNX Runtime intra-op threads")
    parser.add_argument("--goals", type=int, default=10, help="size of the goal set")
    parser.add_argument("--repeats", type=int, default=9, help="timed rounds (medians reported)")
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--source_hw", type=int, nargs=2, default=(308, 476), help="camera image size fed in")
    parser.add_argument(
        "--int8", action="store_true", help="also ONNX Runtime with int8 dynamic quantisation"
    )
    parser.add_argument("--reference_loop", action="store_true", help="also the re-encode-per-goal loop")
    parser.add_argument("--skip_speed", action="store_true")
    parser.add_argument(
        "--cpu_time", action="store_true", help="time with the process's CPU time (a shared machine)"
    )
    parser.add_argument("--checkpoint", help="trained pretrained_model folder for the quality check")
    parser.add_argument("--dataset_root", help="its LiMo dataset (held-out = test split in meta/limo.json)")
    parser.add_argument("--frame_stride", type=int, default=1, help="every n-th held-out frame")
    parser.add_argument("--spl", action="store_true", help="also open-loop success/SPL per backend")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    if not args.skip_speed:
        speed(args)
    if args.checkpoint:
        quality(args)


if __name__ == "__main__":
    main()
