"""Generic ROS1 / ROS2 (sqlite3, mcap) bags through a topic-mapping YAML."""

from __future__ import annotations

import numpy as np
import pytest
import yaml
from convert_testing import ODOM_IN_DLIO, Recording, base_pose_odom, write_ros1_mission, write_ros2_mission

from converters.generic_bags import BagMission, find_bag_missions
from converters.to_lerobot import LimoDatasetWriter, WriterConfig
from converters.topic_config import TopicConfig
from lerobot_limo import se2
from lerobot_limo.cli import convert as cli

REPO_ROOT = __import__("pathlib").Path(__file__).resolve().parents[1]

TF_MAPPING = {
    "cameras": {
        "front": {
            "topic": "/boxi/hdr/front/image_raw/compressed",
            "camera_info": "/boxi/hdr/front/camera_info",
        }
    },
    "poses": {"tf_base": {"type": "tf", "parent_frame": "odom", "child_frame": "base", "base_frame": "base"}},
    "pose": "tf_base",
    "elevation": {
        "topic": "/anymal/elevation_mapping/elevation_map_raw",
        "layer": "elevation",
        "pose": "tf_base",
    },
}


def _states(root):
    import pyarrow.parquet as pq
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("test/g", root=root)
    hf = ds.hf_dataset.with_format("numpy")
    t = pq.read_table(root / "meta/limo_frames.parquet").column("source_time_s").to_numpy()
    return t, np.asarray(hf["observation.state"]), np.asarray(hf["observation.elevation"])


def test_ros1_tf_chain_pose_via_yaml_cli(tmp_path):
    rec = Recording(duration_s=4.0, with_tf_dynamic=True, map_hz=2.0)
    bag_dir = write_ros1_mission(tmp_path / "run", rec, mission="myrun", split_bags=False)
    topics = tmp_path / "topics.yaml"
    topics.write_text(yaml.safe_dump(TF_MAPPING))
    out = tmp_path / "ds"
    args = [
        "--source.type=bags",
        f"--source.path={bag_dir / 'myrun_all.bag'}",
        f"--source.topics={topics}",
        "--repo_id=test/g",
        f"--root={out}",
        "--writer.image_height=32",
        "--writer.image_width=48",
        "--progress=false",
    ]
    assert cli.main(args) == 0
    t, states, elev = _states(out)
    gt = base_pose_odom(t - rec.t0)
    assert np.abs(se2.relative(gt, states.astype(np.float64))).max() < 0.01
    assert np.isfinite(elev).mean() > 0.2


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_ros2_bag_with_grandtour_preset(tmp_path, storage):
    # The preset names all three cameras and their camera_info: a bag must hold them all.
    rec = Recording(duration_s=4.0, lever_arm=0.38, map_hz=2.0, cameras=("front", "left", "right"))
    bag = write_ros2_mission(tmp_path / f"ros2_{storage}", rec, storage=storage)
    assert find_bag_missions(tmp_path) == [[bag]]
    mission = BagMission(bag, TopicConfig.from_yaml(REPO_ROOT / "configs" / "grandtour_topics.yaml"))
    assert mission.is_ros2 and mission.cameras == ("front", "left", "right")
    small = WriterConfig(image_height=32, image_width=48)
    with LimoDatasetWriter("test/g", tmp_path / "ds", small, show_progress=False) as writer:
        writer.add_mission(mission)
    t, states, elev = _states(writer.root)
    assert len(t) == len(rec.frame_times())
    gt = se2.compose(np.broadcast_to(ODOM_IN_DLIO, (len(t), 3)), base_pose_odom(t - rec.t0))
    err = se2.relative(gt, states.astype(np.float64))
    assert np.abs(err[:, :2]).max() < 0.01 and np.abs(err[:, 2]).max() < 0.01  # exact chain incl. lever arm
    assert np.isfinite(elev).mean() > 0.2


def test_topic_yaml_errors_name_the_key(tmp_path):
    bad = dict(TF_MAPPING, pose="nope")
    with pytest.raises(ValueError, match="'pose' is 'nope', not one of the pose sources"):
        TopicConfig.from_dict(bad, "x.yaml")
    bad = {"cameras": {"top": "/x"}, "poses": {"a": {"topic": "/o"}}}
    with pytest.raises(ValueError, match="camera 'top' is not one of"):
        TopicConfig.from_dict(bad, "x.yaml")
    bad = {"cameras": {"front": "/x"}, "poses": {"a": {"type": "tf"}}}
    with pytest.raises(ValueError, match=r"poses.a \(tf\) needs 'parent_frame' and 'child_frame'"):
        TopicConfig.from_dict(bad, "x.yaml")
