"""ROS message types for GrandTour data: typestores with grid_map_msgs, and GridMap encode/decode.

rosbags ships the standard ROS1 Noetic and ROS2 message sets but not ``grid_map_msgs``; the elevation maps of
GrandTour (``/anymal/elevation_mapping/elevation_map_raw``) need it. :func:`ros1_typestore` and
:func:`ros2_typestore` return typestores with both ``grid_map_msgs/msg/GridMapInfo`` and
``grid_map_msgs/msg/GridMap`` registered (ROS1 and ROS2 layouts differ: in ROS1 the header lives in
``info.header``, in ROS2 in ``header``).

grid_map convention (docs/DESIGN.md section 6). A layer is an Eigen matrix of ``rows = length_x / res`` by
``cols = length_y / res``; logical cell ``(i, j)`` has its centre at
``(pose.x + length_x/2 - res/2 - i res, pose.y + length_y/2 - res/2 - j res)`` in ``header.frame_id``, so the
index grows towards -x and -y. The matrix is a circular buffer: logical cell ``(i, j)`` is stored at buffer
cell ``((i + outer_start_index) mod rows, (j + inner_start_index) mod cols)``. Each layer goes out as a
``std_msgs/Float32MultiArray`` in column-major order (``dim[0]`` "column_index", ``dim[1]`` "row_index"):
buffer cell ``(r, c)`` is element ``c * rows + r``.

The project's own maps (:class:`lerobot_limo.gridmap.GridMap`) are indexed ``[x_idx, y_idx]`` growing towards
+x and +y with ``origin_xy`` the corner of cell (0, 0). :func:`encode_gridmap` and
:func:`decode_gridmap_layer` convert between the two exactly (no resampling).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from lerobot_limo.gridmap import GridMap

GRIDMAP_TYPE = "grid_map_msgs/msg/GridMap"
GRIDMAP_INFO_TYPE = "grid_map_msgs/msg/GridMapInfo"
TF_MESSAGE_TYPE = "tf2_msgs/msg/TFMessage"

# ROS1 grid_map_msgs (noetic): the header sits inside GridMapInfo.
_ROS1_GRIDMAP_INFO = """\
std_msgs/Header header
float64 resolution
float64 length_x
float64 length_y
geometry_msgs/Pose pose
"""
_ROS1_GRIDMAP = """\
grid_map_msgs/GridMapInfo info
string[] layers
string[] basic_layers
std_msgs/Float32MultiArray[] data
uint16 outer_start_index
uint16 inner_start_index
"""
# ROS2 grid_map_msgs (humble and later): the header moved to GridMap itself.
_ROS2_GRIDMAP_INFO = """\
float64 resolution
float64 length_x
float64 length_y
geometry_msgs/Pose pose
"""
_ROS2_GRIDMAP = """\
std_msgs/Header header
grid_map_msgs/GridMapInfo info
string[] layers
string[] basic_layers
std_msgs/Float32MultiArray[] data
uint16 outer_start_index
uint16 inner_start_index
"""


def register_grid_map_msgs(typestore: Typestore, ros_version: int) -> Typestore:
    """Register grid_map_msgs GridMapInfo and GridMap (``ros_version`` 1 or 2 layout) in ``typestore``."""
    if ros_version not in (1, 2):
        raise ValueError(f"ros_version must be 1 or 2, got {ros_version!r}")
    info_def, map_def = (
        (_ROS1_GRIDMAP_INFO, _ROS1_GRIDMAP) if ros_version == 1 else (_ROS2_GRIDMAP_INFO, _ROS2_GRIDMAP)
    )
    types = {}
    types.update(get_types_from_msg(info_def, GRIDMAP_INFO_TYPE))
    types.update(get_types_from_msg(map_def, GRIDMAP_TYPE))
    typestore.register(types)
    return typestore


def ros1_typestore() -> Typestore:
    """A fresh ROS1 Noetic typestore with grid_map_msgs and tf2_msgs/TFMessage registered.

    rosbags' Noetic store lacks tf2_msgs, which carries /tf and /tf_static in ROS1 bags.
    """
    store = register_grid_map_msgs(get_typestore(Stores.ROS1_NOETIC), ros_version=1)
    if TF_MESSAGE_TYPE not in store.types:
        store.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms\n", TF_MESSAGE_TYPE))
    return store


def ros2_typestore(store: Stores = Stores.ROS2_HUMBLE) -> Typestore:
    """A fresh ROS2 typestore (Humble by default) with the ROS2 grid_map_msgs layout registered."""
    return register_grid_map_msgs(get_typestore(store), ros_version=2)


def _is_ros1_gridmap(typestore: Typestore) -> bool:
    if GRIDMAP_TYPE not in typestore.fielddefs:
        raise KeyError(
            f"{GRIDMAP_TYPE} is not registered in this typestore; build it with ros1_typestore() or ros2_typestore()"
        )
    field_names = [name for name, _ in typestore.fielddefs[GRIDMAP_TYPE][1]]
    return "header" not in field_names


def make_header(typestore: Typestore, stamp_ns: int, frame_id: str, seq: int = 0):
    """A ``std_msgs/Header`` for either ROS version (ROS1 headers carry ``seq``)."""
    Time = typestore.types["builtin_interfaces/msg/Time"]
    Header = typestore.types["std_msgs/msg/Header"]
    stamp = Time(sec=int(stamp_ns // 1_000_000_000), nanosec=int(stamp_ns % 1_000_000_000))
    field_names = [name for name, _ in typestore.fielddefs["std_msgs/msg/Header"][1]]
    if "seq" in field_names:
        return Header(seq=int(seq), stamp=stamp, frame_id=frame_id)
    return Header(stamp=stamp, frame_id=frame_id)


def stamp_to_ns(stamp) -> int:
    """``builtin_interfaces/Time`` -> integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def gridmap_header(msg):
    """The header of a GridMap message of either layout (ROS1: ``info.header``; ROS2: ``header``)."""
    header = getattr(msg, "header", None)
    return header if header is not None else msg.info.header


