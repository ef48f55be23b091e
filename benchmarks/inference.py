"""LiMo inference latency: one goal versus a set of goals on the same image, and the naive alternative.

Default architecture (DINOv2 ViT-S/14 + 4-layer decoder), random weights (no download), fp32, 308 x 476.
"goal set" decodes all goals against one encoding of the image (what LimoPolicy does); "re-encode" runs
the whole network once per goal, as the reference implementation's inference loop does.

    flock /tmp/limo-bench.lock .venv/bin/python benchmarks/inference.py --threads 2 --goals 10
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time

import torch

from lerobot_limo.configuration_limo import LimoConfig
from lerobot_limo.modeling_limo import LimoNet


def interleaved_medians_ms(cases: dict, repeats: int, warmup: int) -> dict[str, float]:
    """Median wall time of each case, timed round-robin so that load from other processes hits all alike."""
    for fn in cases.values():
        for _ in range(warmup):
            fn()
    times: dict[str, list[float]] = {name: [] for name in cases}
    for _ in range(repeats):
        for name, fn in cases.items():
            start = time.perf_counter()
            fn()
            times[name].append((time.perf_counter() - start) * 1e3)
    return {name: statistics.median(t) for name, t in times.items()}


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--threads", type=int, default=2, help="torch intra-op threads")
    parser.add_argument("--goals", type=int, default=10, help="size of the goal set")
    parser.add_argument("--repeats", type=int, default=9, help="timed runs per case (median reported)")
    parser.add_argument("--warmup", type=int, default=1)
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args()

    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    config = LimoConfig(pretrained_backbone="", device=args.device)
    net = LimoNet(config).eval().to(args.device)
    image = torch.rand(1, 1, 3, *config.image_size, device=args.device)
    goals = torch.randn(1, args.goals, 3, device=args.device)

    with torch.inference_mode():
        memory = net.encode(image)
        medians = interleaved_medians_ms(
            {
                "one": lambda: net(image, goals[:, :1]),
                "set": lambda: net(image, goals),
                "naive": lambda: [net(image, goals[:, g : g + 1]) for g in range(args.goals)],
                "decode": lambda: net.decode(memory, goals),
            },
            args.repeats,
            args.warmup,
        )
        one_ms, set_ms, naive_ms, decode_ms = (medians[k] for k in ("one", "set", "naive", "decode"))
        # The goal set must give the paths of the goals decoded one at a time.
        batched = net(image, goals)
        single = torch.cat([net(image, goals[:, g : g + 1]) for g in range(args.goals)], dim=1)
        max_diff = (batched - single).abs().max().item()

    g = args.goals
    print(
        f"machine: {platform.processor() or platform.machine()}, torch {torch.__version__}, "
        f"{args.threads} threads, device {args.device}, fp32, image {config.image_size[0]}x{config.image_size[1]}"
    )
    print(f"| case | median ms | ratio to 1 goal |\n|---|---|---|\n| 1 goal | {one_ms:.1f} | 1.00 |")
    print(f"| {g} goals, one encoding (LimoPolicy) | {set_ms:.1f} | {set_ms / one_ms:.2f} |")
    print(f"| {g} goals, re-encode per goal (reference loop) | {naive_ms:.1f} | {naive_ms / one_ms:.2f} |")
    print(f"| decode only, {g} goals (memory cached) | {decode_ms:.1f} | {decode_ms / one_ms:.2f} |")
    print(
        f"re-encode / goal set speed-up: {naive_ms / set_ms:.1f}x; max |goal set - one by one| = {max_diff:.2e} m"
    )


if __name__ == "__main__":
    main()
