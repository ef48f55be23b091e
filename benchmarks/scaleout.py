"""Scale-out benchmark: shard throughput of ``limo-convert --executor.type=local`` with 1 and 2 worker
processes, the per-frame and per-plan costs, and from them an estimate for all of GrandTour.

    PYTHONPATH=. python benchmarks/scaleout.py --missions 4 --duration 20 --image_hw 320 480

The merge against the number of shards and frames (``--merge_shards``; off by default): the placing merge
(lerobot_limo/scaleout/merge_files.py) and LeRobot's aggregation side by side on the same shards, which are
copies of a few converted missions (the merge needs datasets of one conversion's settings, not distinct
missions):

    PYTHONPATH=. python benchmarks/scaleout.py --merge_only --merge_shards 4 16 64 --merge_durations 10 40

Missions are synthetic (lerobot_limo/sim). Conversion runs without geometric slots (one stage per
mission, then the merge); labelling cost is measured separately with the default planner on maps of the
converted dataset, since on a CPU it dominates and scales with cores, not with the converter.
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import tempfile
import time
from pathlib import Path

# GrandTour as the paper uses it (docs/DESIGN.md section 6): 48 missions, about 6 h of front-camera data at
# 10 Hz, and D_GEO's 1.29 M planned paths.
GRANDTOUR_MISSIONS = 48
GRANDTOUR_HOURS = 6.0
GRANDTOUR_PLANS = 1.29e6
CAMERA_HZ = 10.0


def _convert(missions_dir: Path, out: Path, workers: int, tasks: int, image_hw) -> dict:
    from converters.to_lerobot import WriterConfig
    from lerobot_limo.pipeline.convert import ConvertConfig, GrandTourBagsSource
    from lerobot_limo.scaleout.config import ExecutorConfig
    from lerobot_limo.scaleout.pipeline import convert_scaled

    cfg = ConvertConfig(
        source=GrandTourBagsSource(path=missions_dir),
        repo_id="bench/scaleout",
        root=out,
        writer=WriterConfig(image_height=image_hw[0], image_width=image_hw[1]),
        progress=False,
        executor=ExecutorConfig(type="local", tasks=tasks, workers=workers),
    )
    t = time.perf_counter()
    _, reports = convert_scaled(cfg)
    total = time.perf_counter() - t
    # Time inside the conversion tasks (datatrove's per-task timer): the work, without process start-up.
    stats = json.loads((out.parent / f".{out.name}.scaleout" / "logs" / "convert" / "stats.json").read_text())
    task_s = stats[0]["time_stats"]["total"]
    # The merge alone: remove the dataset and resume (every shard is finished, only the merge runs).
    shutil.rmtree(out)
    t = time.perf_counter()
    convert_scaled(cfg)
    merge = time.perf_counter() - t
    frames = sum(r.frames_kept for r in reports)
    return {
        "workers": workers,
        "tasks": tasks,
        "frames": frames,
        "wall_s": total,
        "task_s": task_s,
        "merge_s": merge,
    }


def _merge_shards(work: Path, duration: float, image_hw) -> list:
    """Two synthetic missions of ``duration`` s converted into shards (the work folder's convert stage)."""
    from lerobot_limo.scaleout.aggregate import Shard
    from lerobot_limo.sim.mission import generate_missions

    gen = work / f"merge_gen_{duration:g}"
    generate_missions(
        gen,
        missions=2,
        seed=20,
        duration_s=duration,
        image_hw=tuple(image_hw),
        show_progress=False,
        write_zarr=False,
    )
    out = work / f"merge_src_{duration:g}"
    _convert(gen / "bags", out, 1, 2, image_hw)
    convert = out.parent / f".{out.name}.scaleout" / "convert"
    return [Shard(p.name, p) for p in sorted(convert.iterdir()) if p.is_dir()]


def _time_merge(sources: list, shards: int, method: str, repeats: int, out: Path) -> dict:
    from lerobot_limo.scaleout.aggregate import aggregate_limo_shards

    picked = [sources[i % len(sources)] for i in range(shards)]
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        aggregate_limo_shards(picked, out, "bench/merge", method=method)
        times.append(time.perf_counter() - t)
        frames = json.loads((out / "meta" / "info.json").read_text())["total_frames"]
        shutil.rmtree(out)
    return {"method": method, "shards": shards, "frames": frames, "merge_s": statistics.median(times)}


def _merge_rows(work: Path, args) -> list[dict]:
    rows = []
    for duration in args.merge_durations:
        sources = _merge_shards(work, duration, args.image_hw)
        for shards in args.merge_shards:
            for method in ("files", "lerobot"):
                repeats = args.merge_repeats if method == "files" or shards <= 16 else 1
                row = {"shard_s": duration, **_time_merge(sources, shards, method, repeats, work / "merged")}
                rows.append(row)
                print(json.dumps(row))
    return rows


def merge_cost_model(rows: list[dict], method: str = "files") -> tuple[float, float, float]:
    """Least-squares fit ``merge_s = fixed + per_shard * shards + per_frame * frames`` over ``rows``."""
    import numpy as np

    picked = [r for r in rows if r["method"] == method]
    a = np.array([[1.0, r["shards"], r["frames"]] for r in picked])
    b = np.array([r["merge_s"] for r in picked])
    fixed, per_shard, per_frame = np.linalg.lstsq(a, b, rcond=None)[0]
    return float(fixed), float(per_shard), float(per_frame)


def _print_merge_table(rows: list[dict]) -> None:
    print("\n| frames per shard (s of driving) | shards | frames | placing merge s | LeRobot's s | ratio |")
    print("|---|---|---|---|---|---|")
    by_key = {(r["shard_s"], r["shards"], r["method"]): r for r in rows}
    for (shard_s, shards, method), r in by_key.items():
        if method != "files":
            continue
        old = by_key[(shard_s, shards, "lerobot")]
        print(
            f"| {r['frames'] // shards} ({shard_s:g} s) | {shards} | {r['frames']} | {r['merge_s']:.2f} | "
            f"{old['merge_s']:.2f} | {old['merge_s'] / r['merge_s']:.1f}x |"
        )
    for method in ("files", "lerobot"):
        fixed, per_shard, per_frame = merge_cost_model(rows, method)
        print(
            f"{method}: merge_s ~ {fixed:.2f} + {1000 * per_shard:.1f} ms x shards + {1000 * per_frame:.3f} ms x frames"
        )


def _plan_rate(dataset: Path, frames: int, goals: int, threads: int) -> dict:
    import numpy as np
    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_limo.planning.labeller import GeometricLabeller

    torch.set_num_threads(threads)
    ds = LeRobotDataset("bench/scaleout", root=dataset)
    # Frames spread over the dataset (a mission's first maps are mostly unknown and would be skipped).
    picked = np.linspace(0, len(ds) - 1, frames).round().astype(int).tolist()
    elevation = np.asarray(ds.hf_dataset.with_format("numpy").select(picked)["observation.elevation"])
    labeller = GeometricLabeller(goals, seed=0)
    t = time.perf_counter()
    labeller.label(elevation, range(len(elevation)))
    wall = time.perf_counter() - t
    s = labeller.summary
    return {"threads": threads, "plans": s.plans, "wall_s": wall, "plans_per_s": s.plans / wall}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--missions", type=int, default=4)
    p.add_argument("--duration", type=float, default=20.0, help="seconds per synthetic mission")
    p.add_argument("--image_hw", type=int, nargs=2, default=(320, 480), help="camera and stored image size")
    p.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    p.add_argument("--plan_frames", type=int, default=8, help="frames labelled for the per-plan cost")
    p.add_argument("--goals", type=int, default=10, help="goals per frame for the per-plan cost (paper: 10)")
    p.add_argument("--out", type=Path, default=None, help="write the numbers as JSON here")
    p.add_argument(
        "--merge_shards",
        type=int,
        nargs="*",
        default=[],
        help="shard counts for the merge timing (off: none)",
    )
    p.add_argument(
        "--merge_durations", type=float, nargs="+", default=[10.0], help="seconds of driving per merged shard"
    )
    p.add_argument(
        "--merge_repeats", type=int, default=3, help="merges per row (median; LeRobot's over 16: 1)"
    )
    p.add_argument(
        "--merge_only", action="store_true", help="time only the merge (no conversion, no planner)"
    )
    args = p.parse_args()
    if args.merge_only:
        work = Path(tempfile.mkdtemp(prefix="limo-merge-bench-"))
        try:
            _print_merge_table(_merge_rows(work, args))
        finally:
            shutil.rmtree(work, ignore_errors=True)
        return

    from lerobot_limo.sim.mission import generate_missions

    work = Path(tempfile.mkdtemp(prefix="limo-scaleout-bench-"))
    try:
        t = time.perf_counter()
        generate_missions(
            work / "gen",
            missions=args.missions,
            seed=10,
            duration_s=args.duration,
            image_hw=tuple(args.image_hw),
            show_progress=False,
            write_zarr=False,
        )
        print(
            f"generated {args.missions} x {args.duration:.0f} s missions in {time.perf_counter() - t:.1f} s"
        )
        runs = []
        for workers in args.workers:
            run = _convert(
                work / "gen" / "bags", work / f"ds_w{workers}", workers, args.missions, args.image_hw
            )
            run["frames_per_s"] = run["frames"] / run["wall_s"]
            run["x_real_time"] = run["frames"] / CAMERA_HZ / run["wall_s"]
            runs.append(run)
            print(json.dumps(run))
        plans = [_plan_rate(work / f"ds_w{args.workers[0]}", args.plan_frames, args.goals, t) for t in (1, 2)]
        for r in plans:
            print(json.dumps(r))
    finally:
        shutil.rmtree(work, ignore_errors=True)

    one = runs[0]
    s_per_frame = one["task_s"] / one["frames"]  # one worker process, inside the task
    plan_rate_core = plans[0]["plans_per_s"]  # one thread
    frames_gt = GRANDTOUR_HOURS * 3600 * CAMERA_HZ
    convert_h = frames_gt * s_per_frame / 3600
    label_h = GRANDTOUR_PLANS / plan_rate_core / 3600
    print(
        "\n| workers | tasks | frames | wall s | in tasks s | merge s | frames/s | x real time | speed-up |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for r in runs:
        print(
            f"| {r['workers']} | {r['tasks']} | {r['frames']} | {r['wall_s']:.1f} | {r['task_s']:.1f} | "
            f"{r['merge_s']:.1f} | {r['frames_per_s']:.1f} | {r['x_real_time']:.1f} | {one['wall_s'] / r['wall_s']:.2f} |"
        )
    print(
        f"\nper frame (1 worker, inside the task): {1000 * s_per_frame:.0f} ms; per plan (default planner): "
        + ", ".join(f"{r['plans_per_s']:.2f} plans/s at {r['threads']} thread(s)" for r in plans)
    )
    print(
        f"GrandTour ({GRANDTOUR_MISSIONS} missions, {GRANDTOUR_HOURS:.0f} h = {frames_gt:.0f} frames, "
        f"{GRANDTOUR_PLANS:.3g} plans) in single-process core-hours: conversion {convert_h:.1f}, labelling {label_h:.1f}"
    )
    # One task = one mission shard on 2 cores (the converter's reader/decoder/writer threads; the labeller
    # at 2 threads). Missions are the unit of work, so at most 48 tasks run at once.
    task_h = frames_gt * s_per_frame / 3600 + GRANDTOUR_PLANS / plans[-1]["plans_per_s"] / 3600
    print("\nN CPU nodes of 32 cores, 2-core tasks, perfect balance (the longest mission is a floor):")
    for n in (1, 2, 3, 8):
        print(
            f"  {n:3d} node(s): {min(GRANDTOUR_MISSIONS, 16 * n)} tasks, ~{task_h / min(GRANDTOUR_MISSIONS, 16 * n):.1f} h"
        )
    print("N GPUs (ESTIMATE, no GPU measured here): labelling at an assumed R plans/s per GPU")
    for rate in (200.0, 1000.0):
        for n in (1, 4, 8):
            print(f"  R={rate:.0f}, {n} GPU(s): labelling ~{GRANDTOUR_PLANS / rate / n / 3600:.2f} h")
    if args.out:
        args.out.write_text(json.dumps({"convert": runs, "plans": plans}, indent=2))


if __name__ == "__main__":
    main()
