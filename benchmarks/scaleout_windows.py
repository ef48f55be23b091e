"""Time-window shards against the longest-mission floor: one long synthetic mission converted by
``limo-convert --executor.type=local`` as one shard (``--executor.shard_s=0``, one task) and cut into
windows (``--executor.shard_s``) on 2 worker processes; the two datasets hold the same frames.

    PYTHONPATH=. nice -n 10 python benchmarks/scaleout_windows.py --duration 150 --shard_s 50

Conversion only (teleop slot and elevation maps); the labelling stage is cut into the same shards.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path


def _run(missions: Path, out: Path, shard_s: float, workers: int, image_hw) -> dict:
    from scaleout import scaled_config  # benchmarks/scaleout.py, beside this script

    from lerobot_limo.scaleout.pipeline import convert_scaled

    cfg = scaled_config(missions, out, image_hw, "bench/windows", shard_s=shard_s, workers=workers)
    t = time.perf_counter()
    _, reports = convert_scaled(cfg)
    return {
        "shard_s": shard_s,
        "workers": workers,
        "frames": sum(r.frames_kept for r in reports),
        "episodes": sum(r.episodes for r in reports),
        "wall_s": time.perf_counter() - t,
        "load_1min": os.getloadavg()[0],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=150.0, help="mission length, seconds")
    parser.add_argument("--shard_s", type=float, default=50.0, help="window length of the windowed run")
    parser.add_argument("--image_hw", type=int, nargs=2, default=(240, 360))
    parser.add_argument("--work", type=Path, default=None, help="scratch folder (default: a temporary one)")
    args = parser.parse_args()
    from lerobot_limo.sim.mission import generate_mission

    work = args.work or Path(tempfile.mkdtemp(prefix="limo-windows-"))
    bags = work / "missions" / "bags"
    if not bags.is_dir():
        t = time.perf_counter()
        generate_mission(
            work / "missions",
            seed=0,
            duration_s=args.duration,
            image_hw=tuple(args.image_hw),
            show_progress=False,
        )
        print(f"generated a {args.duration:.0f} s mission in {time.perf_counter() - t:.1f} s ({work})")
    rows = [
        _run(bags, work / "whole", 0.0, 1, args.image_hw),
        _run(bags, work / "windows", args.shard_s, 2, args.image_hw),
    ]
    assert rows[0]["frames"] == rows[1]["frames"] and rows[0]["episodes"] == rows[1]["episodes"]
    print("| shard_s | workers | frames | episodes | wall s | load (1 min) | speed-up |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['shard_s']:g} | {r['workers']} | {r['frames']} | {r['episodes']} | {r['wall_s']:.1f} | "
            f"{r['load_1min']:.1f} | {rows[0]['wall_s'] / r['wall_s']:.2f} |"
        )


if __name__ == "__main__":
    main()
