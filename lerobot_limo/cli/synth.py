"""``limo-synth``: synthetic GrandTour-format missions (ROS1 bags, HF zarr layout, ground truth).

Examples::

    # two one-minute missions with full-size 1920 x 1280 front images
    limo-synth --output_dir=/tmp/limo_synth --missions=2 --duration_s=60 --seed=0

    # small and quick (tests, CI): 20 s, 320 x 480 images, elevation maps at 5 Hz
    limo-synth --output_dir=/tmp/limo_small --missions=1 --duration_s=20 \\
        --image_height=320 --image_width=480 --elevation_rate_hz=5

    # then convert either route
    limo-convert --source.type=grandtour_bags --source.path=/tmp/limo_synth/bags --repo_id=local/limo_synth
    limo-convert --source.type=grandtour_zarr --source.path=/tmp/limo_synth/zarr --repo_id=local/limo_synth_zarr

Writes ``<output_dir>/bags/<mission>/``, ``<output_dir>/zarr/<mission>/`` and
``<output_dir>/ground_truth/<mission>.{npz,json}`` and a ``limo_synth.json`` manifest (see :mod:`lerobot_limo.sim.mission`).
"""

from __future__ import annotations

import dataclasses
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from lerobot_limo.cli.common import parse_config
from lerobot_limo.dataset_schema import CAMERAS
from lerobot_limo.io_utils import check_overwritable
from lerobot_limo.sim.mission import SYNTH_MANIFEST_FILE, SyntheticMissionConfig, generate_mission
from lerobot_limo.sim.robot import grandtour_camera_name
from lerobot_limo.sim.world import WorldConfig

# The flags default to the library's mission defaults, so the two cannot drift apart.
_MISSION = SyntheticMissionConfig()


@dataclass
class SynthConfig:
    """Synthetic mission generation.

    Args:
        output_dir: where bags/, zarr/ and ground_truth/ go (created if missing).
        missions: how many missions; mission i uses seed ``seed + i`` (its own world and name).
        seed: first seed.
        duration_s: length of each mission.
        image_height, image_width: camera image size; the 1920 x 1280 calibration is scaled to it.
        cameras: cameras to render, among front, left, right (front required): the names limo-convert's
            --writer.cameras and the policy's cameras use; recorded as GrandTour's hdr_front, hdr_left, hdr_right.
        camera_rate_hz: image rate (GrandTour: 10 Hz).
        elevation_rate_hz: GridMap rate (GrandTour: about 15 Hz); the elevation bag is by far the largest,
            about 3.7 MB per second of mission at 15 Hz, so lower it for small demos.
        world_size_m: side length of the square procedural world.
        world: the world generator's other knobs (lerobot_limo.sim.world.WorldConfig):
            --world.difficulty=open|mixed|cluttered picks a preset; --world.boxes_per_1600m2=[a,b],
            --world.interior_walls, --world.doorway_width_m, --world.steps, --world.ramps override it.
        bags: write the ROS1 bags.
        zarr: write the Hugging Face zarr layout.
        zarr_packing: "folders" (extracted), "tars" (as on the hub) or "both".
        jpeg_quality: JPEG quality of the images.
        overwrite: replace missions that already exist (otherwise refuse); only in a folder limo-synth wrote
            (one with its limo_synth.json manifest).
    """

    output_dir: Path = Path("synthetic_grandtour")
    missions: int = 2
    seed: int = 0
    duration_s: float = _MISSION.duration_s
    image_height: int = _MISSION.image_hw[0]
    image_width: int = _MISSION.image_hw[1]
    cameras: list[str] = field(default_factory=lambda: [c.removeprefix("hdr_") for c in _MISSION.cameras])
    camera_rate_hz: float = _MISSION.camera_rate_hz
    elevation_rate_hz: float = _MISSION.elevation_rate_hz
    world_size_m: float = _MISSION.world.size_m
    world: WorldConfig = field(default_factory=WorldConfig)
    bags: bool = _MISSION.write_bags
    zarr: bool = _MISSION.write_zarr
    zarr_packing: str = _MISSION.zarr_packing
    jpeg_quality: int = _MISSION.jpeg_quality
    overwrite: bool = _MISSION.overwrite

    def validate(self) -> None:
        """Raise ValueError naming the flag that is wrong (called by main, so errors are messages)."""
        if self.missions < 1:
            raise ValueError(f"--missions must be at least 1, got {self.missions}")
        if not (self.bags or self.zarr):
            raise ValueError("nothing to write: --bags=false and --zarr=false")
        unknown = [c for c in self.cameras if c not in CAMERAS]
        if unknown:
            raise ValueError(f"--cameras: unknown {unknown}; choose among {list(CAMERAS)}")
        if "front" not in self.cameras:
            raise ValueError(f"--cameras must include front, got {self.cameras}")
        if not 1 <= self.jpeg_quality <= 100:
            raise ValueError(f"--jpeg_quality must be in [1, 100], got {self.jpeg_quality}")

    def mission_config(self) -> SyntheticMissionConfig:
        return SyntheticMissionConfig(
            duration_s=self.duration_s,
            image_hw=(self.image_height, self.image_width),
            cameras=tuple(grandtour_camera_name(c) for c in self.cameras),
            camera_rate_hz=self.camera_rate_hz,
            elevation_rate_hz=self.elevation_rate_hz,
            world=dataclasses.replace(self.world, size_m=self.world_size_m),
            write_bags=self.bags,
            write_zarr=self.zarr,
            zarr_packing=self.zarr_packing,
            jpeg_quality=self.jpeg_quality,
            overwrite=self.overwrite,
        )


def main(argv: list[str] | None = None) -> int:
    cfg = parse_config(SynthConfig, argv, "limo-synth")
    if cfg is None:
        return 1
    try:
        cfg.validate()
        mission_cfg = cfg.mission_config()
        if cfg.overwrite:
            check_overwritable(cfg.output_dir, [SYNTH_MANIFEST_FILE])
        cfg.output_dir.mkdir(parents=True, exist_ok=True)
        for i in range(cfg.missions):
            start = time.perf_counter()
            m = generate_mission(cfg.output_dir, seed=cfg.seed + i, config=mission_cfg)
            print(
                f"mission {m.name} (seed {cfg.seed + i}): {len(m.truth.image_times['hdr_front'])} frames in "
                f"{time.perf_counter() - start:.1f} s"
                + (f"\n  bags:         {m.bag_dir}" if m.bag_dir else "")
                + (f"\n  zarr:         {m.zarr_dir}" if m.zarr_dir else "")
                + f"\n  ground truth: {m.ground_truth_npz}"
            )
    except (FileExistsError, ValueError) as err:
        print(f"limo-synth: error: {err}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
