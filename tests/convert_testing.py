"""Tiny GrandTour-format recordings for the converter tests (ROS1 and ROS2), with their ground truth.

The robot drives a constant-curvature arc (analytic poses); the world is flat ground with one 0.3 m box.
Topics, types and frames follow docs/DESIGN.md section 6: DLIO odometry of the LiDAR frame (yaw +90 deg from the base,
optionally a lever arm) in ``dlio_map``, state-estimator odometry ``odom -> base``, GridMaps in ``odom`` with
a non-zero circular-buffer start, JPEG CompressedImages with CameraInfo, and /tf_static.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from converters import ros_types
from lerobot_limo import se2

SPEED = 0.6  # m/s
TURN = 0.15  # rad/s
BOX_ODOM = (2.0, 3.0, 1.2, 2.0)  # x0, x1, y0, y1 in the odom frame
BOX_HEIGHT = 0.3
ODOM_IN_DLIO = np.array([1.5, -0.7, 0.4])  # pose of the odom frame in dlio_map
T_BASE_HESAI_YAW = np.pi / 2


def base_pose_odom(t: np.ndarray) -> np.ndarray:
    """Ground-truth base pose [x, y, yaw] in odom at times t (s since start)."""
    t = np.asarray(t, dtype=np.float64)
    r = SPEED / TURN
    return np.stack([r * np.sin(TURN * t), r * (1 - np.cos(TURN * t)), se2.wrap_angle(TURN * t)], axis=-1)


def height_odom(xy: np.ndarray) -> np.ndarray:
    x0, x1, y0, y1 = BOX_ODOM
    inside = (xy[..., 0] >= x0) & (xy[..., 0] <= x1) & (xy[..., 1] >= y0) & (xy[..., 1] <= y1)
    return np.where(inside, BOX_HEIGHT, 0.0)


def distance_to_box_edge(xy: np.ndarray) -> np.ndarray:
    x0, x1, y0, y1 = BOX_ODOM
    dx = np.minimum(np.abs(xy[..., 0] - x0), np.abs(xy[..., 0] - x1))
    dy = np.minimum(np.abs(xy[..., 1] - y0), np.abs(xy[..., 1] - y1))
    return np.minimum(dx, dy)


@dataclass
class Recording:
    duration_s: float = 12.0
    t0: float = 1_700_000_000.0
    image_hz: float = 10.0
    odom_hz: float = 20.0
    map_hz: float = 5.0
    image_hw: tuple[int, int] = (64, 96)
    lever_arm: float = 0.0  # LiDAR x offset in the base frame
    with_tf_static: bool = True
    with_maps: bool = True
    map_cells: int = 150  # 6 m at 4 cm
    shuffle_odometry: bool = False  # write odometry messages out of order
    image_times: np.ndarray | None = None  # override (relative seconds)
    cameras: tuple[str, ...] = ("front",)
    with_tf_dynamic: bool = False  # /tf odom -> base at the odometry rate
    image_stamp_offsets: dict = field(default_factory=dict)  # image k: header stamp shifted (bag time kept)
    corrupt_images: tuple[int, ...] = ()  # image k carries bytes that are not a JPEG
    odometry_gap: tuple[float, float] | None = None  # no odometry in [a, b) (relative seconds)
    extra: dict = field(default_factory=dict)

    def times(self, hz: float) -> np.ndarray:
        return np.arange(0.0, self.duration_s, 1.0 / hz)

    def frame_times(self) -> np.ndarray:
        return self.image_times if self.image_times is not None else self.times(self.image_hz) + 0.013


def _image(k: int, hw: tuple[int, int]) -> bytes:
    img = np.zeros((*hw, 3), dtype=np.uint8)
    img[..., 0] = (k * 7) % 256
    img[: hw[0] // 2, :, 1] = 200
    ok, buf = cv2.imencode(".jpg", img)
    assert ok
    return buf.tobytes()


def _header(ts, t_abs: float, frame: str):
    return ros_types.make_header(ts, int(round(t_abs * 1e9)), frame)


def _odometry(ts, t_abs: float, parent: str, child: str, pose3: np.ndarray):
    T = ts.types
    q = (0.0, 0.0, np.sin(pose3[2] / 2), np.cos(pose3[2] / 2))
    pose = T["geometry_msgs/msg/PoseWithCovariance"](
        pose=T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=float(pose3[0]), y=float(pose3[1]), z=0.0),
            orientation=T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=float(q[2]), w=float(q[3])),
        ),
        covariance=np.zeros(36),
    )
    twist = T["geometry_msgs/msg/TwistWithCovariance"](
        twist=T["geometry_msgs/msg/Twist"](
            linear=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
            angular=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
        ),
        covariance=np.zeros(36),
    )
    return T["nav_msgs/msg/Odometry"](
        header=_header(ts, t_abs, parent), child_frame_id=child, pose=pose, twist=twist
    )


def _tf_static(ts, t_abs: float, lever_arm: float):
    T = ts.types
    q = (0.0, 0.0, np.sin(T_BASE_HESAI_YAW / 2), np.cos(T_BASE_HESAI_YAW / 2))
    tr = T["geometry_msgs/msg/TransformStamped"](
        header=_header(ts, t_abs, "base"),
        child_frame_id="hesai_lidar",
        transform=T["geometry_msgs/msg/Transform"](
            translation=T["geometry_msgs/msg/Vector3"](x=lever_arm, y=0.0, z=0.2),
            rotation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=float(q[2]), w=float(q[3])),
        ),
    )
    return T["tf2_msgs/msg/TFMessage"](transforms=[tr])


def _tf(ts, t_abs: float, parent: str, child: str, pose3: np.ndarray):
    T = ts.types
    tr = T["geometry_msgs/msg/TransformStamped"](
        header=_header(ts, t_abs, parent),
        child_frame_id=child,
        transform=T["geometry_msgs/msg/Transform"](
            translation=T["geometry_msgs/msg/Vector3"](x=float(pose3[0]), y=float(pose3[1]), z=0.0),
            rotation=T["geometry_msgs/msg/Quaternion"](
                x=0.0, y=0.0, z=float(np.sin(pose3[2] / 2)), w=float(np.cos(pose3[2] / 2))
            ),
        ),
    )
    return T["tf2_msgs/msg/TFMessage"](transforms=[tr])


def _camera_info(ts, t_abs: float, hw):
    T = ts.types
    K = np.array([50.0, 0, hw[1] / 2, 0, 50.0, hw[0] / 2, 0, 0, 1])
    fields = {f for f, _ in ts.fielddefs["sensor_msgs/msg/CameraInfo"][1]}
    kw = {
        "header": _header(ts, t_abs, "hdr_front"),
        "height": hw[0],
        "width": hw[1],
        "distortion_model": "equidistant",
        "binning_x": 0,
        "binning_y": 0,
        "roi": T["sensor_msgs/msg/RegionOfInterest"](
            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
        ),
    }
    names = ("d", "k", "r", "p") if "k" in fields else ("D", "K", "R", "P")
    kw.update(
        {
            names[0]: np.array([-0.06, 0.003, -0.001, 0.0]),
            names[1]: K,
            names[2]: np.eye(3).reshape(-1),
            names[3]: np.concatenate([K.reshape(3, 3), np.zeros((3, 1))], axis=1).reshape(-1),
        }
    )
    return T["sensor_msgs/msg/CameraInfo"](**kw)


def gridmap_message(ts, rec: Recording, t_abs: float, t_rel: float, k: int):
    res = 0.04
    n = rec.map_cells
    center = base_pose_odom(t_rel)[:2]
    origin = np.round(center / res) * res - n * res / 2
    cx = origin[0] + (np.arange(n) + 0.5) * res
    cy = origin[1] + (np.arange(n) + 0.5) * res
    gx, gy = np.meshgrid(cx, cy, indexing="ij")
    heights = height_odom(np.stack([gx, gy], -1)).astype(np.float32)
    heights[:3, :] = np.nan  # an unknown strip at the map's -x border
    return ros_types.encode_gridmap(
        ts,
        {"elevation": heights, "variance": np.zeros_like(heights)},
        res,
        tuple(origin),
        "odom",
        int(round(t_abs * 1e9)),
        start_index=(17 + k % 40, 31 + k % 23),
    )


def _messages(ts, rec: Recording):
    """All (topic, msgtype, t_abs, msg) of a recording."""
    out = []
    t0 = rec.t0
    for k, t in enumerate(rec.frame_times()):
        for cam in rec.cameras:
            T = ts.types
            payload = b"not a jpeg" * 5 if k in rec.corrupt_images else _image(k, rec.image_hw)
            msg = T["sensor_msgs/msg/CompressedImage"](
                header=_header(ts, t0 + t + rec.image_stamp_offsets.get(k, 0.0), f"hdr_{cam}"),
                format="jpeg",
                data=np.frombuffer(payload, np.uint8),
            )
            out.append(
                (f"/boxi/hdr/{cam}/image_raw/compressed", "sensor_msgs/msg/CompressedImage", t0 + t, msg)
            )
        if k == 0:
            for cam in rec.cameras:
                out.append(
                    (
                        f"/boxi/hdr/{cam}/camera_info",
                        "sensor_msgs/msg/CameraInfo",
                        t0 + t,
                        _camera_info(ts, t0 + t, rec.image_hw),
                    )
                )
    odo_t = rec.times(rec.odom_hz)
    base = base_pose_odom(odo_t)
    base_in_dlio = se2.compose(np.broadcast_to(ODOM_IN_DLIO, base.shape), base)
    hesai_in_base = np.array([rec.lever_arm, 0.0, T_BASE_HESAI_YAW])
    hesai = se2.compose(base_in_dlio, np.broadcast_to(hesai_in_base, base.shape))
    order = np.arange(len(odo_t))
    if rec.shuffle_odometry:
        order = np.random.default_rng(0).permutation(len(odo_t))
    for i in order:
        t = odo_t[i]
        if rec.odometry_gap is not None and rec.odometry_gap[0] <= t < rec.odometry_gap[1]:
            continue
        out.append(
            (
                "/anymal/state_estimator/odometry",
                "nav_msgs/msg/Odometry",
                t0 + t,
                _odometry(ts, t0 + t, "odom", "base", base[i]),
            )
        )
        out.append(
            (
                "/boxi/dlio/lidar_map_odometry",
                "nav_msgs/msg/Odometry",
                t0 + t,
                _odometry(ts, t0 + t, "dlio_map", "hesai_lidar", hesai[i]),
            )
        )
    if rec.with_tf_dynamic:
        for i in range(len(odo_t)):
            out.append(
                (
                    "/tf",
                    "tf2_msgs/msg/TFMessage",
                    t0 + odo_t[i],
                    _tf(ts, t0 + odo_t[i], "odom", "base", base[i]),
                )
            )
    if rec.with_maps:
        for k, t in enumerate(rec.times(rec.map_hz)):
            out.append(
                (
                    ros_types_topic(),
                    ros_types.GRIDMAP_TYPE,
                    t0 + t + 0.004,
                    gridmap_message(ts, rec, t0 + t + 0.004, t + 0.004, k),
                )
            )
    if rec.with_tf_static:
        out.append(("/tf_static", "tf2_msgs/msg/TFMessage", t0, _tf_static(ts, t0, rec.lever_arm)))
    # Test hooks: extra["messages"](ts) adds messages; extra["edit"](ts, topic, t_rel, msg) changes or drops one.
    if "messages" in rec.extra:
        out.extend(rec.extra["messages"](ts))
    if "edit" in rec.extra:
        edited = [(topic, mt, t, rec.extra["edit"](ts, topic, t - t0, msg)) for topic, mt, t, msg in out]
        out = [m for m in edited if m[3] is not None]
    return out


def ros_types_topic() -> str:
    return "/anymal/elevation_mapping/elevation_map_raw"


def _bag_name(topic: str) -> str:
    if topic.startswith("/boxi/hdr/"):
        return "hdr_" + topic.split("/")[3]
    if "dlio" in topic:
        return "dlio"
    if "state_estimator" in topic:
        return "anymal_state"
    if "elevation" in topic:
        return "anymal_elevation"
    return "tf_minimal"


def ros1_typestore_with_tf():
    """rosbags' ROS1 Noetic store lacks tf2_msgs; register TFMessage as ROS1 defines it."""
    from rosbags.typesys import get_types_from_msg

    ts = ros_types.ros1_typestore()
    ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))
    return ts


