"""Synthetic GrandTour missions (lerobot_limo/sim): bags, zarr and ground truth agree with each other and
with GrandTour's formats (docs/DESIGN.md section 6)."""

from __future__ import annotations

import hashlib
import math
import tarfile
from pathlib import Path

import cv2
import numpy as np
import pytest
import zarr
from rosbags.rosbag1 import Reader
from scipy import ndimage
from scipy.spatial.transform import Rotation

from converters.ros_types import decode_gridmap_layer, gridmap_header, ros1_typestore, stamp_to_ns
from lerobot_limo import camera, se2
from lerobot_limo.gridmap import GridMap, robot_centric_crop
from lerobot_limo.sim import mission as mission_module
from lerobot_limo.sim.expert import ExpertTrajectory, drive_expert
from lerobot_limo.sim.ground_truth import load_ground_truth
from lerobot_limo.sim.mission import SyntheticMission, generate_mission, mission_name_for
from lerobot_limo.sim.robot import grandtour_camera
from lerobot_limo.sim.world import SyntheticWorld, WorldConfig, make_world

IMAGE_HW = (320, 480)
DURATION_S = 20.0
ELEVATION_HZ = 5.0


@pytest.fixture(scope="module")
def mission(tmp_path_factory) -> SyntheticMission:
    out = tmp_path_factory.mktemp("synthetic")
    return generate_mission(
        out,
        seed=3,
        duration_s=DURATION_S,
        image_hw=IMAGE_HW,
        elevation_rate_hz=ELEVATION_HZ,
        world=WorldConfig(size_m=30.0),
        zarr_packing="both",
        show_progress=False,
    )


@pytest.fixture(scope="module")
def bag_messages(mission):
    """topic -> list of (bag_ns, msgtype, message) over all bags of the mission."""
    store = ros1_typestore()
    out: dict[str, list] = {}
    meta: dict[str, tuple[str, str]] = {}
    for bag in sorted(mission.bag_dir.glob("*.bag")):
        with Reader(bag) as reader:
            last = -1
            for conn, t, raw in reader.messages():
                assert t >= last, f"{bag.name}: messages out of time order"
                last = t
                out.setdefault(conn.topic, []).append(
                    (t, conn.msgtype, store.deserialize_ros1(raw, conn.msgtype))
                )
                meta[conn.topic] = (bag.name, conn.msgtype)
    return out, meta


def _pose_matrix(pose) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(
        [pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w]
    ).as_matrix()
    T[:3, 3] = [pose.position.x, pose.position.y, pose.position.z]
    return T


def _se2_of(T: np.ndarray) -> np.ndarray:
    return np.array([T[0, 3], T[1, 3], math.atan2(T[1, 0], T[0, 0])])


def test_bags_have_grandtour_files_topics_types_and_frames(mission, bag_messages):
    messages, meta = bag_messages
    name = mission.name
    expected_files = {
        f"{name}_{b}.bag"
        for b in (
            "hdr_front",
            "dlio",
            "anymal_state",
            "anymal_elevation",
            "anymal_command",
            "tf_minimal",
            "tf_model",
        )
    }
    assert {p.name for p in mission.bag_dir.glob("*.bag")} == expected_files
    expected = {
        "/boxi/hdr/front/image_raw/compressed": (f"{name}_hdr_front.bag", "sensor_msgs/msg/CompressedImage"),
        "/boxi/hdr/front/camera_info": (f"{name}_hdr_front.bag", "sensor_msgs/msg/CameraInfo"),
        "/boxi/dlio/lidar_map_odometry": (f"{name}_dlio.bag", "nav_msgs/msg/Odometry"),
        "/anymal/state_estimator/odometry": (f"{name}_anymal_state.bag", "nav_msgs/msg/Odometry"),
        "/anymal/elevation_mapping/elevation_map_raw": (
            f"{name}_anymal_elevation.bag",
            "grid_map_msgs/msg/GridMap",
        ),
        "/anymal/twist_command": (f"{name}_anymal_command.bag", "geometry_msgs/msg/TwistStamped"),
    }
    for topic, (bag, msgtype) in expected.items():
        assert meta[topic] == (bag, msgtype)
    assert meta["/tf_static"][1] == "tf2_msgs/msg/TFMessage"

    def frames(topic):
        return {m.header.frame_id for _, _, m in messages[topic]}

    assert frames("/boxi/hdr/front/image_raw/compressed") == {"hdr_front"}
    assert frames("/boxi/dlio/lidar_map_odometry") == {"dlio_map"}
    assert {m.child_frame_id for _, _, m in messages["/boxi/dlio/lidar_map_odometry"]} == {"hesai_lidar"}
    assert frames("/anymal/state_estimator/odometry") == {"odom"}
    assert {m.child_frame_id for _, _, m in messages["/anymal/state_estimator/odometry"]} == {"base"}
    assert {
        gridmap_header(m).frame_id for _, _, m in messages["/anymal/elevation_mapping/elevation_map_raw"]
    } == {"odom"}
    info = messages["/boxi/hdr/front/camera_info"][0][2]
    assert info.distortion_model == "equidistant"
    assert (info.height, info.width) == IMAGE_HW
    np.testing.assert_allclose(info.K[[0, 4, 2, 5]], np.array(camera.FRONT_K) * 0.25)
    np.testing.assert_allclose(info.D, camera.FRONT_D)


