"""How fast synthetic GrandTour missions are made (lerobot_limo/sim).

Measures the per-frame cost of rendering and JPEG-encoding one fisheye image (median over frames) at the
GrandTour size and a small test size, and the wall time of one whole mission (bags + zarr + ground truth).

    flock /tmp/limo-bench.lock .venv/bin/python benchmarks/synth.py --duration_s=60
"""

from __future__ import annotations

import argparse
import tempfile
import time

import numpy as np

from lerobot_limo.sim.expert import drive_expert
from lerobot_limo.sim.mission import generate_mission
from lerobot_limo.sim.render import HeightfieldRenderer, encode_jpeg
from lerobot_limo.sim.robot import grandtour_camera
from lerobot_limo.sim.world import make_world


def time_frames(world, trajectory, image_hw, frames: int) -> tuple[float, float]:
    camera = grandtour_camera("hdr_front", image_hw)
    renderer = HeightfieldRenderer(world, camera)
    render_s, jpeg_s = [], []
    idx = np.linspace(0, len(trajectory.t) - 1, frames).astype(int)
    for k in idx:
        t0 = time.perf_counter()
        image = renderer.render(trajectory.pose[k], float(trajectory.z[k]))
        t1 = time.perf_counter()
        encode_jpeg(image)
        render_s.append(t1 - t0)
        jpeg_s.append(time.perf_counter() - t1)
    return float(np.median(render_s)), float(np.median(jpeg_s))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration_s", type=float, default=60.0)
    parser.add_argument("--frames", type=int, default=40)
    args = parser.parse_args()

    world = make_world(0)
    trajectory = drive_expert(world, args.duration_s, 0)
    for hw in ((1280, 1920), (320, 480)):
        render, jpeg = time_frames(world, trajectory, hw, args.frames)
        print(
            f"{hw[1]}x{hw[0]}: render {render * 1e3:.1f} ms/frame, JPEG {jpeg * 1e3:.1f} ms/frame (medians)"
        )
    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        m = generate_mission(out, seed=0, duration_s=args.duration_s, show_progress=False)
        wall = time.perf_counter() - t0
    frames = len(m.truth.image_times["hdr_front"])
    print(
        f"mission {args.duration_s:.0f} s, {frames} frames 1920x1280, elevation 15 Hz: {wall:.1f} s wall "
        f"({args.duration_s / wall:.2f}x real time)"
    )


if __name__ == "__main__":
    main()
