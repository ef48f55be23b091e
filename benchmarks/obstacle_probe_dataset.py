"""The obstacle probe's dataset: paper_effect's synthetic missions with all three cameras, no planner goals.

`benchmarks/obstacle_probe.py` reads only images and elevation maps, so its dataset needs no labels (a
conversion without planner goals takes seconds per mission, against 20+ minutes for a seed's labels). This
builds one with what the probe's ablations vary and paper_effect.py's datasets lack: the side cameras
(hdr_left, hdr_right; the paper needed them in closed loop) and images stored above the policy's 112 x 168,
so the probe can compare resolutions on the same frames (it resizes to each ``--image_size``).

Missions are those of ``paper_effect.py --seeds='[<seed>]'`` (same world seeds ``1000 * seed + i``, duration,
rate and ``mixed`` difficulty), so a probe result here speaks about the frames paper_effect trains on; the
last ``--test_missions`` form the test split.

    PYTHONPATH=. .venv/bin/python benchmarks/obstacle_probe_dataset.py --output_dir=/tmp/probe/three_cams \\
        --missions=12 --image_height=224 --image_width=336
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

CAMERAS = {"front": "hdr_front", "left": "hdr_left", "right": "hdr_right"}


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--output_dir", type=Path, required=True, help="missions in synth/, dataset in dataset/"
    )
    parser.add_argument("--repo_id", default="local/limo_obstacle_probe", help="the dataset's repo id")
    parser.add_argument(
        "--missions", type=int, default=12, help="missions in all (paper_effect: 3 + 1 per seed)"
    )
    parser.add_argument(
        "--test_missions", type=int, default=1, help="the last N missions form the test split"
    )
    parser.add_argument(
        "--seed", type=int, default=0, help="paper_effect's seed: world seeds 1000 * seed + i"
    )
    parser.add_argument("--duration_s", type=float, default=60.0, help="mission length (paper_effect: 60)")
    parser.add_argument("--camera_rate_hz", type=int, default=3, help="camera rate and dataset fps")
    parser.add_argument("--difficulty", default="mixed", help="world preset: open, mixed or cluttered")
    parser.add_argument("--image_height", type=int, default=224, help="stored image height (policy: 112)")
    parser.add_argument("--image_width", type=int, default=336, help="stored image width (policy: 168)")
    parser.add_argument(
        "--cameras", nargs="+", default=list(CAMERAS), help=f"among {list(CAMERAS)}; front is required"
    )
    args = parser.parse_args(argv)
    if "front" not in args.cameras or set(args.cameras) - set(CAMERAS):
        parser.error(f"--cameras must include front and be among {list(CAMERAS)}, got {args.cameras}")
    if not 1 <= args.test_missions < args.missions:
        parser.error(f"--test_missions must be in 1..{args.missions - 1}, got {args.test_missions}")
    for name in ("image_height", "image_width", "camera_rate_hz"):
        if getattr(args, name) < 1:
            parser.error(f"--{name} must be >= 1, got {getattr(args, name)}")
    if args.duration_s <= 0:
        parser.error(f"--duration_s must be > 0, got {args.duration_s}")
    return args


def synthesise(args, folder: Path) -> list[str]:
    """The missions (names in order): paper_effect's missions of the seed, with the chosen cameras."""
    from lerobot_limo.sim.mission import generate_mission

    sys_path_benchmarks()
    from paper_effect import PaperEffectConfig, mission_config, mission_seed

    try:
        run = PaperEffectConfig(
            duration_s=args.duration_s, camera_rate_hz=args.camera_rate_hz, difficulty=args.difficulty
        )
        config = mission_config(run, cameras=args.cameras)
    except ValueError as e:  # the simulator's own checks (mission length, difficulty, ...)
        raise SystemExit(f"obstacle_probe_dataset: error: {e}") from None
    names = []
    for i in range(args.missions):
        started = time.monotonic()
        names.append(generate_mission(folder, seed=mission_seed(args.seed, i), config=config).name)
        print(f"mission {i + 1}/{args.missions} {names[-1]}: {time.monotonic() - started:.0f} s", flush=True)
    return names


def sys_path_benchmarks() -> None:
    import sys

    here = str(Path(__file__).resolve().parent)
    if here not in sys.path:
        sys.path.insert(0, here)


def main(argv=None) -> Path:
    args = parse_args(argv)
    from lerobot_limo.pipeline.convert import GeometricConfig
    from lerobot_limo.pipeline.demo import convert_synthetic_missions
    from lerobot_limo.planning import PlannerConfig

    if (args.output_dir / "dataset").exists():
        raise SystemExit(
            f"obstacle_probe_dataset: error: {args.output_dir / 'dataset'} exists; pick a new --output_dir"
        )
    names = synthesise(args, args.output_dir / "synth")
    test = names[-args.test_missions :]
    root, _ = convert_synthetic_missions(  # paper_effect's conversion, without planner goals
        args.output_dir / "synth" / "bags",
        args.output_dir,
        test,
        args.repo_id,
        (args.image_height, args.image_width),
        args.camera_rate_hz,
        GeometricConfig(goals_per_frame=0),
        PlannerConfig(),  # unused: no goals to plan
        "cpu",
        cameras=list(args.cameras),
    )
    meta = json.loads((root / "meta" / "limo.json").read_text())
    frames = {e["episode_index"]: e["num_frames"] for e in meta["episodes"]}
    print(f"dataset: {root} ({sum(frames.values())} frames, episodes {frames}; test missions {test})")
    return root


if __name__ == "__main__":
    main()