@pytest.mark.parametrize(
    ("topic", "rate_hz"),
    [
        ("/boxi/hdr/front/image_raw/compressed", 10.0),
        ("/boxi/dlio/lidar_map_odometry", 10.0),
        ("/anymal/state_estimator/odometry", 20.0),
        ("/anymal/elevation_mapping/elevation_map_raw", ELEVATION_HZ),
        ("/anymal/twist_command", 20.0),
    ],
)
def test_rates_and_monotonic_header_stamps(bag_messages, topic, rate_hz):
    messages, _ = bag_messages
    stamps = (
        np.array(
            [
                stamp_to_ns(gridmap_header(m).stamp if "elevation" in topic else m.header.stamp)
                for _, _, m in messages[topic]
            ]
        )
        * 1e-9
    )
    assert np.all(np.diff(stamps) > 0)
    assert np.median(np.diff(stamps)) == pytest.approx(1.0 / rate_hz, rel=1e-3)
    assert len(stamps) >= rate_hz * (DURATION_S - 1)
    bag_times = np.array([t for t, _, _ in messages[topic]]) * 1e-9
    assert np.all(bag_times >= stamps)  # received after being stamped


def test_dlio_pose_through_lidar_transform_is_ground_truth_base_pose(mission, bag_messages):
    messages, _ = bag_messages
    # T_base_lidar from the bags' /tf_static chain base -> box_base -> hesai_lidar.
    static = {}
    for _, _, msg in messages["/tf_static"]:
        for tf in msg.transforms:
            r, t = tf.transform.rotation, tf.transform.translation
            T = np.eye(4)
            T[:3, :3] = Rotation.from_quat([r.x, r.y, r.z, r.w]).as_matrix()
            T[:3, 3] = [t.x, t.y, t.z]
            static[(tf.header.frame_id, tf.child_frame_id)] = T
    T_base_lidar = static[("base", "box_base")] @ static[("box_base", "hesai_lidar")]
    np.testing.assert_allclose(T_base_lidar, mission.truth.T_base_lidar, atol=1e-9)
    assert math.degrees(math.atan2(T_base_lidar[1, 0], T_base_lidar[0, 0])) == pytest.approx(90.0)
    assert np.hypot(*T_base_lidar[:2, 3]) == pytest.approx(0.38, abs=0.01)

    dlio = messages["/boxi/dlio/lidar_map_odometry"]
    t = np.array([stamp_to_ns(m.header.stamp) for _, _, m in dlio]) * 1e-9
    base = np.stack([_se2_of(_pose_matrix(m.pose.pose) @ np.linalg.inv(T_base_lidar)) for _, _, m in dlio])
    truth = mission.truth.base_pose_at(t)
    np.testing.assert_allclose(base[:, :2], truth[:, :2], atol=1e-6)
    np.testing.assert_allclose(se2.wrap_angle(base[:, 2] - truth[:, 2]), 0.0, atol=1e-6)
    # The released code's shortcut (yaw - pi/2, no lever arm) is right in yaw and off by the lever arm only.
    yaw_dlio = np.array([_se2_of(_pose_matrix(m.pose.pose))[2] for _, _, m in dlio])
    np.testing.assert_allclose(se2.wrap_angle(yaw_dlio - math.pi / 2 - truth[:, 2]), 0.0, atol=1e-6)

    # The state estimator's odom differs from dlio_map by the constant T_map_odom.
    state = messages["/anymal/state_estimator/odometry"]
    t_s = np.array([stamp_to_ns(m.header.stamp) for _, _, m in state]) * 1e-9
    base_s = np.stack([_se2_of(mission.truth.T_map_odom @ _pose_matrix(m.pose.pose)) for _, _, m in state])
    truth_s = mission.truth.base_pose_at(t_s)
    np.testing.assert_allclose(base_s[:, :2], truth_s[:, :2], atol=1e-6)
    assert np.linalg.norm(mission.truth.T_map_odom[:2, 3]) > 0.5  # the two frames really differ


