"""Conversion benchmark: frames/s and peak memory converting synthetic GrandTour missions (1920 x 1280 JPEGs).

Usage::

    flock /tmp/limo-bench.lock .venv/bin/python benchmarks/convert.py --durations 30 90 --repeats 3
    # the target as stated: a 10-minute mission, writer alone and limo-convert end to end
    flock /tmp/limo-bench.lock .venv/bin/python benchmarks/convert.py --durations 600 --repeats 3 \
        --configs elevation cli --skip_micro
    # the labeller inside the conversion against the labeller alone on the same maps, in one process
    flock /tmp/limo-bench.lock .venv/bin/python benchmarks/convert.py --durations 20 --repeats 3 \
        --configs geometric --goals_per_frame 2 --threads 2 --skip_micro

Missions are generated once with lerobot_limo/sim (not timed) and cached under --work_dir. Each
conversion runs in a fresh subprocess (so its peak RSS is its own) through the same writer the CLI uses;
the writer configurations time the conversion after the imports, ``cli`` times the whole ``limo-convert``
command with its defaults (startup, imports, metadata and summary included).
Reported per configuration: median wall time and frames/s, the ratio to real time (input at 10 Hz), CPU
milliseconds per frame (all threads: the cost independent of how many cores the shared machine gives us),
peak RSS and the RSS of the imports alone, and the wall time of each stage (wait_decode_s in the reader thread,
labels_and_maps_s and label_frame_s in the row stage, the others in the writer thread).
``geometric`` converts the mission once without labels (not timed), labels its stored maps with the default
planner alone, batch by batch as the writer calls it, then converts it again with the labeller hooked in:
plans per labeller second alone and inside the pipeline, and plans per conversion second.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shlex
import statistics
import subprocess
import sys
import time
from pathlib import Path


def _labeller(args):
    """The geometric labeller of ``--configs geometric``: default planner, ``--goals_per_frame`` goals."""
    from lerobot_limo.planning.config import PlannerConfig
    from lerobot_limo.planning.labeller import GeometricLabeller

    return GeometricLabeller(args.goals_per_frame, seed=0, planner_config=PlannerConfig(), device=args.device)


def _label_alone(args, dataset: Path) -> dict:
    """The labeller alone on the maps of ``dataset``, batch by batch as the writer calls it (one thread)."""
    import numpy as np
    import pyarrow.parquet as pq

    from converters.to_lerobot import WriterConfig

    maps = []
    for path in sorted((dataset / "data").glob("*/*.parquet")):
        column = pq.read_table(path, columns=["observation.elevation"]).column(0).combine_chunks().storage
        maps.append(column.flatten().flatten().to_numpy(zero_copy_only=False).reshape(-1, 200, 200))
    maps = np.concatenate(maps)
    batch = WriterConfig().batch_size
    labeller = _labeller(args)
    wall = time.perf_counter()
    for start in range(0, len(maps), batch):
        labeller(maps[start : start + batch])
    wall = time.perf_counter() - wall
    s = labeller.summary
    return {"plans": s.plans, "wall_s": wall, "plans_per_s": s.plans / wall, "labeller_s": s.seconds}


def _worker(args) -> None:
    rss_imports = 0.0
    from converters.grandtour_bags import GrandTourBagMission
    from converters.grandtour_zarr import GrandTourZarrMission
    from converters.to_lerobot import LimoDatasetWriter, WriterConfig

    if args.goals_per_frame:
        import torch

        torch.set_num_threads(args.threads)  # thread counts are the benchmark's to set, not the library's
    rss_imports = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    out = Path(args.out)
    cfg = WriterConfig(
        with_elevation=args.with_elevation,
        max_episode_frames=args.max_episode_frames,
        decode_workers=args.decode_workers,
        encoder_threads=args.encoder_threads,
    )
    reader = GrandTourZarrMission if args.source == "zarr" else GrandTourBagMission
    alone = None
    if args.goals_per_frame:  # first the planner alone on this mission's maps, then in the pipeline
        with LimoDatasetWriter("bench/maps", out, cfg, overwrite=True, show_progress=False) as writer:
            writer.add_mission(reader(Path(args.worker)))
        alone = _label_alone(args, out)
    labeller = _labeller(args) if args.goals_per_frame else None
    wall, cpu, main_cpu = time.perf_counter(), time.process_time(), time.thread_time()
    with LimoDatasetWriter(
        "bench/convert",
        out,
        cfg,
        overwrite=True,
        show_progress=False,
        geometric_goals_per_frame=args.goals_per_frame,
        label_frame=labeller,
    ) as writer:
        report = writer.add_mission(reader(Path(args.worker)))
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    main_cpu = time.thread_time() - main_cpu
    result = {
        "frames": report.frames_kept,
        "episodes": report.episodes,
        "wall_s": wall,
        "cpu_s": cpu,
        "main_thread_cpu_s": main_cpu,
        "rss_peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "rss_imports_mb": rss_imports,
        "timings_s": dict(writer.timings),
    }
    if labeller is not None:
        s = labeller.summary
        result["labelling"] = {
            "alone": alone,
            "in_pipeline": {
                "plans": s.plans,
                "labeller_s": s.seconds,
                "plans_per_labeller_s": s.plans / s.seconds,
                "plans_per_conversion_s": s.plans / wall,
            },
            "load_1min": os.getloadavg()[0],
        }
    print(json.dumps(result))


def _cli_child(argv: list[str]) -> None:
    """Run limo-convert's entry point in this fresh process, then report this process's own peak RSS."""
    from lerobot_limo.cli.convert import main as limo_convert

    code = limo_convert(argv)
    print(json.dumps({"rc": code, "rss_peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))


def _cli_run(bag_dir: Path, out: Path, flags: str = "") -> dict:
    """``limo-convert`` end to end in a fresh process: interpreter start and imports included, CLI defaults
    and ``flags`` (``--cli_flags``)."""
    argv = ["--source.type=grandtour_bags", f"--source.path={bag_dir}", f"--root={out}"]
    argv += ["--overwrite=true", "--progress=false", *shlex.split(flags)]
    cmd = [sys.executable, __file__, "--cli_child", *argv]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    wall = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    wall = time.perf_counter() - wall
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    result = json.loads(proc.stdout.strip().splitlines()[-1]) if proc.returncode == 0 else {"rc": 1}
    if result["rc"] != 0:
        raise SystemExit(f"limo-convert failed:\n{proc.stderr[-3000:]}")
    info = json.loads((out / "meta" / "info.json").read_text())
    return {
        "frames": info["total_frames"],
        "episodes": info["total_episodes"],
        "wall_s": wall,
        "cpu_s": (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime),
        "rss_peak_mb": result["rss_peak_mb"],
        "rss_imports_mb": float("nan"),
        "timings_s": {},
    }


def _micro(bag_dir: Path, n: int = 60) -> dict:
    """Where per-frame time goes: reading records, JPEG decoding full size vs reduced, crop."""
    import numpy as np

    from converters.grandtour_bags import GrandTourBagMission
    from converters.mission import ImageRecord, decode_image
    from lerobot_limo import se2
    from lerobot_limo.gridmap import robot_centric_cell_centers, robot_centric_crop

    mission = GrandTourBagMission(bag_dir)
    t = time.perf_counter()
    images, maps, count = [], [], 0
    for rec in mission.records(("front",), True):
        count += isinstance(rec, ImageRecord)
        if isinstance(rec, ImageRecord) and len(images) < n:
            images.append(rec.payload)
        elif not isinstance(rec, ImageRecord) and len(maps) < 10:
            maps.append(rec.get())
    read_s = time.perf_counter() - t
    out = {"read_records_fps": count / read_s, "jpeg_bytes_mean": float(np.mean([len(p) for p in images]))}
    for factor in (1, 2, 4):
        t = time.perf_counter()
        for payload in images:
            decode_image(payload, (308, 476), factor)
        out[f"decode_ms_reduced_{factor}"] = (time.perf_counter() - t) / len(images) * 1e3
    pose = np.array([0.3, 0.1, 0.4])

    def crop_by_sampling(grid, robot_pose):  # the point-by-point definition the warp must equal
        centres = se2.transform_points(robot_pose[None], robot_centric_cell_centers().reshape(1, -1, 2))
        return grid.sample(centres.reshape(200, 200, 2))

    for name, fn in (("crop_ms_gridmap_sample", crop_by_sampling), ("crop_ms_cv2", robot_centric_crop)):
        t = time.perf_counter()
        for m in maps:
            fn(m.grid, np.array([m.grid.origin_xy[0] + 5, m.grid.origin_xy[1] + 5, 0.0]) + pose)
        out[name] = (time.perf_counter() - t) / len(maps) * 1e3
    return out


def _mission(work_dir: Path, duration: float, zarr: bool = False) -> Path:
    """The cached synthetic mission of ``duration`` seconds: its bag folder, or its zarr folder."""
    from lerobot_limo.sim.mission import generate_mission

    cache = work_dir / (f"mission_{int(duration)}s" + ("_zarr" if zarr else ""))
    kind = "zarr" if zarr else "bags"
    found = sorted((cache / kind).glob("*")) if (cache / kind).is_dir() else []
    if found:
        return found[0]
    print(
        f"generating a {duration:.0f} s synthetic mission ({kind}) at 1920 x 1280 (not timed) ...", flush=True
    )
    m = generate_mission(
        cache, seed=7, duration_s=duration, write_bags=not zarr, write_zarr=zarr, show_progress=True
    )
    return sorted((cache / kind).glob("*"))[0] if zarr else m.bag_dir


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--durations", type=float, nargs="+", default=[30.0, 90.0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--work_dir", type=Path, default=Path("/tmp/limo-bench-convert"))
    parser.add_argument("--decode_workers", type=int, default=2)
    parser.add_argument("--max_episode_frames", type=int, default=500)
    parser.add_argument("--encoder_threads", type=int, default=None)
    parser.add_argument(
        "--cli_flags",
        default="",
        help="extra limo-convert flags of the cli config, one string, e.g. "
        "'--writer.vcodec=h264 --writer.video_preset=ultrafast'",
    )
    parser.add_argument("--with_elevation", type=lambda s: s.lower() in ("1", "true", "yes"), default=True)
    parser.add_argument(
        "--goals_per_frame",
        type=int,
        default=2,
        help="K geometric goals per frame of the geometric config (default planner, fast mode)",
    )
    parser.add_argument("--threads", type=int, default=2, help="torch threads of the geometric config")
    parser.add_argument("--device", default="cpu", help="where the geometric config plans (cpu, cuda)")
    parser.add_argument(
        "--configs",
        nargs="+",
        default=["elevation", "no_elevation", "elevation_ep3000"],
        help="elevation (the default writer), no_elevation, elevation_ep3000, zarr (elevation, from the zarr "
        "layout), cli (limo-convert end to end), geometric (elevation with --goals_per_frame MPPI goals per "
        "frame: the labeller alone on the mission's maps, then inside the conversion, in one process)",
    )
    parser.add_argument("--skip_micro", action="store_true", help="skip the per-stage micro timings")
    parser.add_argument("--worker", help=argparse.SUPPRESS)
    parser.add_argument("--source", default="bags", help=argparse.SUPPRESS)
    parser.add_argument("--cli_child", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)
    parser.add_argument("--out", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.cli_child is not None:
        _cli_child(args.cli_child)
        return
    if args.worker:
        _worker(args)
        return
    args.work_dir.mkdir(parents=True, exist_ok=True)
    missions = {d: _mission(args.work_dir, d) for d in args.durations}
    if not args.skip_micro:
        print(json.dumps({"micro": _micro(missions[args.durations[0]])}, indent=1), flush=True)
    presets = {
        "elevation_ep3000": ["--with_elevation", "true", "--max_episode_frames", "3000"],
        "no_elevation": ["--with_elevation", "false", "--max_episode_frames", "3000"],
        "elevation": ["--with_elevation", "true", "--max_episode_frames", "500"],
        "zarr": ["--with_elevation", "true", "--max_episode_frames", "500", "--source", "zarr"],
        "geometric": ["--with_elevation", "true", "--max_episode_frames", "500"],
    }
    geometric = ["--goals_per_frame", str(args.goals_per_frame), "--threads", str(args.threads)]
    geometric += ["--device", args.device]
    rows = []
    for name in args.configs:
        for duration, bag_dir in missions.items():
            if name == "zarr":
                bag_dir = _mission(args.work_dir, duration, zarr=True)
            runs = []
            for _ in range(args.repeats):
                if name == "cli":
                    runs.append(_cli_run(bag_dir, args.work_dir / "out", args.cli_flags))
                    continue
                cmd = [
                    sys.executable,
                    __file__,
                    "--worker",
                    str(bag_dir),
                    "--out",
                    str(args.work_dir / "out"),
                    "--decode_workers",
                    str(args.decode_workers),
                    *presets[name],
                    *(geometric if name == "geometric" else ["--goals_per_frame", "0"]),
                ]
                proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
                if proc.returncode != 0:
                    raise SystemExit(f"worker failed:\n{proc.stderr[-3000:]}")
                runs.append(json.loads(proc.stdout.strip().splitlines()[-1]))
            wall = statistics.median(r["wall_s"] for r in runs)
            frames = runs[0]["frames"]
            row = {
                "config": name,
                "mission_s": duration,
                "frames": frames,
                "episodes": runs[0]["episodes"],
                "wall_s_median": wall,
                "fps_median": frames / wall,
                "x_real_time": frames / wall / 10.0,
                "cpu_ms_per_frame": statistics.median(r["cpu_s"] for r in runs) / frames * 1e3,
                "rss_peak_mb": max(r["rss_peak_mb"] for r in runs),
                "rss_imports_mb": runs[0]["rss_imports_mb"],
                "stage_wall_s": {k: round(v, 2) for k, v in runs[0]["timings_s"].items()},
            }
            if name == "geometric":
                row["labelling"] = [r["labelling"] for r in runs]
            rows.append(row)
            print(json.dumps(row), flush=True)
    print(
        "\n| config | mission | frames | wall (median) | frames/s | x real time | CPU ms/frame | peak RSS (imports) |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['config']} | {r['mission_s']:.0f} s | {r['frames']} | {r['wall_s_median']:.1f} s | "
            f"{r['fps_median']:.1f} | {r['x_real_time']:.2f} | {r['cpu_ms_per_frame']:.1f} | "
            f"{r['rss_peak_mb']:.0f} MB ({r['rss_imports_mb']:.0f} MB) |".replace("(nan MB)", "(-)")
        )


if __name__ == "__main__":
    main()