def encode_gridmap(
    typestore: Typestore,
    layers: Mapping[str, np.ndarray],
    resolution: float,
    origin_xy: Sequence[float],
    frame_id: str,
    stamp_ns: int,
    start_index: tuple[int, int] = (0, 0),
    basic_layers: Sequence[str] = (),
    seq: int = 0,
):
    """Build a ``grid_map_msgs/GridMap`` message from world-aligned layers in the project's convention.

    Args:
        typestore: from :func:`ros1_typestore` or :func:`ros2_typestore`; picks the message layout.
        layers: layer name -> array ``(nx, ny)`` indexed ``[x_idx, y_idx]`` growing towards +x and +y
            (NaN = unknown). All layers must share one shape.
        resolution: cell size in metres.
        origin_xy: the corner of cell (0, 0) (the map's minimum x and y) in ``frame_id``.
        frame_id: the frame the map is axis-aligned with (GrandTour: "odom").
        stamp_ns: header stamp, integer nanoseconds.
        start_index: circular-buffer start ``(outer_start_index, inner_start_index)``; the stored matrix is
            rolled accordingly, as grid_map does after moving the map.
        basic_layers: names for ``basic_layers`` (grid_map's "valid cell" layers).
        seq: ROS1 header sequence number.
    """
    if not layers:
        raise ValueError("encode_gridmap needs at least one layer")
    shapes = {name: np.shape(a) for name, a in layers.items()}
    first_shape = next(iter(shapes.values()))
    if len(first_shape) != 2 or any(s != first_shape for s in shapes.values()):
        raise ValueError(f"all GridMap layers must be 2-D arrays of one shape, got {shapes}")
    missing = [b for b in basic_layers if b not in layers]
    if missing:
        raise ValueError(f"basic_layers {missing} are not among the layers {list(layers)}")
    nx, ny = first_shape  # grid_map rows (along x) and cols (along y)
    if not (0 <= start_index[0] < nx and 0 <= start_index[1] < ny):
        raise ValueError(f"start_index {start_index} outside the {nx}x{ny} buffer")
    if nx > 65535 or ny > 65535:
        raise ValueError(f"GridMap of {nx}x{ny} cells exceeds the uint16 start indices")

    ros1 = _is_ros1_gridmap(typestore)
    types = typestore.types
    length_x, length_y = nx * resolution, ny * resolution
    center = (float(origin_xy[0]) + length_x / 2.0, float(origin_xy[1]) + length_y / 2.0)
    pose = types["geometry_msgs/msg/Pose"](
        position=types["geometry_msgs/msg/Point"](x=center[0], y=center[1], z=0.0),
        orientation=types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
    )
    header = make_header(typestore, stamp_ns, frame_id, seq)
    Dim = types["std_msgs/msg/MultiArrayDimension"]
    layout = types["std_msgs/msg/MultiArrayLayout"](
        dim=[
            Dim(label="column_index", size=ny, stride=nx * ny),
            Dim(label="row_index", size=nx, stride=nx),
        ],
        data_offset=0,
    )
    Float32MultiArray = types["std_msgs/msg/Float32MultiArray"]
    data = []
    for array in layers.values():
        # Logical grid_map index (i, j) = flipped project index; then roll into the circular buffer.
        logical = np.asarray(array, dtype=np.float32)[::-1, ::-1]
        buffer = np.roll(logical, shift=(start_index[0], start_index[1]), axis=(0, 1))
        data.append(Float32MultiArray(layout=layout, data=np.ascontiguousarray(buffer.T).reshape(-1)))

    info_kwargs = {"resolution": float(resolution), "length_x": length_x, "length_y": length_y, "pose": pose}
    common = {
        "layers": list(layers),
        "basic_layers": list(basic_layers),
        "data": data,
        "outer_start_index": int(start_index[0]),
        "inner_start_index": int(start_index[1]),
    }
    if ros1:
        info = types[GRIDMAP_INFO_TYPE](header=header, **info_kwargs)
        return types[GRIDMAP_TYPE](info=info, **common)
    info = types[GRIDMAP_INFO_TYPE](**info_kwargs)
    return types[GRIDMAP_TYPE](header=header, info=info, **common)


