"""Scale-out benchmark: shard throughput of ``limo-convert --executor.type=local`` with 1 and 2 worker
processes, the per-frame and per-plan costs, and from them an estimate for all of GrandTour.

    PYTHONPATH=. python benchmarks/scaleout.py --missions 4 --duration 20 --image_hw 320 480

The merge against the number of shards and frames (``--merge_shards``; off by default): the placing merge
(lerobot_limo/scaleout/merge_files.py), its final step alone once every shard's rows were placed ahead (the
scale-out's place stage, lerobot_limo/scaleout/place.py: "metadata only"; the placing itself timed once per
row, summed over shards, as one process would do it) and LeRobot's aggregation side by side on the same
shards, which are copies of a few converted missions (the merge needs datasets of one conversion's
settings, not distinct missions):

    PYTHONPATH=. python benchmarks/scaleout.py --merge_only --merge_shards 4 16 64 --merge_durations 10 40 \
        --merge_methods files metadata lerobot

Missions are synthetic (lerobot_limo/sim). Conversion runs without geometric slots (one stage per
mission, then the merge); labelling cost is measured separately with the default planner on maps of the
converted dataset, since on a CPU it dominates and scales with cores, not with the converter.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

# GrandTour as the paper uses it (docs/DESIGN.md section 6): 48 missions, about 6 h of front-camera data at
# 10 Hz, and D_GEO's 1.29 M planned paths.
GRANDTOUR_MISSIONS = 48
GRANDTOUR_HOURS = 6.0
GRANDTOUR_PLANS = 1.29e6
CAMERA_HZ = 10.0


def scaled_config(missions_dir: Path, out: Path, image_hw, repo_id: str = "bench/scaleout", **executor):
    """limo-convert's config for a local scaled-out conversion of GrandTour bags (``executor``: the
    `ExecutorConfig` fields besides ``type``); also benchmarks/scaleout_windows.py's."""
    from converters.to_lerobot import WriterConfig
    from lerobot_limo.pipeline.convert import ConvertConfig, GrandTourBagsSource
    from lerobot_limo.scaleout.config import ExecutorConfig

    return ConvertConfig(
        source=GrandTourBagsSource(path=missions_dir),
        repo_id=repo_id,
        root=out,
        writer=WriterConfig(image_height=image_hw[0], image_width=image_hw[1]),
        progress=False,
        executor=ExecutorConfig(type="local", **executor),
    )


def _convert(missions_dir: Path, out: Path, workers: int, tasks: int, image_hw) -> dict:
    from lerobot_limo.scaleout.pipeline import convert_scaled

    cfg = scaled_config(missions_dir, out, image_hw, tasks=tasks, workers=workers)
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


LINKED = "linked"  # the placing merge with every data file linked, not rewritten: its per-shard part alone
METADATA = "metadata"  # the final step once every shard's rows were placed ahead: links and metadata only
MERGE_METHODS = ("files", LINKED, METADATA, "lerobot")


def _place_ahead(picked: list, folder: Path) -> tuple[list, float]:
    """Every shard's rows written at their merged numbers into ``folder`` (what the place stage's tasks do,
    here one after another); returns the merge's ``placed`` argument and the seconds it took."""
    from lerobot_limo.scaleout.merge_files import PlacedRows, plan_merge, read_shard, write_placed_rows

    files = [read_shard(s.mission, s.root) for s in picked]
    plan_merge(files)
    placed = [PlacedRows(folder / f"{i:05d}", "bench") for i in range(len(files))]
    t = time.perf_counter()
    for f, where in zip(files, placed, strict=True):
        f.placed = where
        write_placed_rows(f)
    return placed, time.perf_counter() - t


def _merge_once(picked: list, method: str, out: Path, placed: list | None = None) -> float:
    from lerobot_limo.scaleout import merge_files
    from lerobot_limo.scaleout.aggregate import aggregate_limo_shards

    place = merge_files._place_data_file
    if method == LINKED:  # timing only: the output's data rows keep their shard-local indices
        merge_files._place_data_file = lambda shard, src, dst: merge_files.link_or_copy(src, dst)
    try:
        t = time.perf_counter()
        aggregate_limo_shards(
            picked,
            out,
            "bench/merge",
            method="lerobot" if method == "lerobot" else "files",
            placed=placed if method == METADATA else None,
        )
        return time.perf_counter() - t
    finally:
        merge_files._place_data_file = place
        shutil.rmtree(out)


