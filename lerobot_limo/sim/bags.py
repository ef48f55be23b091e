"""The ROS1 recorder of a synthetic mission: GrandTour's bag files, topics, message types and frames
(docs/DESIGN.md section 6), written with rosbags.

One :class:`GrandTourBagWriter` per mission writes ``<mission>_{hdr_front,[hdr_left,hdr_right,]dlio,
anymal_state,anymal_elevation,anymal_command,tf_minimal,tf_model}.bag``. Each bag's file order is receive
order; a receive time is the header stamp plus a fixed per-topic latency.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from rosbags.rosbag1 import Writer as Bag1Writer

from converters.ros_types import encode_gridmap, make_header, ros1_typestore
from lerobot_limo.camera import FisheyeCamera
from lerobot_limo.sim.elevation import ElevationWindow
from lerobot_limo.sim.ground_truth import Odometry
from lerobot_limo.sim.robot import (
    BASE_FRAME,
    BASE_HEIGHT_ABOVE_GROUND_M,
    BOX_FRAME,
    CAMERA_INFO_TOPIC,
    CAMERA_NAMES,
    COMMAND_TOPIC,
    DLIO_TOPIC,
    ELEVATION_LAYER,
    ELEVATION_TOPIC,
    FOOTPRINT_FRAME,
    IMAGE_TOPIC,
    LIDAR_FRAME,
    MAP_FRAME,
    ODOM_FRAME,
    STATE_TOPIC,
    T_BASE_BOX,
    T_BOX_LIDAR,
    TF_STATIC_TOPIC,
    TF_TOPIC,
    VARIANCE_LAYER,
    camera_mount,
)
from lerobot_limo.transforms import make_transform, pose_from_matrix

SMALL_BAGS = ("dlio", "anymal_state", "anymal_command", "tf_minimal", "tf_model")


def ns(t: float) -> int:
    """Unix seconds -> integer nanoseconds."""
    return int(round(t * 1e9))


class _Bag:
    """A rosbag1 writer whose file order is receive-time order.

    Small bags buffer their messages and sort them on :meth:`write`; ``stream=True`` bags (images, elevation
    maps: the bulk of the data) are written as messages arrive, which must then be in time order, so memory
    stays bounded whatever the mission length.
    """

    def __init__(self, path: Path, typestore, compress: bool = False, stream: bool = False):
        self.path = path
        self.typestore = typestore
        self.compress = compress
        self.stream = stream
        self.messages: list[tuple[int, int, str, bytes]] = []  # (bag_ns, order, topic, raw)
        self.types: dict[str, tuple[str, int | None]] = {}
        self._writer: Bag1Writer | None = None
        self._connections: dict = {}
        self._last_ns = -1

    def _open(self) -> Bag1Writer:
        writer = Bag1Writer(self.path)
        if self.compress:
            writer.set_compression(Bag1Writer.CompressionFormat.LZ4)
        writer.open()
        return writer

    def _connection(self, writer: Bag1Writer, topic: str):
        if topic not in self._connections:
            msgtype, latch = self.types[topic]
            self._connections[topic] = writer.add_connection(
                topic, msgtype, typestore=self.typestore, latching=latch
            )
        return self._connections[topic]

    def add(self, topic: str, msgtype: str, msg, bag_ns: int, latching: bool = False):
        self.types.setdefault(topic, (msgtype, 1 if latching else None))
        raw = bytes(self.typestore.serialize_ros1(msg, msgtype))
        if not self.stream:
            self.messages.append((bag_ns, len(self.messages), topic, raw))
            return
        if bag_ns < self._last_ns:
            raise RuntimeError(f"{self.path.name}: streamed message on {topic} goes back in time")
        if self._writer is None:
            self._writer = self._open()
        self._writer.write(self._connection(self._writer, topic), bag_ns, raw)
        self._last_ns = bag_ns

    def write(self):
        """Finish the bag (sort and write buffered messages, or close the stream)."""
        if self.stream:
            if self._writer is None:
                self._writer = self._open()
            self._writer.close()
            self._writer = None
            return
        writer = self._open()
        try:
            for bag_ns, _, topic, raw in sorted(self.messages):
                writer.write(self._connection(writer, topic), bag_ns, raw)
        finally:
            writer.close()
        self.messages.clear()

    def abort(self):
        if self._writer is not None:
            self._writer.abort()
            self._writer = None


def _ros_pose(types, T: np.ndarray):
    xyz, q = pose_from_matrix(T)
    return types["geometry_msgs/msg/Pose"](
        position=types["geometry_msgs/msg/Point"](x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2])),
        orientation=types["geometry_msgs/msg/Quaternion"](
            x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])
        ),
    )


def _ros_vector(types, v):
    return types["geometry_msgs/msg/Vector3"](x=float(v[0]), y=float(v[1]), z=float(v[2]))


def _transform_stamped(types, store, T: np.ndarray, parent: str, child: str, stamp_ns: int):
    xyz, q = pose_from_matrix(T)
    return types["geometry_msgs/msg/TransformStamped"](
        header=make_header(store, stamp_ns, parent),
        child_frame_id=child,
        transform=types["geometry_msgs/msg/Transform"](
            translation=_ros_vector(types, xyz),
            rotation=types["geometry_msgs/msg/Quaternion"](
                x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])
            ),
        ),
    )


def _odometry(types, store, stamp_ns, seq, frame, child, T, lin, ang):
    cov = np.zeros(36)
    cov[[0, 7, 14, 21, 28, 35]] = [1e-4, 1e-4, 1e-4, 1e-5, 1e-5, 1e-5]
    return types["nav_msgs/msg/Odometry"](
        header=make_header(store, stamp_ns, frame, seq),
        child_frame_id=child,
        pose=types["geometry_msgs/msg/PoseWithCovariance"](pose=_ros_pose(types, T), covariance=cov),
        twist=types["geometry_msgs/msg/TwistWithCovariance"](
            twist=types["geometry_msgs/msg/Twist"](
                linear=_ros_vector(types, lin), angular=_ros_vector(types, ang)
            ),
            covariance=cov.copy(),
        ),
    )


class GrandTourBagWriter:
    """The bags of one mission under ``folder`` (created); call the ``write_*``/``add_*`` methods, then
    :meth:`close` (or :meth:`abort` on failure).

    Images and elevation maps (the bulk of the data) stream to disk as they come and must come in time
    order; the small bags are sorted and written by :meth:`close`.
    """

    def __init__(self, folder: Path, name: str, cameras: tuple[str, ...]):
        folder.mkdir(parents=True)
        self.store = ros1_typestore()
        self.types = self.store.types
        self.bags: dict[str, _Bag] = {}
        for b in SMALL_BAGS:
            self.bags[b] = _Bag(folder / f"{name}_{b}.bag", self.store)
        for c in cameras:
            self.bags[c] = _Bag(folder / f"{name}_{c}.bag", self.store, stream=True)
        self.bags["anymal_elevation"] = _Bag(
            folder / f"{name}_anymal_elevation.bag", self.store, compress=True, stream=True
        )
        self.cameras = cameras

    def write_odometry(self, t0: float, lidar: Odometry, state: Odometry, T_map_odom: np.ndarray) -> None:
        """DLIO (``hesai_lidar`` in ``dlio_map``) and the state estimator (``base`` in ``odom``), each with
        its /tf edge (``dlio_map -> odom`` at the DLIO rate, ``odom -> base`` at the state rate)."""
        types, store = self.types, self.store
        for k, t in enumerate(lidar.t):
            stamp = ns(t0 + t)
            msg = _odometry(
                types, store, stamp, k, MAP_FRAME, LIDAR_FRAME, lidar.T[k], lidar.linear[k], lidar.angular[k]
            )
            self.bags["dlio"].add(DLIO_TOPIC, "nav_msgs/msg/Odometry", msg, stamp + 30_000_000)
            tf = types["tf2_msgs/msg/TFMessage"](
                transforms=[_transform_stamped(types, store, T_map_odom, MAP_FRAME, ODOM_FRAME, stamp)]
            )
            self.bags["tf_minimal"].add(TF_TOPIC, "tf2_msgs/msg/TFMessage", tf, stamp + 1_000_000)
        for k, t in enumerate(state.t):
            stamp = ns(t0 + t)
            msg = _odometry(
                types, store, stamp, k, ODOM_FRAME, BASE_FRAME, state.T[k], state.linear[k], state.angular[k]
            )
            self.bags["anymal_state"].add(STATE_TOPIC, "nav_msgs/msg/Odometry", msg, stamp + 2_000_000)
            tf = types["tf2_msgs/msg/TFMessage"](
                transforms=[_transform_stamped(types, store, state.T[k], ODOM_FRAME, BASE_FRAME, stamp)]
            )
            self.bags["tf_minimal"].add(TF_TOPIC, "tf2_msgs/msg/TFMessage", tf, stamp + 1_000_000)

    def write_commands(self, t0: float, t: np.ndarray, v: np.ndarray, w: np.ndarray) -> None:
        """The operator's twist commands (forward speed ``v``, turn rate ``w``) at times ``t``."""
        types, store = self.types, self.store
        for k, tk in enumerate(t):
            stamp = ns(t0 + tk)
            msg = types["geometry_msgs/msg/TwistStamped"](
                header=make_header(store, stamp, BASE_FRAME, k),
                twist=types["geometry_msgs/msg/Twist"](
                    linear=_ros_vector(types, (v[k], 0, 0)),
                    angular=_ros_vector(types, (0, 0, w[k])),
                ),
            )
            self.bags["anymal_command"].add(
                COMMAND_TOPIC, "geometry_msgs/msg/TwistStamped", msg, stamp + 1_000_000
            )

    def write_static_tf(self, t0: float) -> None:
        """Static transforms: the sensor frames in tf_minimal, plus the model frames in tf_model."""
        types, store = self.types, self.store
        stamp0 = ns(t0)
        static = [
            _transform_stamped(types, store, T_BASE_BOX, BASE_FRAME, BOX_FRAME, stamp0),
            _transform_stamped(types, store, T_BOX_LIDAR, BOX_FRAME, LIDAR_FRAME, stamp0),
            *[_transform_stamped(types, store, camera_mount(c), BOX_FRAME, c, stamp0) for c in CAMERA_NAMES],
        ]
        self.bags["tf_minimal"].add(
            TF_STATIC_TOPIC,
            "tf2_msgs/msg/TFMessage",
            types["tf2_msgs/msg/TFMessage"](transforms=static),
            stamp0,
            latching=True,
        )
        footprint = make_transform((0, 0, -BASE_HEIGHT_ABOVE_GROUND_M))
        model = [*static, _transform_stamped(types, store, footprint, BASE_FRAME, FOOTPRINT_FRAME, stamp0)]
        self.bags["tf_model"].add(
            TF_STATIC_TOPIC,
            "tf2_msgs/msg/TFMessage",
            types["tf2_msgs/msg/TFMessage"](transforms=model),
            stamp0,
            latching=True,
        )

    def add_elevation(
        self, t0: float, window: ElevationWindow, resolution_m: float, buffer_phase: np.ndarray
    ) -> None:
        """One GridMap (elevation and variance layers, NaN where unseen) in ``odom``.

        grid_map keeps its data in a circular buffer that moves cell by cell with the robot; its start
        index is derived from the window position and a per-mission ``buffer_phase``.
        """
        n_cells = window.heights.shape[0]
        g_max = np.array(window.start_cell) + n_cells - 1
        start = tuple(int(v) for v in (buffer_phase - g_max) % n_cells)
        variance = np.where(window.seen, np.float32(4e-4), np.nan).astype(np.float32)
        stamp = ns(t0 + window.t)
        g = window.start_cell
        msg = encode_gridmap(
            self.store,
            {ELEVATION_LAYER: window.heights, VARIANCE_LAYER: variance},
            resolution_m,
            (g[0] * resolution_m, g[1] * resolution_m),
            ODOM_FRAME,
            stamp,
            start_index=start,
            seq=window.index,
        )
        self.bags["anymal_elevation"].add(
            ELEVATION_TOPIC, "grid_map_msgs/msg/GridMap", msg, stamp + 50_000_000
        )

    def add_image(self, t0: float, t: float, k: int, camera: FisheyeCamera, jpeg: bytes) -> None:
        """Image ``k`` of ``camera`` taken at ``t`` (s from the start) and its CameraInfo."""
        types, store = self.types, self.store
        c = camera.name
        side = c.removeprefix("hdr_")
        info = camera.camera_info()
        stamp = ns(t0 + t)
        img = types["sensor_msgs/msg/CompressedImage"](
            header=make_header(store, stamp, c, k),
            format="bgr8; jpeg compressed bgr8",
            data=np.frombuffer(jpeg, np.uint8),
        )
        self.bags[c].add(
            IMAGE_TOPIC.format(side=side), "sensor_msgs/msg/CompressedImage", img, stamp + 20_000_000
        )
        cinfo = types["sensor_msgs/msg/CameraInfo"](
            header=make_header(store, stamp, c, k),
            height=info["height"],
            width=info["width"],
            distortion_model=info["distortion_model"],
            D=np.array(info["D"]),
            K=np.array(info["K"]),
            R=np.array(info["R"]),
            P=np.array(info["P"]),
            binning_x=0,
            binning_y=0,
            roi=types["sensor_msgs/msg/RegionOfInterest"](
                x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
            ),
        )
        self.bags[c].add(
            CAMERA_INFO_TOPIC.format(side=side), "sensor_msgs/msg/CameraInfo", cinfo, stamp + 20_000_000
        )

    def finish_camera(self, camera: str) -> None:
        """Close a camera's bag (images are the bulk of the data: flushed camera by camera)."""
        self.bags[camera].write()

    def close(self) -> None:
        """Write every bag not yet finished."""
        for b, bag in self.bags.items():
            if b not in self.cameras:
                bag.write()

    def abort(self) -> None:
        """Drop any streamed bag still open (no-op after :meth:`close`)."""
        for bag in self.bags.values():
            bag.abort()
