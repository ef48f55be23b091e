"""Synthetic GrandTour missions: a world, an expert's drive through it, and its recording as GrandTour
records missions (ROS1 bags and/or the hub's zarr layout), with the ground truth saved beside them.

Everything the converters read is written the way GrandTour writes it (docs/DESIGN.md section 6), so the
converters, tests and the zero-download demo run on data whose truth is known to the millimetre.

Output layout of :func:`generate_mission` (``<mission>`` is a GrandTour-style timestamp name such as
``2025-01-07-10-42-17``)::

    <output_dir>/bags/<mission>/<mission>_{hdr_front,[hdr_left,hdr_right,]dlio,anymal_state,
                                           anymal_elevation,anymal_command,tf_minimal,tf_model}.bag
    <output_dir>/zarr/<mission>/...          (see lerobot_limo.sim.zarr_layout)
    <output_dir>/ground_truth/<mission>.npz, <mission>.json
    <output_dir>/limo_synth.json             the manifest: which missions this folder holds

The steps: :func:`build_ground_truth` (world, expert, odom offset, cameras, sensor times), then the
recorders: poses and commands, elevation maps (:mod:`.elevation`), images (:mod:`.render`), then the
ground truth is saved and everything is moved into place from a staging folder.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from dataclasses import asdict, dataclass, field, replace
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
from tqdm import tqdm

from lerobot_limo.camera import FRONT_HEIGHT, FRONT_WIDTH
from lerobot_limo.gridmap import MAP_SIZE_CELLS
from lerobot_limo.io_utils import replace_folder, write_json
from lerobot_limo.sim.elevation import ElevationWindow, simulate_elevation
from lerobot_limo.sim.expert import ExpertConfig, ExpertTrajectory, drive_expert
from lerobot_limo.sim.ground_truth import GroundTruth
from lerobot_limo.sim.render import HeightfieldRenderer, encode_jpeg
from lerobot_limo.sim.robot import (
    BASE_FRAME,
    CAMERA_NAMES,
    COMMAND_TOPIC,
    DLIO_TOPIC,
    ELEVATION_LAYER,
    ELEVATION_TOPIC,
    LIDAR_FRAME,
    MAP_FRAME,
    ODOM_FRAME,
    STATE_TOPIC,
    VARIANCE_LAYER,
    grandtour_camera,
    image_topic,
)
from lerobot_limo.sim.world import SyntheticWorld, WorldConfig, make_world
from lerobot_limo.sim.zarr_layout import ZARR_PACKINGS, ZarrMissionWriter

# The marker of a limo-synth output folder: what --overwrite may replace.
SYNTH_MANIFEST_FILE = "limo_synth.json"


@dataclass
class SyntheticMissionConfig:
    """What :func:`generate_mission` writes.

    Args:
        duration_s: mission length.
        image_hw: camera image size (height, width); K is scaled from the 1920 x 1280 calibration.
        cameras: which HDR cameras to render ("hdr_front", "hdr_left", "hdr_right").
        camera_rate_hz, dlio_rate_hz, state_rate_hz, elevation_rate_hz, command_rate_hz: topic rates.
        world: the procedural world (see :class:`WorldConfig`).
        elevation_size_m, elevation_resolution_m: the odom-aligned GridMap window around the robot.
        write_bags, write_zarr: which formats to write.
        zarr_packing: "folders" (extracted zarr groups and image folders), "tars" (only <topic>.tar, as on
            the hub) or "both".
        jpeg_quality: JPEG quality of the camera images.
        overwrite: replace an existing mission of the same name written by limo-synth (otherwise refuse).
        show_progress: tqdm bars while rendering.
        expert: how the synthetic operator drives (see :class:`ExpertConfig`).
    """

    duration_s: float = 60.0
    image_hw: tuple[int, int] = (FRONT_HEIGHT, FRONT_WIDTH)
    cameras: tuple[str, ...] = ("hdr_front",)
    camera_rate_hz: float = 10.0
    dlio_rate_hz: float = 10.0
    state_rate_hz: float = 20.0
    elevation_rate_hz: float = 15.0
    command_rate_hz: float = 20.0
    world: WorldConfig = field(default_factory=WorldConfig)
    elevation_size_m: float = 10.0
    elevation_resolution_m: float = 0.04
    write_bags: bool = True
    write_zarr: bool = True
    zarr_packing: str = "folders"
    jpeg_quality: int = 90
    overwrite: bool = False
    show_progress: bool = True
    expert: ExpertConfig = field(default_factory=ExpertConfig)

    def __post_init__(self):
        if self.duration_s < 5.0:
            raise ValueError(f"duration_s must be at least 5 s, got {self.duration_s}")
        unknown = [c for c in self.cameras if c not in CAMERA_NAMES]
        if unknown or not self.cameras or "hdr_front" not in self.cameras:
            raise ValueError(
                f"cameras must include 'hdr_front' and be among {CAMERA_NAMES}, got {self.cameras}"
            )
        if self.zarr_packing not in ZARR_PACKINGS:
            raise ValueError(f"zarr_packing must be 'folders', 'tars' or 'both', got {self.zarr_packing!r}")
        for name in (
            "camera_rate_hz",
            "dlio_rate_hz",
            "state_rate_hz",
            "elevation_rate_hz",
            "command_rate_hz",
        ):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")


@dataclass
class SyntheticMission:
    """Where a generated mission lies (``bag_dir``/``zarr_dir`` None when that format was not written)
    and its ground truth."""

    name: str
    bag_dir: Path | None
    zarr_dir: Path | None
    ground_truth_npz: Path
    ground_truth_json: Path
    truth: GroundTruth


@dataclass
class SensorTimes:
    """When each topic is sampled, in seconds from the mission start."""

    camera: np.ndarray
    dlio: np.ndarray
    state: np.ndarray
    elevation: np.ndarray
    command: np.ndarray


def mission_name_for(seed: int) -> str:
    """A GrandTour-style mission name (``YYYY-MM-DD-HH-MM-SS``), deterministic in the seed."""
    rng = np.random.default_rng(seed + 104729)
    start = datetime(2025, 1, 1, tzinfo=UTC).timestamp()
    stamp = start + int(rng.integers(0, 300 * 86400))
    return datetime.fromtimestamp(stamp, tz=UTC).strftime("%Y-%m-%d-%H-%M-%S")


def mission_start_time(name: str) -> float:
    """Unix seconds of a mission name ``YYYY-MM-DD-HH-MM-SS`` (read as UTC)."""
    try:
        return datetime.strptime(name, "%Y-%m-%d-%H-%M-%S").replace(tzinfo=UTC).timestamp()
    except ValueError:
        raise ValueError(f"mission name {name!r} is not of the GrandTour form YYYY-MM-DD-HH-MM-SS") from None


def _sample_times(t0: float, t1: float, rate_hz: float, phase_s: float) -> np.ndarray:
    n = int(np.floor((t1 - t0 - phase_s) * rate_hz)) + 1
    return t0 + phase_s + np.arange(max(n, 0)) / rate_hz


def sensor_times(cfg: SyntheticMissionConfig, t_end: float) -> SensorTimes:
    """Topic times of a mission of ``t_end`` seconds. Cameras start a little after the track and stop
    before its end, so every image time can be interpolated from the ground truth (and from DLIO)."""
    margin = 0.3
    return SensorTimes(
        camera=_sample_times(margin, t_end - margin, cfg.camera_rate_hz, 0.013),
        dlio=_sample_times(0.0, t_end, cfg.dlio_rate_hz, 0.0),
        state=_sample_times(0.0, t_end, cfg.state_rate_hz, 0.0),
        elevation=_sample_times(0.0, t_end, cfg.elevation_rate_hz, 0.021),
        command=_sample_times(0.0, t_end, cfg.command_rate_hz, 0.004),
    )


def build_ground_truth(
    name: str,
    seed: int,
    cfg: SyntheticMissionConfig,
    rng: np.random.Generator,
    world: SyntheticWorld | None = None,
    trajectory: ExpertTrajectory | None = None,
) -> tuple[GroundTruth, SensorTimes]:
    """The world (procedural unless given), the expert's drive (unless given), the odom offset (drawn from
    ``rng``), the cameras and the sensor times of one mission."""
    world = world if world is not None else make_world(seed, cfg.world)
    traj = trajectory if trajectory is not None else drive_expert(world, cfg.duration_s, seed, cfg.expert)
    if len(traj.t) < 2 or traj.t[0] != 0.0 or np.any(np.diff(traj.t) <= 0):
        raise ValueError("trajectory times must start at 0 and increase strictly")
    times = sensor_times(cfg, float(traj.t[-1]))
    # odom = dlio_map shifted and turned by a constant (a drift-free state estimator started elsewhere).
    odom_in_map = np.array([rng.uniform(-15, 15), rng.uniform(-15, 15), rng.uniform(-np.pi, np.pi)])
    t0 = mission_start_time(name)
    truth = GroundTruth(
        name=name,
        seed=seed,
        start_time=t0,
        world=world,
        trajectory=traj,
        odom_in_map=odom_in_map,
        cameras={c: grandtour_camera(c, cfg.image_hw) for c in cfg.cameras},
        image_times={c: t0 + times.camera for c in cfg.cameras},
    )
    return truth, times


def _mission_targets(output_dir: Path, name: str, cfg: SyntheticMissionConfig) -> dict[str, Path | None]:
    return {
        "bags": output_dir / "bags" / name if cfg.write_bags else None,
        "zarr": output_dir / "zarr" / name if cfg.write_zarr else None,
        "gt_npz": output_dir / "ground_truth" / f"{name}.npz",
        "gt_json": output_dir / "ground_truth" / f"{name}.json",
    }


def _is_synth_ground_truth(path: Path) -> bool:
    try:
        return "ground_truth_keys" in json.loads(path.read_text())
    except (OSError, ValueError):
        return False


def _check_targets(targets: dict[str, Path | None], name: str, overwrite: bool) -> None:
    """Refuse to replace a mission unless asked to, and never replace one limo-synth did not write (its
    ground-truth json is the marker)."""
    existing = [str(p) for p in targets.values() if p is not None and p.exists()]
    if not existing:
        return
    if not overwrite:
        raise FileExistsError(
            f"mission {name} already exists at {existing}; pass overwrite=True to replace it"
        )
    if not _is_synth_ground_truth(targets["gt_json"]):
        raise FileExistsError(
            f"{existing} exist but {targets['gt_json']} does not mark them as a limo-synth mission; refusing "
            "to replace them: choose another output folder or remove them yourself"
        )


def _record_poses(truth: GroundTruth, times: SensorTimes, bags) -> tuple:
    """DLIO and state odometry (both recorders need them); commands and static TF into the bags."""
    lidar = truth.lidar_odometry(times.dlio)
    state = truth.state_odometry(times.state)
    if bags is not None:
        traj = truth.trajectory
        bags.write_odometry(truth.start_time, lidar, state, truth.T_map_odom)
        v = np.interp(times.command, traj.t, traj.cmd_v)
        w = np.interp(times.command, traj.t, traj.cmd_w)
        bags.write_commands(truth.start_time, times.command, v, w)
        bags.write_static_tf(truth.start_time)
    return lidar, state


def _record_elevation(
    truth: GroundTruth,
    times: SensorTimes,
    cfg: SyntheticMissionConfig,
    bags,
    buffer_phase: np.ndarray,
) -> np.ndarray:
    """GridMaps into the bags as they come; the robot-centric crops (for the zarr) returned as one array."""
    crops = np.full((len(times.camera), MAP_SIZE_CELLS, MAP_SIZE_CELLS), np.nan, np.float32)
    for product in simulate_elevation(
        truth.world,
        truth.trajectory,
        truth.odom_in_map,
        truth.T_map_odom,
        times.elevation,
        times.camera,
        cfg.elevation_size_m,
        cfg.elevation_resolution_m,
        windows=bags is not None,
        crops=cfg.write_zarr,
    ):
        if isinstance(product, ElevationWindow):
            bags.add_elevation(truth.start_time, product, cfg.elevation_resolution_m, buffer_phase)
        else:
            crops[product.index] = product.elevation
    return crops


def _record_images(truth: GroundTruth, times: SensorTimes, cfg: SyntheticMissionConfig, bags, zarr) -> None:
    pose_cam, z_cam = truth.trajectory.at(times.camera)
    for c, camera in truth.cameras.items():
        renderer = HeightfieldRenderer(truth.world, camera)
        frames = tqdm(
            range(len(times.camera)), desc=f"{truth.name} {c}", unit="frame", disable=not cfg.show_progress
        )
        for k in frames:
            jpeg = encode_jpeg(renderer.render(pose_cam[k], float(z_cam[k])), cfg.jpeg_quality)
            if zarr is not None:
                zarr.add_image(c, k, jpeg)
            if bags is not None:
                bags.add_image(truth.start_time, float(times.camera[k]), k, camera, jpeg)
        if bags is not None:
            bags.finish_camera(c)


def _summary_extra(cfg: SyntheticMissionConfig, targets: dict[str, Path | None]) -> dict:
    """The recorders' side of the ground-truth json: topics, rates, files and the configuration."""
    return {
        "topics": {
            "dlio": {
                "topic": DLIO_TOPIC,
                "rate_hz": cfg.dlio_rate_hz,
                "frame_id": MAP_FRAME,
                "child_frame_id": LIDAR_FRAME,
            },
            "anymal_state": {
                "topic": STATE_TOPIC,
                "rate_hz": cfg.state_rate_hz,
                "frame_id": ODOM_FRAME,
                "child_frame_id": BASE_FRAME,
            },
            "anymal_elevation": {
                "topic": ELEVATION_TOPIC,
                "rate_hz": cfg.elevation_rate_hz,
                "frame_id": ODOM_FRAME,
                "layers": [ELEVATION_LAYER, VARIANCE_LAYER],
                "size_m": cfg.elevation_size_m,
                "resolution_m": cfg.elevation_resolution_m,
            },
            "anymal_command": {
                "topic": COMMAND_TOPIC,
                "rate_hz": cfg.command_rate_hz,
                "frame_id": BASE_FRAME,
            },
            **{
                c: {"topic": image_topic(c), "rate_hz": cfg.camera_rate_hz, "frame_id": c}
                for c in cfg.cameras
            },
        },
        "files": {
            "bags": str(targets["bags"]) if targets["bags"] else None,
            "zarr": str(targets["zarr"]) if targets["zarr"] else None,
        },
        "config": asdict(cfg),
    }