def _load() -> float:
    return os.getloadavg()[0]


def _merge_rows(work: Path, args) -> list[dict]:
    """Per shard size and count: the methods interleaved repeat by repeat (the load drifts), medians."""
    rows = []
    for duration in args.merge_durations:
        sources = _merge_shards(work, duration, args.image_hw)
        frames_per_source = [
            json.loads((s.root / "meta/info.json").read_text())["total_frames"] for s in sources
        ]
        for shards in args.merge_shards:
            picked = [sources[i % len(sources)] for i in range(shards)]
            frames = sum(frames_per_source[i % len(sources)] for i in range(shards))
            times = {m: [] for m in args.merge_methods}
            loads = [_load()]
            placed, place_s = None, None
            if METADATA in times:
                placed, place_s = _place_ahead(picked, work / "placed")
            for repeat in range(args.merge_repeats):
                for method in times:
                    if method == "lerobot" and shards > 16 and repeat > 0:
                        continue  # minutes each: once
                    loads.append(_load())
                    times[method].append(_merge_once(picked, method, work / "merged", placed))
            shutil.rmtree(work / "placed", ignore_errors=True)
            for method, values in times.items():
                row = {
                    "shard_s": duration,
                    "method": method,
                    "shards": shards,
                    "frames": frames,
                    "merge_s": statistics.median(values),
                    "runs": len(values),
                    "load": statistics.median(loads),
                    **({"place_s": place_s} if method == METADATA else {}),
                }
                rows.append(row)
                print(json.dumps(row))
    return rows


def merge_cost_model(rows: list[dict]) -> tuple[float, float, float]:
    """The placing merge as ``fixed + per_shard * shards + per_frame * frames``: the per-shard part from
    the metadata-only (else the linked-only) merges, the per-frame part from what rewriting the data rows
    adds (medians over rows)."""
    per_shard_method = METADATA if any(r["method"] == METADATA for r in rows) else LINKED
    linked = {(r["shard_s"], r["shards"]): r for r in rows if r["method"] == per_shard_method}
    files = [r for r in rows if r["method"] == "files"]
    per_shard = statistics.median(linked[(r["shard_s"], r["shards"])]["merge_s"] / r["shards"] for r in files)
    per_frame = statistics.median(
        (r["merge_s"] - linked[(r["shard_s"], r["shards"])]["merge_s"]) / r["frames"] for r in files
    )
    return 0.0, per_shard, per_frame


def place_s_per_frame(rows: list[dict]) -> float:
    """Seconds per frame of placing rows ahead, one process (median over rows; 0 without them)."""
    placed = [r["place_s"] / r["frames"] for r in rows if r["method"] == METADATA]
    return statistics.median(placed) if placed else 0.0


