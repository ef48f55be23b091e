"""The GrandTour Hugging Face zarr release as a :class:`~converters.mission.Mission` (docs/DESIGN.md section 6).

Layout of one mission folder::

    <mission>/data/<topic>/            zarr v2 group (or <topic>.tar holding it): timestamp (float64, Unix s),
                                       odometry: pose_pos (n, 3), pose_orien (n, 4) x y z w;
                                       attributes: frame_id, topic, camera_info for cameras
    <mission>/data/elevation_map/      elevation (n, 200, 200): one robot-centric, yaw-aligned map per
                                       hdr_front frame (its own timestamp array if present)
    <mission>/images/<topic>/          NNNNNN.jpeg, NNNNNN = row in that topic's timestamp array
                                       (or images/<topic>.tar holding them)
    <mission>/metadata/*.yaml

Data tars are small and are extracted into a temporary folder; image tars are read member by member
without extracting. DLIO odometry is the LiDAR's pose: the base pose uses the exact base -> LiDAR transform
when the group's ``transform`` attribute gives it (parent "base", child = its ``child_frame_id``), and
otherwise the planar correction (yaw -pi/2, lever arm ignored) of the released LiMo code.
"""

from __future__ import annotations

import heapq
import math
import tarfile
import tempfile
import threading
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from converters.mission import (
    CameraInfo,
    ElevationMap,
    ImageRecord,
    MapRecord,
    Mission,
    MissionError,
    PoseTrack,
    Record,
)
from lerobot_limo.dataset_schema import ELEVATION_SHAPE
from lerobot_limo.gridmap import GridMap
from lerobot_limo.transforms import (
    invert,
    matrix_from_pose,
    matrix_from_se2,
    pose_sample_problems,
    se2_from_matrix,
)

CAMERA_TOPICS = {"front": "hdr_front", "left": "hdr_left", "right": "hdr_right"}
DLIO_CORRECTION = (0.0, 0.0, -math.pi / 2)


class _ImageSource:
    """JPEGs of one camera: a folder of NNNNNN.jpeg or a tar of them (read without extracting)."""

    def __init__(self, images_dir: Path, topic: str):
        self.folder = images_dir / topic
        self.tar_path = images_dir / f"{topic}.tar"
        self._tar: tarfile.TarFile | None = None
        self._members: dict[int, tarfile.TarInfo] = {}
        if self.folder.is_dir():
            self.kind = "folder"
        elif self.tar_path.is_file():
            self.kind = "tar"
        else:
            raise MissionError(f"no images for {topic}: neither {self.folder} nor {self.tar_path} exists")

    def _open_tar(self) -> None:
        if self._tar is None:
            try:
                self._tar = tarfile.open(self.tar_path)  # noqa: SIM115 - held open across reads, closed in close()
                for member in self._tar.getmembers():
                    stem = Path(member.name).stem
                    if member.isfile() and stem.isdigit():
                        self._members[int(stem)] = member
            except (tarfile.TarError, OSError, EOFError) as err:
                raise MissionError(
                    f"image archive {self.tar_path} is unreadable: {err} (truncated download?)"
                ) from None

    def read(self, index: int) -> bytes | None:
        if self.kind == "folder":
            path = self.folder / f"{index:06d}.jpeg"
            if not path.is_file():
                path = self.folder / f"{index:06d}.jpg"
            return path.read_bytes() if path.is_file() else None
        self._open_tar()
        member = self._members.get(index)
        if member is None:
            return None
        try:
            return self._tar.extractfile(member).read()
        except (tarfile.TarError, OSError, EOFError) as err:
            raise MissionError(f"image {member.name} in {self.tar_path} is unreadable: {err}") from None

    def close(self) -> None:
        if self._tar is not None:
            self._tar.close()
            self._tar = None