def test_gridmaps_match_world_at_the_same_cells(mission, bag_messages):
    messages, _ = bag_messages
    world = mission.truth.world.gridmap()
    odom_in_map = _se2_of(mission.truth.T_map_odom)
    starts = set()
    checked = 0
    for _, _, msg in messages["/anymal/elevation_mapping/elevation_map_raw"][::4]:
        assert list(msg.layers) == ["elevation", "variance"]
        grid, frame = decode_gridmap_layer(msg, "elevation")
        assert frame == "odom"
        assert grid.data.shape == (250, 250)
        starts.add((msg.outer_start_index, msg.inner_start_index))
        ii, jj = np.meshgrid(np.arange(250), np.arange(250), indexing="ij")
        centres_odom = grid.center_of(np.stack([ii, jj], -1))
        centres_map = se2.transform_points(odom_in_map[None], centres_odom.reshape(1, -1, 2)).reshape(
            250, 250, 2
        )
        expected = world.sample(centres_map)
        known = np.isfinite(grid.data)
        assert 0.2 < known.mean() < 1.0  # partly observed: occlusion and unexplored areas are NaN
        np.testing.assert_allclose(grid.data[known], expected[known], atol=1e-4)
        variance, _ = decode_gridmap_layer(msg, "variance")
        np.testing.assert_array_equal(np.isfinite(variance.data), known)
        checked += 1
    assert checked >= 5
    assert all(s != (0, 0) for s in starts) and len(starts) > 1  # a moving circular buffer


def test_zarr_layout_and_contents_match_bags(mission, bag_messages):
    messages, _ = bag_messages
    root = mission.zarr_dir
    for topic in ("hdr_front", "dlio_map_odometry", "anymal_state_odometry", "elevation_map"):
        assert (root / "data" / topic / ".zgroup").exists()
        assert (root / "data" / f"{topic}.tar").exists()
    assert (root / "images" / "hdr_front.tar").exists()
    assert sorted(p.name for p in (root / "metadata").glob("*.yaml")) == ["mission.yaml", "tf_static.yaml"]

    cam = zarr.open_group(str(root / "data" / "hdr_front"), mode="r")
    assert cam.attrs["frame_id"] == "hdr_front"
    assert cam.attrs["camera_info"]["distortion_model"] == "equidistant"
    ts = np.asarray(cam["timestamp"])
    assert ts.dtype == np.float64
    np.testing.assert_allclose(ts, mission.truth.image_times["hdr_front"])
    images = sorted((root / "images" / "hdr_front").glob("*.jpeg"))
    assert [p.name for p in images] == [f"{i:06d}.jpeg" for i in range(len(ts))]
    bag_images = messages["/boxi/hdr/front/image_raw/compressed"]
    assert len(bag_images) == len(ts)
    assert bytes(bag_images[7][2].data) == images[7].read_bytes()  # same JPEG in both routes

    dlio = zarr.open_group(str(root / "data" / "dlio_map_odometry"), mode="r")
    assert dlio.attrs["frame_id"] == "dlio_map"
    pos, quat = np.asarray(dlio["pose_pos"]), np.asarray(dlio["pose_orien"])
    assert pos.shape[1] == 3 and quat.shape[1] == 4
    first = bag_messages[0]["/boxi/dlio/lidar_map_odometry"][0][2].pose.pose
    np.testing.assert_allclose(pos[0], [first.position.x, first.position.y, first.position.z])
    np.testing.assert_allclose(
        quat[0], [first.orientation.x, first.orientation.y, first.orientation.z, first.orientation.w]
    )

    # The tar holds the same group under its topic name, as on the hub.
    with tarfile.open(root / "data" / "hdr_front.tar") as tar:
        names = tar.getnames()
    assert "hdr_front/.zgroup" in names and "hdr_front/timestamp/.zarray" in names


