"""GrandTour ROS1 bags -> LiMo LeRobotDataset -> reload, checked against the analytic ground truth."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
import yaml
from convert_testing import (
    BOX_HEIGHT,
    ODOM_IN_DLIO,
    Recording,
    base_pose_odom,
    distance_to_box_edge,
    height_odom,
    write_ros1_mission,
)

from converters.grandtour_bags import GRANDTOUR_TOPICS, GrandTourBagMission
from converters.mission import PoseTrack
from converters.teleop import TeleopConfig, teleop_samples
from converters.to_lerobot import (
    LIMO_FRAMES_FILE,
    LimoDatasetWriter,
    WriterConfig,
    dataset_card_text,
    load_limo_metadata,
)
from lerobot_limo import metrics, se2
from lerobot_limo.dataset_schema import SOURCE_EMPTY, SOURCE_TELEOP
from lerobot_limo.gridmap import robot_centric_cell_centers

MISSION = "2024-11-02-17-18-32"
REPO_ROOT = __import__("pathlib").Path(__file__).resolve().parents[1]


def _columns(root):
    import pyarrow.parquet as pq
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("test/limo", root=root)
    hf = ds.hf_dataset.with_format("numpy")
    cols = {k: np.asarray(hf[k]) for k in hf.column_names}
    for key, feat in ds.features.items():  # (1,)-shaped features come back flat
        if key in cols and feat["dtype"] not in ("video", "image"):
            cols[key] = cols[key].reshape(len(cols[key]), *feat["shape"])
    frames = pq.read_table(root / LIMO_FRAMES_FILE).to_pandas()
    return ds, cols, frames


def _gt_track_dlio(rec: Recording) -> PoseTrack:
    # Dense analytic poses over the span the odometry covers (so the end of the trajectory is the same).
    t = np.linspace(0.0, rec.times(rec.odom_hz)[-1], 4000)
    poses = se2.compose(np.broadcast_to(ODOM_IN_DLIO, (len(t), 3)), base_pose_odom(t))
    return PoseTrack(t + rec.t0, poses, "dlio_map")


@pytest.fixture(scope="module")
def converted(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("gt_bags")
    rec = Recording(lever_arm=0.38)  # exact chain via /tf_static, lever arm included
    write_ros1_mission(tmp / MISSION, rec)
    small = WriterConfig(image_height=32, image_width=48)
    with LimoDatasetWriter("test/limo", tmp / "ds", small, show_progress=False) as writer:
        writer.add_mission(GrandTourBagMission(tmp / MISSION), split="test")
    return rec, writer.root, writer


def test_poses_match_ground_truth(converted):
    rec, root, _ = converted
    ds, cols, frames = _columns(root)
    assert len(ds) == len(rec.frame_times())
    t = frames["source_time_s"].to_numpy()
    np.testing.assert_allclose(t - rec.t0, rec.frame_times(), atol=1e-6)
    gt = se2.compose(np.broadcast_to(ODOM_IN_DLIO, (len(t), 3)), base_pose_odom(t - rec.t0))
    err = se2.relative(gt, cols["observation.state"].astype(np.float64))
    assert np.abs(err[:, :2]).max() < 0.01
    assert np.abs(err[:, 2]).max() < 0.01


def test_teleop_goals_and_paths_equal_ground_truth_labels(converted):
    rec, root, _ = converted
    _, cols, frames = _columns(root)
    t = frames["source_time_s"].to_numpy()
    ids = frames["source_image_index"].to_numpy()
    expected = teleop_samples(_gt_track_dlio(rec), t, ids, MISSION, TeleopConfig())
    valid = cols["observation.goal_source"][:, 0] == SOURCE_TELEOP
    np.testing.assert_array_equal(valid, expected.valid)
    assert valid.sum() > 20 and (~valid).sum() > 0  # goals past the end of the recording are empty
    assert (cols["observation.goal_source"][~valid, 0] == SOURCE_EMPTY).all()
    np.testing.assert_allclose(cols["observation.goal"][valid, 0], expected.goals[valid], atol=0.01)
    np.testing.assert_allclose(cols["action"][valid, 0], expected.paths[valid], atol=0.01)
    # Paper behaviour: the path spans min(5 s, t_g - t0) of motion at 0.6 m/s.
    lengths = metrics.path_length(torch.from_numpy(cols["action"][valid, 0]))
    assert lengths.max() <= 0.6 * 5.0 + 0.02


def test_elevation_aligned_with_world(converted):
    rec, root, _ = converted
    _, cols, frames = _columns(root)
    t = frames["source_time_s"].to_numpy() - rec.t0
    elev = cols["observation.elevation"]
    centers = robot_centric_cell_centers()
    checked = 0
    for k in range(0, len(t), 7):
        pose = base_pose_odom(t[k])
        world = se2.transform_points(pose[None], centers.reshape(1, -1, 2)).reshape(200, 200, 2)
        known = np.isfinite(elev[k])
        assert 0.2 < known.mean() < 0.8  # a 6 m map inside the 8 m crop, with an unknown strip
        safe = known & (distance_to_box_edge(world) > 0.08)
        diff = np.abs(elev[k][safe] - height_odom(world[safe]))
        assert diff.max() < 0.02, f"frame {k}: height error {diff.max():.3f} m"
        checked += 1
    assert checked >= 10
    # At the start the box (odom x 2..3, y 1.2..2) is ahead and to the left: +x and +y cells.
    box_cells = np.argwhere(elev[0] > BOX_HEIGHT / 2)
    assert len(box_cells) > 100
    xy = centers[box_cells[:, 0], box_cells[:, 1]]
    assert (xy[:, 1] > 1.0).all() and (xy[:, 0] > 1.9).all()


def test_images_and_metadata(converted):
    rec, root, writer = converted
    ds, _, _ = _columns(root)
    item = ds[3]
    assert tuple(item["observation.images.front"].shape) == (3, 32, 48)
    meta = load_limo_metadata(root)
    assert meta["schema_version"] == 1 and meta["num_goal_slots"] == 1
    assert meta["splits"] == {"test": [MISSION]}
    assert meta["episodes"][0]["mission"] == MISSION and meta["episodes"][0]["split"] == "test"
    mission = meta["missions"][MISSION]
    assert mission["camera_info"]["front"]["distortion_model"] == "equidistant"
    assert mission["counts"]["frames_read"] == len(rec.frame_times())
    assert mission["pose_frame"] == "dlio_map"
    card = dataset_card_text(meta)
    assert "observation.goal" in card and "metres, radians" in card and MISSION in card
    assert not (root.parent / f".{root.name}.partial").exists()
    assert writer.reports[0].frames_kept == len(rec.frame_times())


def test_dlio_correction_without_tf_static(tmp_path):
    rec = Recording(duration_s=4.0, with_tf_static=False, with_maps=False)
    write_ros1_mission(tmp_path / MISSION, rec, split_bags=False)
    track = GrandTourBagMission(tmp_path / MISSION).pose_track()
    gt = se2.compose(np.broadcast_to(ODOM_IN_DLIO, (len(track), 3)), base_pose_odom(track.times - rec.t0))
    err = se2.relative(gt, track.poses)
    assert np.abs(err).max() < 1e-3


def test_state_estimator_pose_source(tmp_path):
    rec = Recording(duration_s=4.0, with_maps=False)
    write_ros1_mission(tmp_path / MISSION, rec)
    track = GrandTourBagMission(tmp_path / MISSION, pose_source="state_estimator").pose_track()
    assert track.frame_id == "odom"
    np.testing.assert_allclose(track.poses, base_pose_odom(track.times - rec.t0), atol=1e-4)


def test_grandtour_preset_yaml_matches_builtin():
    raw = yaml.safe_load((REPO_ROOT / "configs" / "grandtour_topics.yaml").read_text())
    assert json.loads(json.dumps(raw)) == json.loads(json.dumps(GRANDTOUR_TOPICS))
    split = yaml.safe_load((REPO_ROOT / "configs" / "grandtour_split.yaml").read_text())
    assert len(split["test"]) == 6 and len(split["val"]) == 2


def test_side_cameras(tmp_path):
    import pytest as _pytest

    from converters.mission import MissionError

    rec = Recording(duration_s=3.0, with_maps=False, cameras=("front", "left"))
    write_ros1_mission(tmp_path / MISSION, rec)
    mission = GrandTourBagMission(tmp_path / MISSION)
    assert mission.cameras == ("front", "left")
    left = WriterConfig(image_height=32, image_width=48, cameras=["front", "left"], with_elevation=False)
    with LimoDatasetWriter("test/limo", tmp_path / "ds", left, show_progress=False) as writer:
        writer.add_mission(mission)
    ds, _, _ = _columns(tmp_path / "ds")
    assert tuple(ds[0]["observation.images.left"].shape) == (3, 32, 48)
    right = WriterConfig(image_height=32, image_width=48, cameras=["front", "right"], with_elevation=False)
    with (
        _pytest.raises(MissionError, match=r"has no \['right'\] camera"),
        LimoDatasetWriter("test/limo", tmp_path / "ds2", right, show_progress=False) as writer,
    ):
        writer.add_mission(GrandTourBagMission(tmp_path / MISSION))
    assert not (tmp_path / "ds2").exists()


def test_push_to_hub_sends_card(converted, monkeypatch):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from converters.to_lerobot import push_limo_dataset

    sent = {}
    monkeypatch.setattr(
        LeRobotDataset, "push_to_hub", lambda self, **kw: sent.update(kw, repo_id=self.repo_id)
    )
    _, root, _ = converted
    push_limo_dataset(root, "me/limo_test", private=True)
    assert sent["repo_id"] == "me/limo_test" and sent["private"] is True
    assert "LiMo" in sent["tags"] and "observation.goal_source" in sent["dataset_description"]
    assert "2601.17815" in sent["paper"]
