"""The Hugging Face zarr recorder of a synthetic mission: GrandTour's hub layout (docs/DESIGN.md section 6).

::

    <mission>/data/<topic>/              zarr v2 groups (and/or <topic>.tar)
    <mission>/images/<camera>/NNNNNN.jpeg  (and/or <camera>.tar)
    <mission>/metadata/{mission,tf_static}.yaml
"""

from __future__ import annotations

import shutil
import tarfile
from pathlib import Path

import numpy as np
import yaml

from lerobot_limo.camera import FisheyeCamera
from lerobot_limo.sim.ground_truth import Odometry
from lerobot_limo.sim.robot import (
    BASE_FRAME,
    BOX_FRAME,
    CAMERA_NAMES,
    DLIO_TOPIC,
    LIDAR_FRAME,
    MAP_FRAME,
    ODOM_FRAME,
    STATE_TOPIC,
    T_BASE_BOX,
    T_BASE_LIDAR,
    T_BOX_LIDAR,
    camera_mount,
    image_topic,
)
from lerobot_limo.transforms import pose_from_matrix

ZARR_PACKINGS = ("folders", "tars", "both")


class ZarrMissionWriter:
    """One mission folder in the hub's zarr layout: images as they are rendered (:meth:`add_image`), the
    rest at the end (:meth:`finish`)."""

    def __init__(self, mission_dir: Path, cameras: tuple[str, ...]):
        self.mission_dir = mission_dir
        self.image_dirs = {c: mission_dir / "images" / c for c in cameras}
        for folder in self.image_dirs.values():
            folder.mkdir(parents=True)

    def add_image(self, camera: str, k: int, jpeg: bytes) -> None:
        (self.image_dirs[camera] / f"{k:06d}.jpeg").write_bytes(jpeg)

    def finish(
        self,
        name: str,
        t0: float,
        t_cam: np.ndarray,
        cameras: dict[str, FisheyeCamera],
        lidar: Odometry,
        state: Odometry,
        elevation: np.ndarray,
        packing: str = "folders",
    ) -> None:
        """Write the data groups (camera timestamps, DLIO and state odometry, robot-centric elevation at the
        ``hdr_front`` times), the metadata, and pack tars as ``packing`` asks ("folders", "tars", "both")."""
        mission_dir = self.mission_dir
        data = mission_dir / "data"
        data.mkdir(parents=True, exist_ok=True)
        seq = np.arange(len(t_cam), dtype=np.int64)
        for c, camera in cameras.items():
            _write_zarr_group(
                data / c,
                {"timestamp": t0 + t_cam, "sequence_id": seq},
                {
                    "topic": image_topic(c),
                    "frame_id": c,
                    "camera_info": camera.camera_info(),
                    "transform": _transform_attr(camera.T_base_camera, BASE_FRAME, c),
                },
            )

        def odometry_arrays(odometry: Odometry):
            pos, quat = pose_from_matrix(odometry.T)
            return {
                "timestamp": t0 + odometry.t,
                "sequence_id": np.arange(len(odometry.t), dtype=np.int64),
                "pose_pos": pos,
                "pose_orien": quat,
                "twist_linear": odometry.linear,
                "twist_angular": odometry.angular,
            }

        _write_zarr_group(
            data / "dlio_map_odometry",
            odometry_arrays(lidar),
            {
                "topic": DLIO_TOPIC,
                "frame_id": MAP_FRAME,
                "child_frame_id": LIDAR_FRAME,
                "transform": _transform_attr(T_BASE_LIDAR, BASE_FRAME, LIDAR_FRAME),
            },
        )
        _write_zarr_group(
            data / "anymal_state_odometry",
            odometry_arrays(state),
            {"topic": STATE_TOPIC, "frame_id": ODOM_FRAME, "child_frame_id": BASE_FRAME},
        )
        _write_zarr_group(
            data / "elevation_map",
            {"timestamp": t0 + t_cam, "sequence_id": seq, "elevation": elevation},
            {
                "frame_id": BASE_FRAME,
                "description": "robot-centric, yaw-aligned elevation in the dlio_map height datum, one per "
                "hdr_front frame; [x_idx, y_idx], 200 x 200 cells of 0.04 m, cell (0, 0) at (-4 m, -4 m); "
                "NaN unknown",
                "resolution": 0.04,
                "image_topic": "hdr_front",
            },
        )
        meta = mission_dir / "metadata"
        meta.mkdir(exist_ok=True)
        (meta / "mission.yaml").write_text(
            yaml.safe_dump(
                {
                    "mission": name,
                    "synthetic": True,
                    "start_time": float(t0),
                    "end_time": float(t0 + max(lidar.t[-1], state.t[-1])),
                    "topics": sorted(p.name for p in data.iterdir()),
                },
                sort_keys=False,
            )
        )
        static = {
            f"{BASE_FRAME}->{BOX_FRAME}": _transform_attr(T_BASE_BOX, BASE_FRAME, BOX_FRAME),
            f"{BOX_FRAME}->{LIDAR_FRAME}": _transform_attr(T_BOX_LIDAR, BOX_FRAME, LIDAR_FRAME),
            **{f"{BOX_FRAME}->{c}": _transform_attr(camera_mount(c), BOX_FRAME, c) for c in CAMERA_NAMES},
        }
        (meta / "tf_static.yaml").write_text(yaml.safe_dump(static, sort_keys=False))

        if packing in ("tars", "both"):
            for parent in (data, mission_dir / "images"):
                for folder in sorted(p for p in parent.iterdir() if p.is_dir()):
                    _tar_folder(folder, parent / f"{folder.name}.tar")
                    if packing == "tars":
                        shutil.rmtree(folder)


def _transform_attr(T: np.ndarray, parent: str, child: str) -> dict:
    xyz, q = pose_from_matrix(T)
    return {"parent": parent, "child": child, "translation": xyz.tolist(), "rotation_xyzw": q.tolist()}


def _write_zarr_group(path: Path, arrays: dict[str, np.ndarray], attrs: dict) -> None:
    import zarr

    group = zarr.open_group(str(path), mode="w", zarr_format=2)
    for name, data in arrays.items():
        chunks = (min(len(data), 64), *data.shape[1:]) if data.ndim > 1 else (min(len(data), 4096),)
        group.create_array(name, data=data, chunks=tuple(max(1, c) for c in chunks))
    group.attrs.update(attrs)


def _tar_folder(folder: Path, tar_path: Path) -> None:
    """Pack ``folder`` as ``<folder name>/...`` (what the hub's tars contain), deterministically."""
    with tarfile.open(tar_path, "w") as tar:
        for p in sorted(folder.rglob("*")):
            info = tar.gettarinfo(str(p), arcname=str(p.relative_to(folder.parent)))
            info.mtime, info.uid, info.gid, info.uname, info.gname = 0, 0, 0, "", ""
            if p.is_file():
                with p.open("rb") as f:
                    tar.addfile(info, f)
            else:
                tar.addfile(info)
        # An empty group folder still needs its own entry.
        if not any(folder.iterdir()):
            info = tar.gettarinfo(str(folder), arcname=folder.name)
            info.mtime = 0
            tar.addfile(info)
