"""ROS 1 messages <-> the project's arrays: SE(2) poses, paths, twists, camera images.

Imports ROS (see `rospy_env`): only the ROS nodes of this package import this module.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from converters import ros_types
from lerobot_limo.ros.rospy_env import import_rospy
from lerobot_limo.runtime.sources import InputError, decode_colour_image, raw_image_rgb
from lerobot_limo.transforms import pose_from_matrix

rospy = import_rospy()
import genpy  # noqa: E402
from geometry_msgs.msg import (  # noqa: E402  (after the ROS path is set)
    Pose,
    PoseStamped,
    Quaternion,
    TransformStamped,
    Twist,
)
from nav_msgs.msg import Odometry, Path  # noqa: E402
from sensor_msgs.msg import CameraInfo, CompressedImage, Image  # noqa: E402
from tf2_msgs.msg import TFMessage  # noqa: E402

IMAGE_TYPES = {"sensor_msgs/CompressedImage": CompressedImage, "sensor_msgs/Image": Image}
GREY_ENCODINGS = ("mono8", "8uc1")


def stamp_s(stamp) -> float:
    return float(stamp.secs) + 1e-9 * float(stamp.nsecs)


def quaternion_from_yaw(yaw: float) -> Quaternion:
    return Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2.0), w=math.cos(yaw / 2.0))


def pose_se2(pose: Pose) -> np.ndarray:
    """``[x, y, yaw]`` of a geometry_msgs/Pose (its roll and pitch dropped)."""
    q = pose.orientation
    yaw = math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))  # ZYX heading
    return np.array([pose.position.x, pose.position.y, yaw], dtype=np.float64)


def se2_pose(pose: np.ndarray, z: float = 0.0) -> Pose:
    out = Pose()
    out.position.x, out.position.y, out.position.z = float(pose[0]), float(pose[1]), float(z)
    out.orientation = quaternion_from_yaw(float(pose[2]))
    return out


def path_message(poses: np.ndarray, frame_id: str, stamp) -> Path:
    """A nav_msgs/Path of ``(N, 3)`` poses in ``frame_id``; every pose carries the path's stamp."""
    msg = Path()
    msg.header.frame_id = frame_id
    msg.header.stamp = stamp
    for pose in np.asarray(poses, dtype=np.float64):
        item = PoseStamped()
        item.header = msg.header
        item.pose = se2_pose(pose)
        msg.poses.append(item)
    return msg


def path_poses(msg: Path) -> np.ndarray:
    return np.array([pose_se2(p.pose) for p in msg.poses]).reshape(-1, 3)


def twist_message(twist: np.ndarray) -> Twist:
    msg = Twist()
    msg.linear.x, msg.linear.y, msg.angular.z = (float(v) for v in twist)
    return msg


def twist_array(msg: Twist) -> np.ndarray:
    return np.array([msg.linear.x, msg.linear.y, msg.angular.z], dtype=np.float64)


def decode_image(message, topic: str):
    """(header stamp, RGB uint8 (H, W, 3)) of a CompressedImage or Image; grey (mono8) images are repeated to
    three channels. InputError naming the topic for anything else."""
    where = f"topic {topic}"
    if message._type == "sensor_msgs/CompressedImage":  # also the classes rosbag generates
        rgb = decode_colour_image(bytes(message.data), where)
    elif str(message.encoding).lower() in GREY_ENCODINGS:
        data = np.frombuffer(bytes(message.data), dtype=np.uint8)
        if message.step < message.width or data.size < message.height * message.step:
            raise InputError(
                f"{where}: {data.size} bytes are too few for a {message.width}x{message.height} image"
            )
        grey = data[: message.height * message.step].reshape(message.height, message.step)[:, : message.width]
        rgb = np.ascontiguousarray(np.repeat(grey[..., None], 3, axis=2))
    else:
        message.data = np.frombuffer(bytes(message.data), dtype=np.uint8)
        rgb = raw_image_rgb(message, where)
    return message.header.stamp, rgb