def test_zarr_elevation_maps_are_robot_centric_crops_of_the_world(mission):
    root = mission.zarr_dir
    group = zarr.open_group(str(root / "data" / "elevation_map"), mode="r")
    elevation = np.asarray(group["elevation"])
    ts = np.asarray(group["timestamp"])
    assert elevation.shape == (len(mission.truth.image_times["hdr_front"]), 200, 200)
    world = mission.truth.world.gridmap()
    for k in (0, len(ts) // 2, len(ts) - 1):
        crop = robot_centric_crop(world, mission.truth.base_pose_at(ts[k : k + 1])[0])
        known = np.isfinite(elevation[k])
        assert known[95:105, 95:105].all()  # the robot's own cells are known
        assert known.mean() > 0.2
        # robot_centric_crop quantises bilinear weights to 1/32 of a cell (OpenCV): a cell may be off by at
        # most 1/32 of the height range around it (a few millimetres on ramp sides and wall edges); flat
        # ground agrees exactly.
        error = np.abs(elevation[k] - crop)
        local_range = ndimage.maximum_filter(crop, size=3) - ndimage.minimum_filter(crop, size=3)
        assert (error[known] <= local_range[known] / 32 + 1e-5).all()
        assert (error[known] <= 1e-5).mean() > 0.99 and error[known].max() < 0.01


def test_obstacle_left_of_robot_appears_at_plus_y_in_every_output(tmp_path):
    """A box ahead-left of the robot (x 1.6..2.4 m, y 1.1..1.9 m in the base frame) shows up at +y in the zarr
    map, at +y in the GridMap seen from the base and in the left half of the front image."""
    res, n = 0.04, 500
    height = np.zeros((n, n), np.float32)
    origin = (-10.0, -10.0)
    # Robot at the origin facing world +y: its left is world -x, its front world +y.
    box = np.zeros((n, n), bool)
    box[
        int((-1.9 - origin[0]) / res) : int((-1.1 - origin[0]) / res),
        int((1.6 - origin[1]) / res) : int((2.4 - origin[1]) / res),
    ] = True
    height[box] = 0.6  # below the LiDAR (0.88 m), so its top is observed
    top = np.full((n, n, 3), 90, np.uint8)
    top[box] = (220, 40, 40)
    world = SyntheticWorld(height, res, origin, box, top, (top * 0.6).astype(np.uint8))
    t = np.arange(0, 6.0 + 1e-9, 0.005)
    pose = np.stack([np.zeros_like(t), 0.02 * t, np.full_like(t, math.pi / 2)], -1)  # creeping forward
    traj = ExpertTrajectory(t, pose, np.full_like(t, 0.57), np.full_like(t, 0.02), np.zeros_like(t))
    m = generate_mission(
        tmp_path,
        seed=1,
        given_world=world,
        given_trajectory=traj,
        image_hw=(160, 240),
        elevation_rate_hz=5.0,
        show_progress=False,
    )
    # zarr: robot-centric map, index = (metres + 4) / 0.04: y >= 1.1 m -> y_idx >= 127, x >= 1.6 m -> 140.
    elevation = np.asarray(
        zarr.open_group(str(m.zarr_dir / "data" / "elevation_map"), mode="r")["elevation"]
    )[0]
    high = np.argwhere(np.nan_to_num(elevation) > 0.3)
    assert len(high) > 100
    assert np.all(high[:, 1] >= 126) and np.all(high[:, 0] >= 139)

    # bags: decode the GridMap (odom frame), express its high cells in the base frame via the state estimator.
    store = ros1_typestore()
    with Reader(m.bag_dir / f"{m.name}_anymal_elevation.bag") as reader:
        _, _, raw = next(reader.messages())
        msg = store.deserialize_ros1(raw, "grid_map_msgs/msg/GridMap")
    with Reader(m.bag_dir / f"{m.name}_anymal_state.bag") as reader:
        _, _, raw = next(reader.messages())
        odom = store.deserialize_ros1(raw, "nav_msgs/msg/Odometry")
    grid, _ = decode_gridmap_layer(msg, "elevation")
    base_in_odom = _se2_of(_pose_matrix(odom.pose.pose))
    cells = np.argwhere(np.nan_to_num(grid.data) > 0.3)
    in_base = se2.relative(
        base_in_odom[None], np.concatenate([grid.center_of(cells), np.zeros((len(cells), 1))], 1)
    )
    assert len(cells) > 100
    assert np.all(in_base[:, 1] > 1.0) and np.all(in_base[:, 0] > 1.5)

    # image: the red box is in the left half of the front image.
    jpeg = (m.zarr_dir / "images" / "hdr_front" / "000000.jpeg").read_bytes()
    img = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
    red = (img[..., 2].astype(int) - img[..., 1].astype(int)) > 60
    cols = np.nonzero(red)[1]
    assert len(cols) > 20 and np.all(cols < img.shape[1] / 2)


@pytest.mark.parametrize("seed", [0, 1])
def test_expert_drives_forward_around_obstacles_with_stops(seed):
    world = make_world(seed, WorldConfig(size_m=30.0))
    traj = drive_expert(world, 45.0, seed)
    # Footprint (0.55 x 0.26 m half sizes) never touches an obstacle cell.
    fx, fy = np.meshgrid(np.linspace(-0.55, 0.55, 12), np.linspace(-0.26, 0.26, 6), indexing="ij")
    footprint = np.stack([fx.ravel(), fy.ravel()], -1)
    pts = se2.transform_points(
        traj.pose[::10], np.broadcast_to(footprint, (len(traj.pose[::10]), *footprint.shape))
    )
    ij = GridMap(world.obstacle, world.resolution, world.origin_xy).cell_of(pts)
    assert not world.obstacle[ij[..., 0], ij[..., 1]].any()
    # Smooth, mostly forward motion at teleop speeds, with some stationary time.
    dt = traj.t[1] - traj.t[0]
    step = np.diff(traj.pose[:, :2], axis=0)
    heading = np.stack([np.cos(traj.pose[:-1, 2]), np.sin(traj.pose[:-1, 2])], -1)
    v_forward = (step * heading).sum(-1) / dt
    assert np.all(v_forward > -1e-9) and v_forward.max() <= 1.0 + 1e-9
    moving = v_forward > 0.3
    assert moving.mean() > 0.6
    assert (v_forward < 0.01).mean() > 0.01  # stops
    assert np.abs(np.diff(v_forward)).max() / dt < 1.0  # bounded acceleration
    assert np.linalg.norm(step, axis=-1).sum() > 15.0  # it gets somewhere


def test_images_are_jpegs_of_the_configured_size_that_change_with_the_view(mission):
    images = sorted((mission.zarr_dir / "images" / "hdr_front").glob("*.jpeg"))
    first = cv2.imdecode(np.frombuffer(images[0].read_bytes(), np.uint8), cv2.IMREAD_COLOR)
    last = cv2.imdecode(np.frombuffer(images[-1].read_bytes(), np.uint8), cv2.IMREAD_COLOR)
    assert images[0].read_bytes()[:2] == b"\xff\xd8"
    assert first.shape == (*IMAGE_HW, 3) and last.shape == (*IMAGE_HW, 3)
    assert first.std() > 10  # not a flat colour
    assert np.abs(first.astype(int) - last.astype(int)).mean() > 5


def test_camera_model_round_trips_rays():
    cam = grandtour_camera("hdr_front")
    rays = cam.pixel_rays()
    uv = cam.project(rays[::97, ::89])
    v, u = np.meshgrid(np.arange(0, 1280, 97), np.arange(0, 1920, 89), indexing="ij")
    np.testing.assert_allclose(uv, np.stack([u, v], -1), atol=1e-6)
    # Optical axis along base +x, camera 0.43 m forward and 0.17 m up.
    np.testing.assert_allclose(cam.T_base_camera[:3, 2], [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(cam.T_base_camera[:3, 3], [0.43, 0.0, 0.17], atol=1e-12)


def _digest(folder: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(folder.rglob("*")):
        if p.is_file():
            h.update(str(p.relative_to(folder)).encode())
            h.update(p.read_bytes())
    return h.hexdigest()


TINY = dict(
    seed=5,
    duration_s=6.0,
    image_hw=(64, 96),
    elevation_rate_hz=2.0,
    world=WorldConfig(size_m=16.0),
    cameras=("hdr_front", "hdr_left", "hdr_right"),
    show_progress=False,
)


@pytest.fixture(scope="module")
def tiny_pair(tmp_path_factory):
    """The same tiny three-camera mission generated twice in two folders."""
    root = tmp_path_factory.mktemp("tiny")
    return root, generate_mission(root / "a", **TINY), generate_mission(root / "b", **TINY)


def test_generation_is_deterministic_and_refuses_to_overwrite(tiny_pair):
    root, a, b = tiny_pair
    assert a.name == b.name
    for sub in ("bags", "zarr"):
        assert _digest(root / "a" / sub) == _digest(root / "b" / sub)
    gt_a, gt_b = load_ground_truth(a.ground_truth_npz), load_ground_truth(b.ground_truth_npz)
    np.testing.assert_array_equal(gt_a.trajectory_pose, gt_b.trajectory_pose)
    np.testing.assert_array_equal(gt_a.world.data, a.truth.world.height)
    with pytest.raises(FileExistsError, match=a.name):
        generate_mission(root / "a", **TINY)
    assert mission_name_for(6) != a.name


def test_limo_synth_cli_writes_missions_and_reports_bad_flags(tmp_path, capsys):
    from lerobot_limo.cli.synth import main

    args = [
        f"--output_dir={tmp_path}",
        "--missions=2",
        "--seed=11",
        "--duration_s=6",
        "--image_height=64",
        "--image_width=96",
        "--elevation_rate_hz=2",
        "--world_size_m=16",
        "--zarr_packing=tars",
    ]
    assert main(args) == 0
    missions = sorted(p.name for p in (tmp_path / "bags").iterdir())
    assert len(missions) == 2
    for name in missions:
        assert (tmp_path / "zarr" / name / "data" / "hdr_front.tar").exists()
        assert not (tmp_path / "zarr" / name / "data" / "hdr_front").exists()
        assert (tmp_path / "ground_truth" / f"{name}.json").exists()
    assert main(args) == 1  # exists already: refused, nothing touched
    assert "already exists" in capsys.readouterr().err
    assert main([f"--output_dir={tmp_path}", "--cameras=[hdr_top]"]) == 1
    assert "hdr_top" in capsys.readouterr().err
    # --overwrite=true replaces limo-synth's own missions, never a folder it did not write.
    assert main([*args, "--missions=1", "--overwrite=true", "--cameras=[front,left]"]) == 0
    assert len(list((tmp_path / "bags" / mission_name_for(11)).glob("*_hdr_left.bag"))) == 1
    foreign = tmp_path / "foreign"
    (foreign / "bags").mkdir(parents=True)
    (foreign / "notes.txt").write_text("mine")
    assert main([f"--output_dir={foreign}", *args[1:], "--overwrite=true"]) == 1
    assert "refusing" in capsys.readouterr().err
    assert (foreign / "notes.txt").read_text() == "mine"


def test_overwrite_refuses_a_mission_folder_limo_synth_did_not_write(tmp_path):
    name = mission_name_for(TINY["seed"])
    real = tmp_path / "bags" / name
    real.mkdir(parents=True)
    (real / "recorded.bag").write_bytes(b"not ours")
    with pytest.raises(FileExistsError, match="does not mark them as a limo-synth mission"):
        generate_mission(tmp_path, **TINY, overwrite=True)
    assert (real / "recorded.bag").read_bytes() == b"not ours"


def test_side_cameras_have_their_own_bags_topics_and_views(tiny_pair):
    m = tiny_pair[1]
    store = ros1_typestore()
    first = {}
    for side in ("front", "left", "right"):
        with Reader(m.bag_dir / f"{m.name}_hdr_{side}.bag") as reader:
            topics = {c.topic for c in reader.connections}
            assert topics == {f"/boxi/hdr/{side}/image_raw/compressed", f"/boxi/hdr/{side}/camera_info"}
            conn = next(c for c in reader.connections if c.topic.endswith("compressed"))
            _, _, raw = next(reader.messages(connections=[conn]))
            msg = store.deserialize_ros1(raw, conn.msgtype)
            assert msg.header.frame_id == f"hdr_{side}"
            first[side] = cv2.imdecode(np.asarray(msg.data), cv2.IMREAD_COLOR).astype(int)
    assert np.abs(first["front"] - first["left"]).mean() > 3
    assert np.abs(first["left"] - first["right"]).mean() > 3
    # Left camera looks along base +y.
    np.testing.assert_allclose(m.truth.cameras["hdr_left"].T_base_camera[:3, 2], [0, 1, 0], atol=1e-12)


def test_interrupted_generation_leaves_nothing_behind(tmp_path, monkeypatch):
    calls = {"n": 0}
    real_encode = mission_module.encode_jpeg

    def failing_encode(image, quality=90):
        calls["n"] += 1
        if calls["n"] > 5:
            raise KeyboardInterrupt
        return real_encode(image, quality)

    monkeypatch.setattr(mission_module, "encode_jpeg", failing_encode)
    with pytest.raises(KeyboardInterrupt):
        generate_mission(tmp_path, **{**TINY, "cameras": ("hdr_front",)})
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # no partial mission, no staging folder