def _layer_buffer(msg, layer_name: str) -> np.ndarray:
    """The stored (circular-buffer) matrix ``(rows, cols)`` of one layer, whichever storage order it uses."""
    layers = list(msg.layers)
    if layer_name not in layers:
        raise KeyError(f"GridMap has no layer {layer_name!r}; layers present: {layers}")
    k = layers.index(layer_name)
    if k >= len(msg.data):
        raise ValueError(
            f"GridMap lists {len(layers)} layers but carries {len(msg.data)} data arrays (layer {layer_name!r})"
        )
    array = msg.data[k]
    dims = list(array.layout.dim)
    if len(dims) != 2:
        raise ValueError(f"GridMap layer {layer_name!r}: expected a 2-D layout, got {len(dims)} dimensions")
    values = np.asarray(array.data, dtype=np.float32)
    offset = int(array.layout.data_offset)
    labels = (dims[0].label, dims[1].label)
    if labels == ("column_index", "row_index"):  # column-major, grid_map's default
        cols, rows = int(dims[0].size), int(dims[1].size)
        order = "F"
    elif labels == ("row_index", "column_index"):  # row-major, accepted by grid_map too
        rows, cols = int(dims[0].size), int(dims[1].size)
        order = "C"
    else:
        raise ValueError(
            f"GridMap layer {layer_name!r}: dimension labels {labels}, expected "
            "('column_index', 'row_index') or ('row_index', 'column_index')"
        )
    if values.size - offset != rows * cols:
        raise ValueError(
            f"GridMap layer {layer_name!r}: {values.size - offset} values for a {rows}x{cols} layout"
        )
    return values[offset:].reshape((rows, cols), order=order)


def decode_gridmap_layer(msg, layer_name: str) -> tuple[GridMap, str]:
    """One layer of a ``grid_map_msgs/GridMap`` (ROS1 or ROS2) as a project :class:`GridMap`.

    Undoes the circular buffer and grid_map's index direction exactly: the returned ``data`` is indexed
    ``[x_idx, y_idx]`` growing towards +x and +y, ``origin_xy`` is the corner of cell (0, 0), in the frame
    returned alongside (``header.frame_id``). Raises ``KeyError`` naming the layers present when
    ``layer_name`` is missing and ``ValueError`` on an inconsistent message.
    """
    info = msg.info
    res = float(info.resolution)
    if not res > 0:
        raise ValueError(f"GridMap resolution must be positive, got {res}")
    buffer = _layer_buffer(msg, layer_name)
    rows, cols = buffer.shape
    expected = (round(info.length_x / res), round(info.length_y / res))
    if expected != (rows, cols):
        raise ValueError(
            f"GridMap layer {layer_name!r}: layout {rows}x{cols} does not match length "
            f"{info.length_x} x {info.length_y} m at {res} m ({expected[0]}x{expected[1]} cells)"
        )
    q = info.pose.orientation
    if abs(q.x) > 1e-6 or abs(q.y) > 1e-6 or abs(q.z) > 1e-6:
        raise ValueError(
            f"GridMap pose orientation ({q.x}, {q.y}, {q.z}, {q.w}) is not identity; grid_map maps are "
            "axis-aligned with their frame"
        )
    start = (int(msg.outer_start_index), int(msg.inner_start_index))
    if start[0] >= max(rows, 1) or start[1] >= max(cols, 1):
        raise ValueError(f"GridMap start index {start} outside the {rows}x{cols} buffer")
    logical = np.roll(buffer, shift=(-start[0], -start[1]), axis=(0, 1))
    data = np.ascontiguousarray(logical[::-1, ::-1])
    origin = (
        float(info.pose.position.x) - rows * res / 2.0,
        float(info.pose.position.y) - cols * res / 2.0,
    )
    return GridMap(data=data, resolution=res, origin_xy=origin), str(gridmap_header(msg).frame_id)
