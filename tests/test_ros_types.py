"""grid_map_msgs registration and the exact GridMap encode/decode pair (converters/ros_types.py)."""

import numpy as np
import pytest

from converters.ros_types import (
    GRIDMAP_TYPE,
    decode_gridmap_layer,
    encode_gridmap,
    gridmap_header,
    ros1_typestore,
    ros2_typestore,
    stamp_to_ns,
)


def _asymmetric_layers(nx=7, ny=5, seed=0):
    rng = np.random.default_rng(seed)
    elevation = rng.normal(size=(nx, ny)).astype(np.float32)
    elevation[0, 0] = np.nan
    variance = np.arange(nx * ny, dtype=np.float32).reshape(nx, ny)
    return {"elevation": elevation, "variance": variance}


@pytest.mark.parametrize("ros_version", [1, 2])
def test_gridmap_round_trip_through_serialisation(ros_version):
    store = ros1_typestore() if ros_version == 1 else ros2_typestore()
    layers = _asymmetric_layers()
    msg = encode_gridmap(
        store,
        layers,
        resolution=0.1,
        origin_xy=(2.3, -1.7),
        frame_id="odom",
        stamp_ns=1_730_565_512_123_456_789,
        start_index=(3, 2),
        basic_layers=["elevation"],
    )
    if ros_version == 1:
        raw = store.serialize_ros1(msg, GRIDMAP_TYPE)
        msg = store.deserialize_ros1(raw, GRIDMAP_TYPE)
    else:
        raw = store.serialize_cdr(msg, GRIDMAP_TYPE)
        msg = store.deserialize_cdr(raw, GRIDMAP_TYPE)
    assert msg.outer_start_index == 3 and msg.inner_start_index == 2
    assert stamp_to_ns(gridmap_header(msg).stamp) == 1_730_565_512_123_456_789
    for name, expected in layers.items():
        grid, frame_id = decode_gridmap_layer(msg, name)
        assert frame_id == "odom"
        np.testing.assert_array_equal(grid.data, expected)  # NaN in the same place, values bit-exact
        assert grid.resolution == 0.1
        np.testing.assert_allclose(grid.origin_xy, (2.3, -1.7), atol=1e-12)


def test_gridmap_wire_layout_follows_grid_map_convention():
    """Cell centres and storage order of the raw message follow docs/DESIGN.md section 6 independently of the decoder."""
    store = ros1_typestore()
    nx, ny, res, origin = 6, 4, 0.5, (10.0, 20.0)
    # A layer whose value encodes the metric centre of each cell: 1000 x + y.
    cx = origin[0] + (np.arange(nx) + 0.5) * res
    cy = origin[1] + (np.arange(ny) + 0.5) * res
    layer = (1000 * cx[:, None] + cy[None, :]).astype(np.float64)
    start = (4, 1)
    msg = encode_gridmap(store, {"elevation": layer.astype(np.float32)}, res, origin, "odom", 0, start)
    info = msg.info
    assert msg.data[0].layout.dim[0].label == "column_index"
    assert msg.data[0].layout.dim[1].label == "row_index"
    assert info.length_x == nx * res and info.length_y == ny * res
    rows, cols = nx, ny
    stored = np.asarray(msg.data[0].data)
    for i in range(rows):
        for j in range(cols):
            r, c = (i + start[0]) % rows, (j + start[1]) % cols
            value = stored[c * rows + r]  # column-major
            x = info.pose.position.x + info.length_x / 2 - res / 2 - i * res
            y = info.pose.position.y + info.length_y / 2 - res / 2 - j * res
            assert value == pytest.approx(1000 * x + y, abs=1e-2)


def test_decoded_cell_centres_match_spec_formula():
    store = ros1_typestore()
    layers = _asymmetric_layers(nx=9, ny=4)
    msg = encode_gridmap(store, layers, 0.04, (-1.0, 3.0), "odom", 0, start_index=(5, 3))
    grid, _ = decode_gridmap_layer(msg, "variance")
    info = msg.info
    # Logical grid_map cell (i, j) is project cell (nx-1-i, ny-1-j).
    for i, j in [(0, 0), (8, 3), (2, 1)]:
        centre = grid.center_of(np.array([9 - 1 - i, 4 - 1 - j]))
        expected = (
            info.pose.position.x + info.length_x / 2 - info.resolution / 2 - i * info.resolution,
            info.pose.position.y + info.length_y / 2 - info.resolution / 2 - j * info.resolution,
        )
        np.testing.assert_allclose(centre, expected, atol=1e-12)


def test_decode_errors_name_the_problem():
    store = ros1_typestore()
    msg = encode_gridmap(store, _asymmetric_layers(), 0.1, (0, 0), "odom", 0)
    with pytest.raises(KeyError, match=r"layers present: \['elevation', 'variance'\]"):
        decode_gridmap_layer(msg, "traversability")
    msg.info.length_x = 99.0
    with pytest.raises(ValueError, match="does not match length"):
        decode_gridmap_layer(msg, "elevation")