def _print_metadata_table(rows: list[dict]) -> None:
    by_key = {(r["shard_s"], r["shards"], r["method"]): r for r in rows}
    print(
        "\n| frames per shard (s of driving) | shards | frames | merge s (rewrites rows) | final step s "
        "(rows placed ahead) | merge / final step | placing s (all shards, one process) | 1-min load |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for (shard_s, shards, method), r in by_key.items():
        if method != METADATA or (shard_s, shards, "files") not in by_key:
            continue
        files = by_key[(shard_s, shards, "files")]
        print(
            f"| {r['frames'] // shards} ({shard_s:g} s) | {shards} | {r['frames']} | {files['merge_s']:.2f} | "
            f"{r['merge_s']:.2f} | {files['merge_s'] / r['merge_s']:.1f}x | {r['place_s']:.2f} | {r['load']:.1f} |"
        )
    print(f"placing ahead: {1000 * place_s_per_frame(rows):.3f} ms x frames (one process)")


def _print_merge_table(rows: list[dict]) -> None:
    methods = {r["method"] for r in rows}
    if METADATA in methods:
        _print_metadata_table(rows)
    if not {"files", LINKED, "lerobot"} <= methods:
        fixed, per_shard, per_frame = merge_cost_model(rows)
        print(f"placing merge: ~ {1000 * per_shard:.1f} ms x shards + {1000 * per_frame:.3f} ms x frames")
        return
    print(
        "\n| frames per shard (s of driving) | shards | frames | placing merge s | of which per-shard part s "
        "| LeRobot's s | LeRobot / placing | 1-min load |"
    )
    print("|---|---|---|---|---|---|---|---|")
    by_key = {(r["shard_s"], r["shards"], r["method"]): r for r in rows}
    for (shard_s, shards, method), r in by_key.items():
        if method != "files":
            continue
        old, linked = by_key[(shard_s, shards, "lerobot")], by_key[(shard_s, shards, LINKED)]
        print(
            f"| {r['frames'] // shards} ({shard_s:g} s) | {shards} | {r['frames']} | {r['merge_s']:.2f} | "
            f"{linked['merge_s']:.2f} | {old['merge_s']:.2f}{'' if old['runs'] > 1 else ' (1 run)'} | "
            f"{old['merge_s'] / r['merge_s']:.1f}x | {r['load']:.1f} |"
        )
    fixed, per_shard, per_frame = merge_cost_model(rows)
    print(f"placing merge: ~ {1000 * per_shard:.1f} ms x shards + {1000 * per_frame:.3f} ms x frames")


def _plan_rate(dataset: Path, frames: int, goals: int, threads: int) -> dict:
    import numpy as np
    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_limo.planning.labeller import GeometricLabeller

    torch.set_num_threads(threads)
    ds = LeRobotDataset("bench/scaleout", root=dataset, video_backend="pyav")  # no torchcodec needed
    # Frames spread over the dataset (a mission's first maps are mostly unknown and would be skipped).
    picked = np.linspace(0, len(ds) - 1, frames).round().astype(int).tolist()
    elevation = np.asarray(ds.hf_dataset.with_format("numpy").select(picked)["observation.elevation"])
    labeller = GeometricLabeller(goals, seed=0)
    t = time.perf_counter()
    labeller.label(elevation, range(len(elevation)))
    wall = time.perf_counter() - t
    s = labeller.summary
    return {"threads": threads, "plans": s.plans, "wall_s": wall, "plans_per_s": s.plans / wall}


# ---------------------------------------------------------------- the fleet plan

#: ASSUMPTIONS of the fleet plan (none of these was measured here; change them to the cluster's)
ASSUMED_NODE_CORES = 32  # cores per CPU node; a task takes 2 cores, as measured on the 2-core VM
ASSUMED_GPU_PLANS_PER_S = (200.0, 1000.0)  # MPPI plans/s of one GPU (no GPU measured)
ASSUMED_MERGE_THREADS = 16  # data-rewrite threads of the merge node, linear from the measured 1-2
ASSUMED_MERGE_IO_MB_S = 1000.0  # read + write throughput of the merge node's file system
ASSUMED_DATA_KB_PER_FRAME = 150.0  # stored parquet bytes per frame (200 x 200 maps; synthetic maps measured)
ASSUMED_FLEET_MISSION_H = 0.5  # average mission length of the fleet (2,000 missions for 1,000 h)

PLANS_PER_FRAME = GRANDTOUR_PLANS / (GRANDTOUR_HOURS * 3600 * CAMERA_HZ)  # D_GEO: 5.97 plans per frame


@dataclass
class Costs:
    """Measured costs the plan is built from (``source`` says where they come from)."""

    convert_s_per_frame: float  # wall s per frame of one 2-core conversion task
    plans_per_s: float  # plans/s of one 2-core labelling task on a CPU
    merge: tuple[float, float, float]  # merge_s = fixed + per_shard * shards + per_frame * frames
    merge_threads: int  # threads the merge ran with when measured
    source: str
    place_s_per_frame: float = (
        0.0  # one process placing rows ahead (0: not measured, the merge rewrites them)
    )


@dataclass
class Workload:
    name: str
    hours: float
    missions: int

    @property
    def frames(self) -> float:
        return self.hours * 3600 * CAMERA_HZ


def _shards(w: Workload, shard_s: float) -> int:
    """Time windows of ``shard_s``: every mission cut into whole windows and one shorter last window."""
    return int(np.ceil(w.hours * 3600 / shard_s)) + w.missions


def _merge_wall_s(costs: Costs, shards: int, frames: float) -> float:
    fixed, per_shard, per_frame = costs.merge
    cpu = per_frame * frames * costs.merge_threads / ASSUMED_MERGE_THREADS
    io = 2 * frames * ASSUMED_DATA_KB_PER_FRAME / 1024 / ASSUMED_MERGE_IO_MB_S
    return fixed + per_shard * shards + max(cpu, io)


def plan_rows(costs: Costs, w: Workload, shard_s: float, nodes: int, gpu_rate: float | None) -> dict:
    """Wall time and node-hours of ``w`` on ``nodes`` CPU nodes (and as many GPUs at ``gpu_rate``)."""
    shards = _shards(w, shard_s)
    window_frames = min(w.frames / shards, shard_s * CAMERA_HZ)
    waves_cpu = int(np.ceil(shards / (nodes * ASSUMED_NODE_CORES // 2)))
    convert_s = waves_cpu * window_frames * costs.convert_s_per_frame
    window_plans = window_frames * PLANS_PER_FRAME
    if gpu_rate is None:
        label_s = waves_cpu * window_plans / costs.plans_per_s
    else:
        label_s = int(np.ceil(shards / nodes)) * window_plans / gpu_rate
    # The merge that rewrites every data row itself (before the place stage), and the place stage's waves
    # of one window each on the CPU nodes followed by the final step, which links files and writes metadata.
    rewrite_merge_s = _merge_wall_s(costs, shards, w.frames)
    if costs.place_s_per_frame > 0:
        place_s = waves_cpu * window_frames * costs.place_s_per_frame
        merge_s = costs.merge[0] + costs.merge[1] * shards
    else:
        place_s, merge_s = 0.0, rewrite_merge_s
    wall_s = convert_s + label_s + place_s + merge_s
    cpu_s = nodes * (convert_s + place_s + (label_s if gpu_rate is None else 0)) + merge_s
    return {
        "shards": shards,
        "convert_h": convert_s / 3600,
        "label_h": label_s / 3600,
        "place_h": place_s / 3600,
        "merge_h": merge_s / 3600,
        "rewrite_merge_h": rewrite_merge_s / 3600,
        "wall_h": wall_s / 3600,
        "cpu_node_h": cpu_s / 3600,
        "gpu_h": nodes * label_s / 3600 if gpu_rate else 0.0,
    }


def fleet_plan(costs: Costs, shard_s: float) -> None:
    """Print the plan for GrandTour and a 1,000 h fleet on N CPU nodes and on N CPU nodes + N GPUs."""
    workloads = (
        (Workload("GrandTour", GRANDTOUR_HOURS, GRANDTOUR_MISSIONS), (1, 4, 16)),
        (Workload("fleet 1,000 h", 1000.0, int(1000 / ASSUMED_FLEET_MISSION_H)), (16, 64, 256)),
    )
    fixed, per_shard, per_frame = costs.merge
    print(
        f"\nFleet plan ({costs.source}): conversion {1000 * costs.convert_s_per_frame:.1f} ms/frame per 2-core "
        f"task, labelling {costs.plans_per_s:.1f} plans/s per 2-core task, {PLANS_PER_FRAME:.2f} plans/frame, "
        f"merge {fixed:.1f} s + {1000 * per_shard:.1f} ms/shard + {1000 * per_frame:.3f} ms/frame at "
        f"{costs.merge_threads} thread(s), placing rows ahead {1000 * costs.place_s_per_frame:.3f} ms/frame per "
        f"task; time windows of {shard_s:.0f} s. ASSUMED: {ASSUMED_NODE_CORES}-core "
        f"nodes, GPUs at {' or '.join(f'{r:.0f}' for r in ASSUMED_GPU_PLANS_PER_S)} plans/s, merge data rewrite "
        f"on {ASSUMED_MERGE_THREADS} threads and at most {ASSUMED_MERGE_IO_MB_S:.0f} MB/s "
        f"({ASSUMED_DATA_KB_PER_FRAME:.0f} KB/frame), fleet missions of {ASSUMED_FLEET_MISSION_H} h."
    )
    print(
        "\n| workload | frames | shards | N | labelling on | convert h | label h | place h | merge h | wall h | "
        "CPU node-h | GPU-h | merge h if it rewrote the rows |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for w, counts in workloads:
        for gpu_rate in (None, *ASSUMED_GPU_PLANS_PER_S):
            for n in counts:
                r = plan_rows(costs, w, shard_s, n, gpu_rate)
                where = f"{n} CPU nodes" if gpu_rate is None else f"{n} GPUs at {gpu_rate:.0f}/s (assumed)"
                print(
                    f"| {w.name} | {w.frames:,.0f} | {r['shards']} | {n} | {where} | {r['convert_h']:.2f} | "
                    f"{r['label_h']:.2f} | {r['place_h']:.2f} | {r['merge_h']:.2f} | {r['wall_h']:.2f} | "
                    f"{r['cpu_node_h']:.1f} | {r['gpu_h']:.1f} | {r['rewrite_merge_h']:.2f} |"
                )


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
    p.add_argument(
        "--merge_methods",
        nargs="+",
        choices=MERGE_METHODS,
        default=list(MERGE_METHODS),
        help="merges timed side by side: files (rewrites rows), linked (rows linked, timing only), metadata "
        "(rows placed ahead, then the final step), lerobot (LeRobot's aggregation); files and linked or "
        "metadata for the cost model",
    )
    p.add_argument(
        "--plan_convert_ms",
        type=float,
        default=9.1,
        help="with --merge_only: wall ms per frame of one 2-core conversion task for the fleet plan "
        "(default: RESULTS 'Conversion', limo-convert end to end, 54.4 s for 5994 frames of 1920 x 1280 "
        "bags with elevation, quiet 2-core machine)",
    )
    p.add_argument(
        "--plan_plans_per_s",
        type=float,
        default=21.1,
        help="with --merge_only: plans/s of one 2-core labelling task (default: RESULTS 'Final runs')",
    )
    p.add_argument(
        "--plan_shard_s",
        type=float,
        default=300.0,
        help="time window per shard (--executor.shard_s) in the plan",
    )
    args = p.parse_args()
    if args.merge_only:
        work = Path(tempfile.mkdtemp(prefix="limo-merge-bench-"))
        try:
            rows = _merge_rows(work, args)
        finally:
            shutil.rmtree(work, ignore_errors=True)
        _print_merge_table(rows)
        fleet_plan(
            Costs(
                convert_s_per_frame=args.plan_convert_ms / 1000,
                plans_per_s=args.plan_plans_per_s,
                merge=merge_cost_model(rows),
                merge_threads=min(8, len(os.sched_getaffinity(0))),
                source="--plan_convert_ms, --plan_plans_per_s and this run's merges",
                place_s_per_frame=place_s_per_frame(rows),
            ),
            args.plan_shard_s,
        )
        if args.out:
            args.out.write_text(json.dumps({"merge": rows}, indent=2))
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
    # The one-merge cost model from this run's merge (all of it counted per frame: an upper bound).
    fleet_plan(
        Costs(
            convert_s_per_frame=s_per_frame,
            plans_per_s=plans[-1]["plans_per_s"],
            merge=(0.0, 0.0, one["merge_s"] / one["frames"]),
            merge_threads=min(8, len(os.sched_getaffinity(0))),
            source="this run",
        ),
        args.plan_shard_s,
    )
    if args.out:
        args.out.write_text(json.dumps({"convert": runs, "plans": plans}, indent=2))


if __name__ == "__main__":
    main()