def _update_manifest(output_dir: Path, truth: GroundTruth) -> None:
    path = output_dir / SYNTH_MANIFEST_FILE
    try:
        manifest = json.loads(path.read_text())
    except (OSError, ValueError):
        manifest = {"generator": "limo-synth", "missions": {}}
    manifest["missions"][truth.name] = {"seed": truth.seed}
    write_json(path, manifest)


def generate_mission(
    output_dir: str | Path,
    seed: int = 0,
    name: str | None = None,
    config: SyntheticMissionConfig | None = None,
    *,
    given_world: SyntheticWorld | None = None,
    given_trajectory: ExpertTrajectory | None = None,
    **overrides,
) -> SyntheticMission:
    """Generate one synthetic GrandTour mission (bags, zarr and ground truth) under ``output_dir``.

    ``overrides`` set :class:`SyntheticMissionConfig` fields directly, e.g.
    ``generate_mission(out, seed=3, duration_s=20, image_hw=(320, 480))``. The mission is built in a
    temporary folder and moved into place at the end, so an interrupted run never leaves half a mission.
    ``given_world`` and ``given_trajectory`` replace the procedural world and the expert (tests build scenes
    whose answer is known by construction); a given trajectory sets the mission length.
    """
    cfg = config or SyntheticMissionConfig()
    if overrides:
        cfg = replace(cfg, **overrides)
    output_dir = Path(output_dir)
    name = name or mission_name_for(seed)
    targets = _mission_targets(output_dir, name, cfg)
    _check_targets(targets, name, cfg.overwrite)

    rng = np.random.default_rng(seed)
    truth, times = build_ground_truth(name, seed, cfg, rng, given_world, given_trajectory)
    # grid_map's circular-buffer phase (drawn after the odom offset: the order keeps missions reproducible).
    buffer_phase = rng.integers(0, int(round(cfg.elevation_size_m / cfg.elevation_resolution_m)), size=2)

    # Stage inside output_dir so the final moves are renames on one file system.
    output_dir.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".synth-{name}-", dir=output_dir))
    bags = None
    try:
        if cfg.write_bags:
            from lerobot_limo.sim.bags import GrandTourBagWriter  # rosbags only when bags are written

            bags = GrandTourBagWriter(staging / "bags", name, cfg.cameras)
        zarr = ZarrMissionWriter(staging / "zarr" / name, cfg.cameras) if cfg.write_zarr else None
        lidar, state = _record_poses(truth, times, bags)
        crops = _record_elevation(truth, times, cfg, bags, buffer_phase)
        _record_images(truth, times, cfg, bags, zarr)
        if bags is not None:
            bags.close()
        if zarr is not None:
            zarr.finish(
                name, truth.start_time, times.camera, truth.cameras, lidar, state, crops, cfg.zarr_packing
            )
        gt_npz, gt_json = truth.save(staging / "ground_truth", _summary_extra(cfg, targets))

        # Into place (over the mission's own earlier output, checked by _check_targets): folders through
        # replace_folder, files by one rename each.
        for key, src in (("bags", staging / "bags"), ("zarr", staging / "zarr" / name)):
            if targets[key] is not None:
                replace_folder(src, targets[key])
        targets["gt_npz"].parent.mkdir(parents=True, exist_ok=True)
        os.replace(gt_npz, targets["gt_npz"])
        os.replace(gt_json, targets["gt_json"])
        _update_manifest(output_dir, truth)
    finally:
        if bags is not None:
            bags.abort()  # no-op unless an error left a streamed bag open
        shutil.rmtree(staging, ignore_errors=True)

    return SyntheticMission(
        name=name,
        bag_dir=targets["bags"],
        zarr_dir=targets["zarr"],
        ground_truth_npz=targets["gt_npz"],
        ground_truth_json=targets["gt_json"],
        truth=truth,
    )


def generate_missions(
    output_dir: str | Path,
    missions: int = 2,
    seed: int = 0,
    config: SyntheticMissionConfig | None = None,
    **overrides,
) -> list[SyntheticMission]:
    """Generate ``missions`` missions with seeds ``seed, seed + 1, ...`` (distinct worlds and names)."""
    if missions < 1:
        raise ValueError(f"missions must be at least 1, got {missions}")
    return [generate_mission(output_dir, seed=seed + i, config=config, **overrides) for i in range(missions)]
