"""Bad input fails with a clear message, odd timing is handled, and no corrupt dataset is left behind."""

from __future__ import annotations

import numpy as np
import pytest
from convert_testing import Recording, base_pose_odom, write_ros1_mission

from converters.grandtour_bags import GrandTourBagMission
from converters.mission import MissionError
from converters.to_lerobot import LimoDatasetWriter, WriterConfig, load_limo_metadata
from lerobot_limo import se2
from lerobot_limo.cli import convert as cli

MISSION = "2024-11-18-13-22-14"


def _writer(root, label_frame=None, batch_size=16, **kw):
    small = WriterConfig(image_height=32, image_width=48, batch_size=batch_size)
    return LimoDatasetWriter("test/r", root, small, label_frame=label_frame, show_progress=False, **kw)


def _write(tmp_path, name="m", **rec_kw):
    rec = Recording(duration_s=rec_kw.pop("duration_s", 4.0), map_hz=2.0, **rec_kw)
    return rec, write_ros1_mission(tmp_path / name, rec, mission=MISSION)


def _no_dataset_left(root):
    assert not root.exists()
    assert not (root.parent / f".{root.name}.partial").exists()


def test_truncated_bag(tmp_path):
    _, folder = _write(tmp_path)
    bag = folder / f"{MISSION}_hdr_front.bag"
    bag.write_bytes(bag.read_bytes()[: bag.stat().st_size // 2])
    with pytest.raises(MissionError, match=rf"cannot open bag .*{bag.name}.*truncated or corrupt"):
        GrandTourBagMission(folder)
    out = tmp_path / "ds"
    assert (
        cli.main(
            ["--source.type=grandtour_bags", f"--source.path={folder}", f"--root={out}", "--progress=false"]
        )
        == 1
    )
    _no_dataset_left(out)


def test_corrupt_image_is_dropped_with_reason(tmp_path):
    rec, folder = _write(tmp_path, corrupt_images=(5, 6))
    with _writer(tmp_path / "ds") as writer:
        report = writer.add_mission(GrandTourBagMission(folder))
    assert report.dropped == {"undecodable image": 2}
    assert report.frames_kept == len(rec.frame_times()) - 2


def test_missing_topic_lists_topics_present(tmp_path):
    _, folder = _write(tmp_path)
    (folder / f"{MISSION}_dlio.bag").unlink()
    mission = GrandTourBagMission(folder)
    with pytest.raises(MissionError) as err:
        mission.pose_track()
    msg = str(err.value)
    assert "topic /boxi/dlio/lidar_map_odometry (pose source 'dlio') is not in" in msg
    assert (
        "topics present:" in msg
        and "/boxi/hdr/front/image_raw/compressed [sensor_msgs/msg/CompressedImage]" in msg
    )
    # The state estimator is still there: the alternative pose source converts the mission.
    assert len(GrandTourBagMission(folder, pose_source="state_estimator").pose_track()) > 10


def test_clock_jumps_and_out_of_order(tmp_path):
    times = np.concatenate([np.arange(0.0, 2.0, 0.1), np.arange(4.0, 6.0, 0.1), [7.5]]) + 0.013
    offsets = {3: 0.12, 4: -0.12}  # two stamps swapped relative to the recording order (within the window)
    offsets.update({k: -3.0 for k in (30, 31)})  # a backwards clock jump beyond the reorder window
    rec, folder = _write(
        tmp_path, duration_s=8.0, image_times=times, image_stamp_offsets=offsets, shuffle_odometry=True
    )
    with _writer(tmp_path / "ds") as writer:
        report = writer.add_mission(GrandTourBagMission(folder))
    assert report.frames_read == len(times)
    late = [r for r in report.dropped if "earlier than the reorder window" in r]
    assert late and report.dropped[late[0]] == 2
    assert (
        report.dropped["segment shorter than 2 frames (LeRobot stats need 2+)"] == 1
    )  # the lone frame at 7.5 s
    # The 2 s gap splits the mission, and so do the two frames dropped at 5.0 and 5.1 s (timestamps stay true).
    assert report.episodes == 3
    assert report.notes["new episode after a time gap"] == 2  # 2.0 -> 4.0 s and 5.9 -> 7.5 s
    assert sum(n for r, n in report.notes.items() if r.startswith("new episode: a frame missing")) == 1
    meta = load_limo_metadata(tmp_path / "ds")
    assert [e["segment"] for e in meta["episodes"]] == [0, 1, 2]
    import pyarrow.parquet as pq

    frames = pq.read_table(tmp_path / "ds" / "meta/limo_frames.parquet").to_pandas()
    t = frames["source_time_s"].to_numpy()
    assert np.all(np.diff(t[frames["episode_index"] == 0]) > 0)  # time order restored
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    states = np.asarray(
        LeRobotDataset("test/r", root=tmp_path / "ds").hf_dataset.with_format("numpy")["observation.state"]
    )
    # Shuffled odometry messages still give exact poses (state estimator frame here: compare in odom).
    track = GrandTourBagMission(folder, pose_source="state_estimator").pose_track()
    np.testing.assert_allclose(track.poses, base_pose_odom(track.times - rec.t0), atol=1e-4)
    assert np.isfinite(states).all()


def test_odometry_gap_drops_frames(tmp_path):
    rec, folder = _write(tmp_path, duration_s=5.0, odometry_gap=(2.0, 3.0))
    with _writer(tmp_path / "ds") as writer:
        report = writer.add_mission(GrandTourBagMission(folder, pose_source="state_estimator"))
    n_gap = report.dropped["no pose at the image time (outside the odometry or across a gap)"]
    assert 8 <= n_gap <= 11
    assert report.episodes == 2
    _ = se2  # poses on both sides are checked by the round-trip tests


def test_empty_mission_writes_nothing(tmp_path):
    from rosbags.rosbag1 import Writer

    from converters.ros_types import ros1_typestore

    _, folder = _write(tmp_path)
    bag = folder / f"{MISSION}_hdr_front.bag"
    bag.unlink()
    with Writer(bag) as writer:  # the topics exist but carry no message
        writer.add_connection(
            "/boxi/hdr/front/image_raw/compressed",
            "sensor_msgs/msg/CompressedImage",
            typestore=ros1_typestore(),
        )
        writer.add_connection(
            "/boxi/hdr/front/camera_info", "sensor_msgs/msg/CameraInfo", typestore=ros1_typestore()
        )
    out = tmp_path / "ds"
    with (
        pytest.raises(MissionError, match="no frames kept in any mission"),
        _writer(out) as writer,
    ):
        report = writer.add_mission(GrandTourBagMission(folder))
        assert report.error == "no key-camera images in the mission"
    _no_dataset_left(out)


def test_interrupted_conversion_leaves_no_dataset(tmp_path):
    _, folder = _write(tmp_path)
    out = tmp_path / "ds"
    calls = []

    def label_frame(elevation):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt  # Ctrl-C in the middle of the mission
        n = len(elevation)
        return np.zeros((n, 1, 3), np.float32), np.zeros((n, 1, 50, 3), np.float32)

    with (
        pytest.raises(KeyboardInterrupt),
        _writer(out, label_frame, batch_size=8, geometric_goals_per_frame=1) as w,
    ):
        w.add_mission(GrandTourBagMission(folder))
    _no_dataset_left(out)
    # A crash (kill -9) can leave the partial folder: the next run removes it and writes the dataset.
    stale = out.parent / f".{out.name}.partial"
    stale.mkdir()
    (stale / "junk").write_text("x")
    with _writer(out) as w:
        w.add_mission(GrandTourBagMission(folder))
    assert out.is_dir() and not stale.exists() and not (out / "junk").exists()


def test_skip_failed_missions(tmp_path):
    _, good = _write(tmp_path, name="good")
    _, bad = _write(tmp_path, name="bad")
    (bad / f"{MISSION}_dlio.bag").unlink()
    out = tmp_path / "ds"
    with pytest.raises(MissionError, match="lidar_map_odometry"), _writer(out) as w:
        w.add_mission(GrandTourBagMission(bad))
    _no_dataset_left(out)
    with _writer(out, skip_failed_missions=True) as w:
        bad_report = w.add_mission(GrandTourBagMission(bad))
        w.add_mission(_renamed(GrandTourBagMission(good), "2024-11-18-17-31-36"))
    assert "lidar_map_odometry" in bad_report.error
    meta = load_limo_metadata(out)
    assert [e["mission"] for e in meta["episodes"]] == ["2024-11-18-17-31-36"]
    assert "lidar_map_odometry" in meta["missions"][MISSION]["counts"]["error"]


def _renamed(mission, name):
    mission.name = name
    return mission