def write_ros1_mission(
    folder: Path, rec: Recording, mission: str = "2024-11-02-17-18-32", split_bags: bool = True
) -> Path:
    """GrandTour-style ``<mission>_<name>.bag`` files in ``folder`` (one bag if not ``split_bags``)."""
    from rosbags.rosbag1 import Writer

    ts = ros1_typestore_with_tf()
    folder.mkdir(parents=True, exist_ok=True)
    msgs = _messages(ts, rec)
    groups: dict[str, list] = {}
    for m in msgs:
        groups.setdefault(_bag_name(m[0]) if split_bags else "all", []).append(m)
    for name, items in groups.items():
        with Writer(folder / f"{mission}_{name}.bag") as writer:
            conns = {}
            # Bag time = header stamp + a small transport delay; written in arrival order as rosbag would.
            for topic, msgtype, t_abs, msg in items:
                if topic not in conns:
                    conns[topic] = writer.add_connection(topic, msgtype, typestore=ts)
                data = msg if isinstance(msg, bytes) else ts.serialize_ros1(msg, msgtype)  # bytes: as given
                writer.write(conns[topic], int(round((t_abs + 0.002) * 1e9)), data)
    return folder


def write_ros2_mission(path: Path, rec: Recording, storage: str = "sqlite3") -> Path:
    """One rosbag2 folder with the same topics (ROS2 message layouts)."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    ts = ros_types.ros2_typestore()
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    msgs = sorted(_messages(ts, rec), key=lambda m: m[2])
    with Writer(path, version=9, storage_plugin=plugin) as writer:
        conns = {}
        for topic, msgtype, t_abs, msg in msgs:
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msgtype, typestore=ts)
            data = msg if isinstance(msg, bytes) else ts.serialize_cdr(msg, msgtype)  # bytes: as given
            writer.write(conns[topic], int(round((t_abs + 0.002) * 1e9)), data)
    return path


def write_zarr_mission(
    folder: Path, rec: Recording, tar_data: bool = False, tar_images: bool = False
) -> Path:
    """The same recording in the GrandTour zarr layout (robot-centric maps from the ground-truth world)."""
    import tarfile

    import zarr

    from lerobot_limo.gridmap import robot_centric_cell_centers

    data, images = folder / "data", folder / "images"
    data.mkdir(parents=True, exist_ok=True)
    images.mkdir(parents=True, exist_ok=True)
    (folder / "metadata").mkdir(exist_ok=True)
    frame_t = rec.frame_times()
    cam = zarr.open_group(str(data / "hdr_front"), mode="w", zarr_format=2)
    cam.create_array("timestamp", data=rec.t0 + frame_t)
    cam.create_array("sequence_id", data=np.arange(len(frame_t)))
    K = [50.0, 0, rec.image_hw[1] / 2, 0, 50.0, rec.image_hw[0] / 2, 0, 0, 1]
    cam.attrs.update(
        {
            "frame_id": "hdr_front",
            "topic": "/boxi/hdr/front/image_raw/compressed",
            "camera_info": {
                "K": K,
                "D": [-0.06, 0.003, -0.001, 0.0],
                "width": rec.image_hw[1],
                "height": rec.image_hw[0],
                "distortion_model": "equidistant",
            },
        }
    )
    (images / "hdr_front").mkdir(exist_ok=True)
    for k in range(len(frame_t)):
        (images / "hdr_front" / f"{k:06d}.jpeg").write_bytes(_image(k, rec.image_hw))
    odo_t = rec.times(rec.odom_hz)
    base = base_pose_odom(odo_t)
    base_in_dlio = se2.compose(np.broadcast_to(ODOM_IN_DLIO, base.shape), base)
    hesai = se2.compose(base_in_dlio, np.broadcast_to(np.array([0.0, 0.0, T_BASE_HESAI_YAW]), base.shape))
    dlio = zarr.open_group(str(data / "dlio_map_odometry"), mode="w", zarr_format=2)
    dlio.create_array("timestamp", data=rec.t0 + odo_t)
    dlio.create_array("pose_pos", data=np.stack([hesai[:, 0], hesai[:, 1], np.zeros(len(odo_t))], -1))
    dlio.create_array(
        "pose_orien",
        data=np.stack(
            [np.zeros(len(odo_t)), np.zeros(len(odo_t)), np.sin(hesai[:, 2] / 2), np.cos(hesai[:, 2] / 2)], -1
        ),
    )
    dlio.attrs.update({"frame_id": "dlio_map", "topic": "/boxi/dlio/lidar_map_odometry"})
    if rec.with_maps:
        centers = robot_centric_cell_centers()
        poses = base_pose_odom(frame_t)
        maps = np.empty((len(frame_t), 200, 200), np.float32)
        for k, pose in enumerate(poses):
            world = se2.transform_points(pose[None], centers.reshape(1, -1, 2)).reshape(200, 200, 2)
            maps[k] = height_odom(world)
        elev = zarr.open_group(str(data / "elevation_map"), mode="w", zarr_format=2)
        elev.create_array("elevation", data=maps, chunks=(1, 200, 200))
    if tar_data:
        for group in [p for p in data.iterdir() if p.is_dir()]:
            with tarfile.open(data / f"{group.name}.tar", "w") as tar:
                tar.add(group, arcname=group.name)
            _rmtree(group)
    if tar_images:
        folder_ = images / "hdr_front"
        with tarfile.open(images / "hdr_front.tar", "w") as tar:
            for f in sorted(folder_.iterdir()):
                tar.add(f, arcname=f"hdr_front/{f.name}")
        _rmtree(folder_)
    return folder


def _rmtree(path: Path) -> None:
    import shutil

    shutil.rmtree(path)
