"""The ground truth of a synthetic mission, in one object: the world, the expert's trajectory, the odom
offset, the cameras and when each image was taken. Saved beside the mission as
``ground_truth/<mission>.npz`` (arrays) and ``ground_truth/<mission>.json`` (the same facts readable, plus
the topics and configuration the recorders used), and loaded back with :func:`load_ground_truth`.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lerobot_limo import se2
from lerobot_limo.camera import FisheyeCamera
from lerobot_limo.io_utils import json_default
from lerobot_limo.sim.expert import ExpertTrajectory
from lerobot_limo.sim.robot import BASE_FRAME, LIDAR_FRAME, MAP_FRAME, ODOM_FRAME, T_BASE_LIDAR
from lerobot_limo.sim.world import SyntheticWorld
from lerobot_limo.transforms import make_transform, matrix_from_se2, yaw_rotation

# What each array of the npz holds (also written into the json as "ground_truth_keys").
NPZ_KEYS = {
    "world_height": "(nx, ny) float32 heights in dlio_map, [x_idx, y_idx], cell (0,0) corner at world_origin_xy",
    "world_obstacle": "(nx, ny) bool, cells the expert must not enter",
    "trajectory_t": "(N,) Unix seconds, expert rate",
    "trajectory_pose": "(N, 3) base [x, y, yaw] in dlio_map",
    "trajectory_z": "(N,) base height in dlio_map",
    "image_times_<camera>": "(M,) Unix seconds of each image (header.stamp; zarr timestamp)",
    "T_map_odom": "4x4 pose of odom in dlio_map",
    "T_base_lidar": "4x4 pose of hesai_lidar in base",
    "T_base_<camera>": "4x4 pose of the camera optical frame in base",
}


@dataclass
class Odometry:
    """A sensor's true odometry: times ``t`` (s from the mission start), poses ``T`` ``(N, 4, 4)`` and the
    twist ``(N, 3)`` in the child frame."""

    t: np.ndarray
    T: np.ndarray
    linear: np.ndarray
    angular: np.ndarray


@dataclass
class GroundTruth:
    """Everything known about a synthetic mission by construction.

    ``trajectory`` times are seconds from ``start_time`` (Unix seconds of the mission's first instant);
    ``image_times`` are Unix seconds. ``odom_in_map`` is the constant pose ``[x, y, yaw]`` of ``odom`` in
    ``dlio_map`` (a drift-free state estimator started elsewhere; no z offset).
    """

    name: str
    seed: int
    start_time: float
    world: SyntheticWorld
    trajectory: ExpertTrajectory
    odom_in_map: np.ndarray
    cameras: dict[str, FisheyeCamera]
    image_times: dict[str, np.ndarray]

    @property
    def T_map_odom(self) -> np.ndarray:
        x, y, yaw = (float(v) for v in self.odom_in_map)
        return make_transform((x, y, 0.0), yaw_rotation(yaw))

    @property
    def T_base_lidar(self) -> np.ndarray:
        return T_BASE_LIDAR

    @property
    def T_base_camera(self) -> dict[str, np.ndarray]:
        return {c: camera.T_base_camera for c, camera in self.cameras.items()}

    @property
    def trajectory_t(self) -> np.ndarray:
        """Unix seconds of the trajectory samples."""
        return self.start_time + self.trajectory.t

    @property
    def trajectory_pose(self) -> np.ndarray:
        return self.trajectory.pose

    @property
    def trajectory_z(self) -> np.ndarray:
        return self.trajectory.z

    def base_pose_at(self, t: np.ndarray) -> np.ndarray:
        """Ground-truth base pose ``[x, y, yaw]`` in ``dlio_map`` at Unix times ``t`` (interpolated)."""
        return se2.interpolate_poses(self.trajectory_t, self.trajectory_pose, np.asarray(t, dtype=np.float64))

    def lidar_odometry(self, t_rel: np.ndarray) -> Odometry:
        """``hesai_lidar`` in ``dlio_map`` at times ``t_rel`` (what DLIO reports)."""
        pose, z = self.trajectory.at(t_rel)
        lin_b, ang_b = self.trajectory.body_velocity(t_rel)
        R_bl, lever = T_BASE_LIDAR[:3, :3], T_BASE_LIDAR[:3, 3]
        lin = (lin_b + np.cross(ang_b, lever)) @ R_bl  # R_bl^T v per row
        return Odometry(t_rel, matrix_from_se2(pose, z) @ T_BASE_LIDAR, lin, ang_b @ R_bl)

    def state_odometry(self, t_rel: np.ndarray) -> Odometry:
        """``base`` in ``odom`` at times ``t_rel`` (what the state estimator reports)."""
        pose, z = self.trajectory.at(t_rel)
        lin, ang = self.trajectory.body_velocity(t_rel)
        return Odometry(t_rel, np.linalg.inv(self.T_map_odom) @ matrix_from_se2(pose, z), lin, ang)

    def save(self, folder: str | Path, extra: dict | None = None) -> tuple[Path, Path]:
        """Write ``<folder>/<name>.npz`` and ``<folder>/<name>.json``; ``extra`` entries (topics, files,
        configuration) go into the json. Returns both paths."""
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        npz, js = folder / f"{self.name}.npz", folder / f"{self.name}.json"
        world, traj = self.world, self.trajectory
        np.savez_compressed(
            npz,
            world_height=world.data,
            world_obstacle=world.obstacle,
            world_resolution=np.float64(world.resolution),
            world_origin_xy=np.array(world.origin_xy),
            trajectory_t=self.trajectory_t,
            trajectory_pose=traj.pose,
            trajectory_z=traj.z,
            command_v=traj.cmd_v,
            command_w=traj.cmd_w,
            T_map_odom=self.T_map_odom,
            T_base_lidar=self.T_base_lidar,
            # What load() needs to rebuild the object exactly (times from the start, cameras, offset).
            seed=np.int64(self.seed),
            start_time=np.float64(self.start_time),
            trajectory_t_from_start=traj.t,
            odom_in_map=np.asarray(self.odom_in_map, dtype=np.float64),
            **{f"image_times_{c}": t for c, t in self.image_times.items()},
            **{f"T_base_{c}": cam.T_base_camera for c, cam in self.cameras.items()},
            **{f"camera_size_{c}": np.array([cam.height, cam.width]) for c, cam in self.cameras.items()},
            **{f"camera_K_{c}": np.array(cam.K) for c, cam in self.cameras.items()},
            **{f"camera_D_{c}": np.array(cam.D) for c, cam in self.cameras.items()},
        )
        summary = {
            "mission": self.name,
            "seed": self.seed,
            "start_time": self.start_time,
            "duration_s": float(traj.t[-1]),
            "frames": {
                "world": MAP_FRAME,
                "odom": ODOM_FRAME,
                "base": BASE_FRAME,
                "lidar": LIDAR_FRAME,
                "note": "dlio_map is the world frame; odom = dlio_map shifted by T_map_odom (no z offset)",
            },
            "T_map_odom": self.T_map_odom.tolist(),
            "odom_offset_xy_yaw": np.asarray(self.odom_in_map).tolist(),
            "T_base_lidar": self.T_base_lidar.tolist(),
            "cameras": {
                c: {**cam.camera_info(), "T_base_camera": cam.T_base_camera.tolist()}
                for c, cam in self.cameras.items()
            },
            **(extra or {}),
            "ground_truth_keys": NPZ_KEYS,
        }
        js.write_text(json.dumps(summary, indent=2, default=json_default))
        return npz, js


def load_ground_truth(path: str | Path) -> GroundTruth:
    """Read ``ground_truth/<mission>.npz`` written by :meth:`GroundTruth.save`.

    The world comes back without its colours (they are not stored), so it cannot be rendered.
    """
    path = Path(path)
    with np.load(path) as f:
        d = {k: f[k] for k in f.files}
    missing = [k for k in ("seed", "start_time", "trajectory_t_from_start", "odom_in_map") if k not in d]
    if missing:
        raise ValueError(f"{path}: not a limo-synth ground truth of this version (missing {missing})")
    cameras = {
        c: FisheyeCamera(
            c,
            int(d[f"camera_size_{c}"][1]),
            int(d[f"camera_size_{c}"][0]),
            tuple(float(v) for v in d[f"camera_K_{c}"]),
            tuple(float(v) for v in d[f"camera_D_{c}"]),
            d[f"T_base_{c}"],
        )
        for c in (k.removeprefix("camera_K_") for k in d if k.startswith("camera_K_"))
    }
    world = SyntheticWorld(
        d["world_height"],
        float(d["world_resolution"]),
        tuple(d["world_origin_xy"].tolist()),
        d["world_obstacle"],
    )
    trajectory = ExpertTrajectory(
        d["trajectory_t_from_start"], d["trajectory_pose"], d["trajectory_z"], d["command_v"], d["command_w"]
    )
    return GroundTruth(
        name=path.stem,
        seed=int(d["seed"]),
        start_time=float(d["start_time"]),
        world=world,
        trajectory=trajectory,
        odom_in_map=d["odom_in_map"],
        cameras=cameras,
        image_times={k.removeprefix("image_times_"): v for k, v in d.items() if k.startswith("image_times_")},
    )


def true_elevation_fn(dataset_meta: dict, ground_truth_files: dict[str, str | Path]):
    """Ground-truth evaluation maps of a dataset converted from synthetic missions.

    Returns ``fn(episode_index, state [x, y, yaw], stored map) -> (200, 200)``, the `ElevationFn` of
    ``lerobot_limo.evaluation``: the mission's true heightfield cropped robot-centric at the frame's pose, in
    place of the robot's own (noisy, partly unknown) map. ``dataset_meta`` is the dataset's meta/limo.json
    (its ``episodes`` name each episode's mission); ``ground_truth_files`` maps a mission name to its npz.
    Worlds are loaded once per mission, on first use.
    """
    from lerobot_limo.gridmap import robot_centric_crop

    episode_mission = {int(e["episode_index"]): e["mission"] for e in dataset_meta["episodes"]}
    worlds: dict[str, SyntheticWorld] = {}

    def fn(episode: int, state: np.ndarray, stored) -> np.ndarray:
        mission = episode_mission[int(episode)]
        if mission not in worlds:
            worlds[mission] = load_ground_truth(ground_truth_files[mission]).world
        return robot_centric_crop(worlds[mission], state).astype(np.float32)

    return fn