class _ChunkedRows:
    """Rows of a zarr array read one storage chunk at a time.

    Maps are wanted in time order, and a zarr read of a single row costs milliseconds (zarr decodes the whole
    chunk for it), so the chunk holding the last row asked for is kept.
    """

    def __init__(self, array):
        self.array = array
        self.block = max(1, int(array.chunks[0]))
        self._start = -1
        self._rows: np.ndarray | None = None
        self._lock = threading.Lock()

    def __getitem__(self, i: int) -> np.ndarray:
        start = (i // self.block) * self.block
        with self._lock:
            if start != self._start:
                self._rows = np.asarray(self.array[start : start + self.block])
                self._start = start
            return self._rows[i - start]


class GrandTourZarrMission(Mission):
    """One mission folder of the GrandTour zarr release.

    Args:
        folder: the mission folder (holding data/ and images/).
        pose_topic: odometry group under data/ for the base pose (DLIO by default).
        elevation_topic: group under data/ with robot-centric maps in ``elevation``.
        base_correction: ``[x, y, yaw]`` of the base in the odometry's child frame; None: from the group's
            ``transform`` attribute, else DLIO's -pi/2 for LiDAR odometry, identity for base odometry.
    """

    source = "grandtour_zarr"

    def __init__(
        self,
        folder: Path,
        pose_topic: str = "dlio_map_odometry",
        elevation_topic: str = "elevation_map",
        base_correction: tuple[float, float, float] | None = None,
    ):
        self.folder = Path(folder)
        if not (self.folder / "data").is_dir():
            raise MissionError(f"{self.folder} is not a GrandTour zarr mission: no data/ folder")
        self.name = self.folder.name
        self.pose_topic = pose_topic
        self.elevation_topic = elevation_topic
        self.base_correction = None if base_correction is None else tuple(base_correction)
        self.base_transform_used = ""
        self._tmp: tempfile.TemporaryDirectory | None = None
        self._groups: dict = {}
        self._images: dict[str, _ImageSource] = {}
        present = self.data_topics()
        self.cameras = tuple(c for c, t in CAMERA_TOPICS.items() if t in present)

    # ---- zarr groups (folders or tars)

    def data_topics(self) -> list[str]:
        data = self.folder / "data"
        names = {p.name for p in data.iterdir() if p.is_dir()}
        names |= {p.name[: -len(".tar")] for p in data.glob("*.tar")}
        return sorted(names)

    def _group(self, topic: str, role: str):
        if topic in self._groups:
            return self._groups[topic]
        import zarr

        folder = self.folder / "data" / topic
        tar_path = self.folder / "data" / f"{topic}.tar"
        if not folder.is_dir():
            if not tar_path.is_file():
                raise MissionError(
                    f"mission {self.name}: data/{topic} ({role}) is missing; topics present in "
                    f"{self.folder / 'data'}: {self.data_topics()}"
                )
            if self._tmp is None:
                self._tmp = tempfile.TemporaryDirectory(prefix=f"limo-zarr-{self.name}-")
            target = Path(self._tmp.name) / topic
            try:
                with tarfile.open(tar_path) as tar:
                    tar.extractall(target, filter="data")
            except (tarfile.TarError, OSError, EOFError) as err:
                raise MissionError(f"archive {tar_path} is unreadable: {err} (truncated download?)") from None
            # The tar holds either the group itself or a folder named after the topic.
            folder = target / topic if (target / topic).is_dir() else target
        try:
            group = zarr.open_group(str(folder), mode="r")
        except Exception as err:
            raise MissionError(f"mission {self.name}: {folder} is not a readable zarr group: {err}") from None
        self._groups[topic] = group
        return group

    @staticmethod
    def _array(group, key: str, where: str) -> np.ndarray:
        if key not in group:
            raise MissionError(f"zarr group {where} has no array {key!r}; it has {sorted(group.keys())}")
        return np.asarray(group[key][...])

    # ---- Mission

    def pose_track(self) -> PoseTrack:
        group = self._group(self.pose_topic, "pose")
        where = f"{self.folder}/data/{self.pose_topic}"
        times = self._array(group, "timestamp", where).astype(np.float64)
        pos = self._array(group, "pose_pos", where)
        quat = self._array(group, "pose_orien", where)
        if not (len(times) == len(pos) == len(quat)):
            raise MissionError(
                f"{where}: timestamp, pose_pos, pose_orien lengths differ ({len(times)}, {len(pos)}, {len(quat)})"
            )
        if pos.ndim != 2 or pos.shape[1] != 3 or quat.ndim != 2 or quat.shape[1] != 4:
            raise MissionError(
                f"{where}: pose_pos must be (n, 3) and pose_orien (n, 4), got {pos.shape}, {quat.shape}"
            )
        keep = np.isfinite(times)
        if (~keep).any():
            self.read_log.add(f"pose samples dropped ({where}): non-finite timestamp", int((~keep).sum()))
        for reason, mask in pose_sample_problems(pos, quat).items():
            if (mask & keep).any():
                self.read_log.add(
                    f"pose samples dropped ({where}): {reason}", int((mask & keep).sum()), times[mask & keep]
                )
            keep &= ~mask
        if keep.sum() < 2:
            raise MissionError(f"{where}: {int(keep.sum())} usable of {len(times)} odometry samples")
        times, pos, quat = times[keep], pos[keep], quat[keep]
        mats = matrix_from_pose(pos, quat) @ self._child_to_base(group)
        frame_id = str(
            group.attrs.get("frame_id", "dlio_map" if self.pose_topic.startswith("dlio") else "odom")
        )
        track = PoseTrack.from_samples(
            times, se2_from_matrix(mats), frame_id.lstrip("/"), source=self.pose_topic
        )
        if len(track) < 2:
            raise MissionError(f"{where}: fewer than two usable odometry samples")
        return track

    def _child_to_base(self, group) -> np.ndarray:
        """``T_child_base``: the group's ``transform`` attribute when it is base -> child, else a correction."""
        if self.base_correction is not None:
            self.base_transform_used = f"given correction {list(self.base_correction)}"
            return matrix_from_se2(np.asarray(self.base_correction))
        child = str(group.attrs.get("child_frame_id", "")).lstrip("/")
        attr = group.attrs.get("transform")
        if isinstance(attr, dict) and attr.get("parent") == "base" and child and attr.get("child") == child:
            try:
                T_base_child = matrix_from_pose(
                    np.asarray(attr["translation"]), np.asarray(attr["rotation_xyzw"])
                )
            except (KeyError, ValueError) as err:
                raise MissionError(
                    f"data/{self.pose_topic}: unreadable 'transform' attribute {attr!r}: {err}"
                ) from None
            self.base_transform_used = f"exact base -> {child} from the group's transform attribute"
            return invert(T_base_child)
        if child == "base" or (not child and not self.pose_topic.startswith("dlio")):
            self.base_transform_used = "identity (the odometry is of the base)"
            return np.eye(4)
        self.base_transform_used = f"planar correction {list(DLIO_CORRECTION)} (LiDAR yaw, lever arm ignored)"
        return matrix_from_se2(np.asarray(DLIO_CORRECTION))

    def map_pose_track(self) -> PoseTrack | None:
        return None  # maps are robot-centric already

    def has_elevation(self) -> bool:
        return self.elevation_topic in self.data_topics()

    def elevation_problem(self) -> str:
        return (
            f"data/{self.elevation_topic} (elevation maps) is missing; topics present in "
            f"{self.folder / 'data'}: {self.data_topics()}"
        )

    def camera_info(self, camera: str) -> CameraInfo | None:
        topic = CAMERA_TOPICS[camera]
        if topic not in self.data_topics():
            return None
        info = self._group(topic, f"camera {camera}").attrs.get("camera_info")
        if not info:
            return None
        return CameraInfo(
            width=int(info.get("width", 0)),
            height=int(info.get("height", 0)),
            K=np.asarray(info.get("K"), dtype=float).reshape(3, 3),
            D=np.asarray(info.get("D", []), dtype=float),
            distortion_model=str(info.get("distortion_model", "")),
            frame_id=str(info.get("frame_id", "")),
        )

    def expected_frames(self, camera: str = "front") -> int | None:
        try:
            return len(self._camera_times(camera)) if camera in self.cameras else None
        except MissionError:
            return None

    def time_span(self, camera: str = "front") -> tuple[float, float] | None:
        """First and last image time of ``camera`` (its timestamp array; no image read)."""
        try:
            times = self._camera_times(camera) if camera in self.cameras else None
        except MissionError:
            return None
        return (float(times[0]), float(times[-1])) if times is not None and len(times) else None

    def _camera_times(self, camera: str) -> np.ndarray:
        topic = CAMERA_TOPICS[camera]
        return self._array(
            self._group(topic, f"camera {camera}"), "timestamp", f"{self.folder}/data/{topic}"
        ).astype(np.float64)

    def records(self, cameras: tuple[str, ...], with_elevation: bool) -> Iterator[Record]:
        streams = []
        for cam in cameras:
            times = self._camera_times(cam)
            if cam not in self._images:
                self._images[cam] = _ImageSource(self.folder / "images", CAMERA_TOPICS[cam])
            streams.append(self._image_stream(cam, times))
        if with_elevation:
            streams.append(self._map_stream())
        yield from heapq.merge(*streams, key=lambda r: r.stamp)

    def _image_stream(self, cam: str, times: np.ndarray) -> Iterator[ImageRecord]:
        source = self._images[cam]
        for i, t in enumerate(times):
            payload = source.read(i)
            if payload is None:
                raise MissionError(
                    f"mission {self.name}: image {i:06d} of {CAMERA_TOPICS[cam]} is missing "
                    f"({source.folder if source.kind == 'folder' else source.tar_path})"
                )
            yield ImageRecord(cam, float(t), i, payload)

    def _map_stream(self) -> Iterator[MapRecord]:
        group = self._group(self.elevation_topic, "elevation maps")
        where = f"{self.folder}/data/{self.elevation_topic}"
        if "elevation" not in group:
            raise MissionError(f"zarr group {where} has no array 'elevation'; it has {sorted(group.keys())}")
        maps = group["elevation"]
        if tuple(maps.shape[1:]) != ELEVATION_SHAPE:
            raise MissionError(
                f"{where}/elevation has maps of shape {maps.shape[1:]}, expected {ELEVATION_SHAPE}"
            )
        if "timestamp" in group:
            times = np.asarray(group["timestamp"][...], dtype=np.float64)
        else:
            times = self._camera_times("front")  # one map per hdr_front frame
        if len(times) != maps.shape[0]:
            raise MissionError(f"{where}: {maps.shape[0]} maps but {len(times)} timestamps")

        rows = _ChunkedRows(maps)

        def decoder(i: int, t: float):
            return lambda: ElevationMap(
                float(t), GridMap.robot_centric(np.asarray(rows[i], np.float32)), "base", robot_centric=True
            )

        for i, t in enumerate(times):
            yield MapRecord(float(t), i, decoder(i, t))

    def description(self) -> dict:
        return {
            "path": str(self.folder),
            "pose_topic": self.pose_topic,
            "elevation_topic": self.elevation_topic,
            "base_transform": self.base_transform_used,
            "data_topics": self.data_topics(),
        }

    def close(self) -> None:
        for source in self._images.values():
            source.close()
        self._images.clear()
        self._groups.clear()
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None


def find_zarr_missions(path: Path) -> list[Path]:
    """Mission folders: ``path`` itself if it holds data/, else its sub-folders that do."""
    path = Path(path)
    if not path.is_dir():
        raise MissionError(f"GrandTour zarr source {path} is not a folder")
    if (path / "data").is_dir():
        return [path]
    missions = sorted(p for p in path.iterdir() if (p / "data").is_dir())
    if not missions:
        raise MissionError(f"no GrandTour zarr missions (folders with data/ and images/) under {path}")
    return missions