def compressed_image_message(
    image_bgr: np.ndarray, frame_id: str, stamp, quality: int = 90
) -> CompressedImage:
    ok, buf = cv2.imencode(".jpg", image_bgr, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise RuntimeError("OpenCV failed to encode a JPEG")
    msg = CompressedImage(format="jpeg", data=buf.tobytes())
    msg.header.frame_id, msg.header.stamp = frame_id, stamp
    return msg


def camera_info_message(fields: dict, frame_id: str, stamp) -> CameraInfo:
    """A CameraInfo from `lerobot_limo.camera`'s ``camera_info()`` fields."""
    msg = CameraInfo(
        width=int(fields["width"]),
        height=int(fields["height"]),
        distortion_model=fields["distortion_model"],
        D=list(fields["D"]),
        K=list(fields["K"]),
        R=list(fields["R"]),
        P=list(fields["P"]),
    )
    msg.header.frame_id, msg.header.stamp = frame_id, stamp
    return msg


def odometry_message(
    pose: np.ndarray, twist: np.ndarray, z: float, frame: str, child: str, stamp
) -> Odometry:
    msg = Odometry()
    msg.header.frame_id, msg.header.stamp, msg.child_frame_id = frame, stamp, child
    msg.pose.pose = se2_pose(pose, z)
    msg.twist.twist = twist_message(twist)
    return msg


def transform_message(parent: str, child: str, stamp, matrix: np.ndarray) -> TransformStamped:
    translation, quaternion = pose_from_matrix(matrix)
    msg = TransformStamped()
    msg.header.frame_id, msg.header.stamp, msg.child_frame_id = parent, stamp, child
    t, q = msg.transform.translation, msg.transform.rotation
    t.x, t.y, t.z = (float(v) for v in translation)
    q.x, q.y, q.z, q.w = (float(v) for v in quaternion)
    return msg


def tf_message(transforms: list[TransformStamped]) -> TFMessage:
    return TFMessage(transforms=transforms)


# --------------------------------------------------------------------------------------------------------
# grid_map_msgs/GridMap: Debian has no grid_map_msgs package, so maps travel as their serialized bytes under
# the real type name and checksum, and are encoded and decoded with converters.ros_types (rosbags).

GRIDMAP_ROS_TYPE = "grid_map_msgs/GridMap"
_STORE = ros_types.ros1_typestore()
_GRIDMAP_DEF, _GRIDMAP_MD5 = _STORE.generate_msgdef(ros_types.GRIDMAP_TYPE, ros_version=1)


class RawGridMap(genpy.Message):
    """A grid_map_msgs/GridMap as its ROS 1 serialized bytes (type name and checksum are the real ones, so
    it talks to grid_map publishers and subscribers)."""

    _type, _md5sum, _full_text, _has_header = GRIDMAP_ROS_TYPE, _GRIDMAP_MD5, _GRIDMAP_DEF, False
    __slots__ = ["raw"]
    _slot_types = ["uint8[]"]

    def __init__(self, raw: bytes = b""):
        self.raw = raw

    def serialize(self, buff):
        buff.write(self.raw)

    def deserialize(self, data):
        self.raw = bytes(data)
        return self


def gridmap_message(
    height: np.ndarray, resolution: float, origin_xy, frame_id: str, stamp, layer: str = "elevation"
):
    """A RawGridMap of one layer ``(nx, ny)`` indexed ``[x_idx, y_idx]`` (NaN: unknown)."""
    msg = ros_types.encode_gridmap(
        _STORE, {layer: np.asarray(height, np.float32)}, resolution, origin_xy, frame_id, stamp.to_nsec()
    )
    return RawGridMap(_STORE.serialize_ros1(msg, ros_types.GRIDMAP_TYPE))


def decode_gridmap(raw: RawGridMap, layer: str, topic: str):
    """(GridMap of ``layer``, its frame) of a RawGridMap; InputError naming the topic when unreadable."""
    try:
        msg = _STORE.deserialize_ros1(raw.raw, ros_types.GRIDMAP_TYPE)
        return ros_types.decode_gridmap_layer(msg, layer)
    except (KeyError, ValueError, IndexError) as err:
        raise InputError(f"topic {topic}: not a usable grid_map_msgs/GridMap ({err})") from None
