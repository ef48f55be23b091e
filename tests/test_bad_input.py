"""The converters' bad-input contract (README "Bad-input contract"), on ROS 1, ROS 2 sqlite3 and mcap bags.

Each item: bad input is an error naming what is wrong, or is dropped and counted in the summary; nothing is
silently wrong or lost, and no command deletes anything it did not write.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from bad_input_testing import (
    BLOCKING_CONVERT_SCRIPT,
    DLIO,
    FORMATS,
    MAPS,
    STATE,
    broken_odometry,
    convert_args,
    damage,
    mapping,
    small_recording,
    write_bag,
    write_yaml,
)
from convert_testing import ODOM_IN_DLIO, T_BASE_HESAI_YAW, base_pose_odom

from converters.generic_bags import BagMission
from converters.mission import MissionError
from converters.to_lerobot import LimoDatasetWriter, WriterConfig
from converters.topic_config import TopicConfig
from lerobot_limo import se2
from lerobot_limo.cli import convert as cli

REPO_ROOT = Path(__file__).resolve().parents[1]


def _convert(capsys, source, topics, root, *more):
    code = cli.main(convert_args(source, topics, root, *more))
    out = capsys.readouterr()
    return code, out.out, out.err


def _no_partial(root: Path) -> None:
    assert not (root.parent / f".{root.name}.partial").exists()
    assert not (root.parent / f".{root.name}.old").exists()


# ---- --overwrite=true replaces only what limo-convert writes


@pytest.mark.parametrize("fmt", FORMATS)
def test_overwrite_refuses_a_folder_that_is_not_a_dataset(tmp_path, capsys, fmt):
    bag = write_bag(tmp_path / "bags", fmt)
    topics = write_yaml(tmp_path / "topics.yaml", mapping())
    thesis = tmp_path / "thesis"
    thesis.mkdir()
    (thesis / "chapter1.tex").write_text("precious")
    code, _, err = _convert(capsys, bag, topics, thesis, "--overwrite=true")
    assert code == 1
    assert str(thesis) in err and "refusing to delete" in err
    assert (thesis / "chapter1.tex").read_text() == "precious"
    _no_partial(thesis)
    # An empty folder and an existing dataset are replaced.
    empty = tmp_path / "empty"
    empty.mkdir()
    assert _convert(capsys, bag, topics, empty, "--overwrite=true")[0] == 0
    assert (empty / "meta/info.json").is_file() and (empty / "meta/limo.json").is_file()
    assert _convert(capsys, bag, topics, empty, "--overwrite=true")[0] == 0
    _no_partial(empty)
    # A plain file is refused too.
    paper = tmp_path / "paper.pdf"
    paper.write_bytes(b"%PDF")
    code, _, err = _convert(capsys, bag, topics, paper, "--overwrite=true")
    assert code == 1 and "paper.pdf" in err and paper.read_bytes() == b"%PDF"


# ---- termination signals leave no partial folder and the old dataset intact


# SIGTERM on a ROS 1 bag's --overwrite=true run is checked with the same assertions (and the lock's) by
# test_bad_input_convert.py's test_second_run_on_a_root_names_the_first_and_touches_nothing.
@pytest.mark.parametrize(("fmt", "signame"), [("sqlite3", "SIGHUP"), ("mcap", "SIGINT")])
def test_termination_signal_leaves_no_partial_folder(tmp_path, capsys, fmt, signame):
    bag = write_bag(tmp_path / "bags", fmt)
    topics = write_yaml(tmp_path / "topics.yaml", mapping())
    root = tmp_path / "ds"
    assert _convert(capsys, bag, topics, root)[0] == 0
    info_before = (root / "meta/info.json").read_text()
    files_before = sorted(str(p.relative_to(root)) for p in root.rglob("*"))
    args = convert_args(bag, topics, root, "--overwrite=true", "--geometric.goals_per_frame=1")
    env = {**os.environ, "PYTHONPATH": str(REPO_ROOT), "HF_HUB_OFFLINE": "1"}
    proc = subprocess.Popen(
        [sys.executable, "-c", BLOCKING_CONVERT_SCRIPT, *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        cwd=tmp_path,
    )
    try:
        deadline = time.monotonic() + 120
        line = ""
        while "LABELLING" not in line and time.monotonic() < deadline and proc.poll() is None:
            line = proc.stdout.readline()
        assert "LABELLING" in line, proc.stderr.read()
        assert (tmp_path / ".ds.partial").is_dir()
        proc.send_signal(getattr(signal, signame))
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    signum = getattr(signal, signame)
    if signame == "SIGINT":
        assert proc.returncode != 0
    else:
        assert proc.returncode == 128 + signum, err
        assert f"interrupted by {signame}" in err
    _no_partial(root)
    assert (root / "meta/info.json").read_text() == info_before
    assert sorted(str(p.relative_to(root)) for p in root.rglob("*")) == files_before
    assert json.loads(info_before)["total_frames"] > 0


class _SignalInAFinaliser:
    """Sends SIGTERM from ``__del__``: Python runs the handler there, and an exception raised in a finaliser is
    only printed ("Exception ignored in ..."), the conversion goes on (seen with regex's ``Group.__del__``)."""

    def __del__(self):
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(0.05)  # the handler runs here, inside the finaliser


def test_a_signal_lost_in_a_finaliser_still_ends_the_conversion(tmp_path, capsys, caplog, monkeypatch):
    bag = write_bag(tmp_path / "bags", "ros1")
    topics = write_yaml(tmp_path / "topics.yaml", mapping())
    add, calls = LimoDatasetWriter._add, []

    def add_then_lose_a_signal(self, *args):
        calls.append(1)
        if len(calls) == 3:
            _SignalInAFinaliser()  # dropped at once: its __del__ swallows the handler's ConversionInterrupted
        return add(self, *args)

    monkeypatch.setattr(LimoDatasetWriter, "_add", add_then_lose_a_signal)
    root = tmp_path / "ds"
    with caplog.at_level(logging.DEBUG, logger="converters.to_lerobot"):
        code, _, err = _convert(capsys, bag, topics, root)
    assert code == 128 + signal.SIGTERM, err
    lost = [r for r in caplog.records if "termination signal's exception was lost" in r.getMessage()]
    assert len(lost) == 1 and "_SignalInAFinaliser" in lost[0].getMessage()  # the first raise really was lost
    assert "Traceback" not in err and "Exception ignored" not in err  # no traceback: the one line says it
    assert "limo-convert: interrupted by SIGTERM; nothing was written" in err
    assert len(calls) == 3  # the writer raised it again before it wrote the frame
    assert not root.exists()
    _no_partial(root)


# ---- the topic YAML is validated completely


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"tf_topc": "/tf"}, "unknown key tf_topc; did you mean 'tf_topic'?"),
        (
            {"cameras": {"front": {"topic": "/f", "camera_inf": "/i"}}},
            "unknown key cameras.front.camera_inf; did you mean 'camera_info'?",
        ),
        (
            {"elevation": {"topic": "/m", "layr": "elevation"}},
            "unknown key elevation.layr; did you mean 'layer'?",
        ),
        (
            {"poses": {"odom": {"type": "odometry", "topic": "/o", "base_fram": "base"}}},
            "unknown key poses.odom.base_fram; did you mean 'base_frame'?",
        ),
        ({"cameras": {"frnt": {"topic": "/f"}}}, "camera 'frnt' is not one of"),
        ({"poses": {"odom": {"type": "odometri", "topic": "/o"}}}, "did you mean 'odometry'?"),
        ({"cameras": {"front": {"topic": 3}}}, "cameras.front.topic must be a topic name"),
        ({"poses": {"odom": {"topic": "/o", "correction": [0, "x", 0]}}}, "correction must be [x, y, yaw]"),
    ],
)
def test_topic_yaml_unknown_keys_name_the_closest_valid_key(change, message):
    with pytest.raises(ValueError) as err:
        TopicConfig.from_dict(mapping(**change), "my_topics.yaml")
    assert "topic mapping my_topics.yaml" in str(err.value)
    assert message in str(err.value)


@pytest.mark.parametrize("fmt", FORMATS)
def test_every_named_topic_must_be_in_the_bag(tmp_path, capsys, fmt):
    bag = write_bag(tmp_path / "bags", fmt)
    cameras = {"front": {"topic": "/boxi/hdr/front/image_raw/compressed", "camera_info": "/front/info"}}
    cases = {
        "camera_info": (mapping(cameras=cameras), "/front/info (camera_info of camera front)"),
        "elevation": (mapping(elevation={"topic": "/elevation_map"}), "/elevation_map (elevation map)"),
        "tf_static": (mapping(tf_static_topic="/tf_statc"), "/tf_statc (tf topic named in the mapping)"),
        "pose": (
            mapping(poses={"odom": {"type": "odometry", "topic": "/odom"}}),
            "/odom (pose source 'odom')",
        ),
    }
    for what, (raw, named) in cases.items():
        with pytest.raises(MissionError) as err:
            BagMission(bag, TopicConfig.from_dict(raw, "t.yaml"))
        msg = str(err.value)
        assert named in msg and "named in t.yaml" in msg and str(bag) in msg, what
        assert "topics present:" in msg and f"{STATE} [nav_msgs/msg/Odometry]" in msg, what
    # No elevation section: an error unless maps are turned off (all-NaN maps would pass for data).
    topics = write_yaml(tmp_path / "no_maps.yaml", mapping(elevation=None))
    code, _, err = _convert(capsys, bag, topics, tmp_path / "ds")
    assert code == 1 and "has no 'elevation' section" in err and "--writer.with_elevation=false" in err
    assert not (tmp_path / "ds").exists()
    code, out, _ = _convert(capsys, bag, topics, tmp_path / "ds", "--writer.with_elevation=false")
    assert code == 0 and "kept 30" in out


# ---- pose frames: the pose of another frame than the base needs a transform chain


def _dlio_mapping(**src):
    raw = mapping(pose="lidar", elevation={"topic": MAPS, "pose": "odom"})
    raw["poses"]["lidar"] = {"type": "odometry", "topic": DLIO, "base_frame": "base", **src}
    return raw


def _tf_base_to_lidar(ts):
    """/tf base -> hesai_lidar at 10 Hz (a mounting published on /tf instead of /tf_static)."""
    from convert_testing import _tf

    rec = small_recording()
    pose = np.array([0.0, 0.0, T_BASE_HESAI_YAW])
    return [
        ("/tf", "tf2_msgs/msg/TFMessage", rec.t0 + t, _tf(ts, rec.t0 + t, "base", "hesai_lidar", pose))
        for t in np.arange(0.0, rec.duration_s, 0.1)
    ]


def _dlio_error(track, rec):
    gt = se2.compose(np.broadcast_to(ODOM_IN_DLIO, (len(track), 3)), base_pose_odom(track.times - rec.t0))
    return np.abs(se2.relative(gt, track.poses)).max()


@pytest.mark.parametrize("fmt", FORMATS)
def test_pose_of_another_frame_needs_a_transform_chain(tmp_path, fmt):
    rec = small_recording(with_tf_static=False)
    bag = write_bag(tmp_path / "plain", fmt, rec)
    mission = BagMission(bag, TopicConfig.from_dict(_dlio_mapping(), "t.yaml"))
    with pytest.raises(MissionError) as err:
        mission.pose_track()
    msg = str(err.value)
    assert "frame 'hesai_lidar'" in msg and "base frame is 'base'" in msg
    assert "no transforms found" in msg and "poses.lidar.correction" in msg
    # An explicit correction in the YAML is used (planar: the LiDAR's yaw; no lever arm here).
    corrected = TopicConfig.from_dict(_dlio_mapping(correction=[0.0, 0.0, -T_BASE_HESAI_YAW]), "t.yaml")
    assert _dlio_error(BagMission(bag, corrected).pose_track(), rec) < 1e-3
    # /tf_static gives the exact chain (the recording's lever arm included).
    rec_static = small_recording(lever_arm=0.38)
    bag = write_bag(tmp_path / "static", fmt, rec_static)
    track = BagMission(bag, TopicConfig.from_dict(_dlio_mapping(), "t.yaml")).pose_track()
    assert _dlio_error(track, rec_static) < 1e-3
    # A chain on /tf works too (interpolated at each pose time); the transforms found are listed otherwise.
    bag = write_bag(tmp_path / "tf", fmt, small_recording(with_tf_static=False), extra=_tf_base_to_lidar)
    track = BagMission(bag, TopicConfig.from_dict(_dlio_mapping(), "t.yaml")).pose_track()
    assert _dlio_error(track, rec) < 1e-3 and len(track) > 50
    other_base = _dlio_mapping(base_frame="base_link")
    with pytest.raises(MissionError, match=r"transforms found in \['/tf'\]: \['base -> hesai_lidar'\]"):
        BagMission(bag, TopicConfig.from_dict(other_base, "t.yaml")).pose_track()


# ---- damaged bags: an error naming the bag and where reading stopped, or the readable part and a count

_DAMAGE = {"ros1": (0.3, 4096), "sqlite3": (0.7, 4096), "mcap": (0.6, 4096)}


@pytest.mark.parametrize("fmt", FORMATS)
def test_damaged_bag_is_an_error_or_a_counted_loss(tmp_path, capsys, fmt):
    bag = write_bag(tmp_path / "bags", fmt)
    damage(bag, *_DAMAGE[fmt])
    topics = write_yaml(tmp_path / "topics.yaml", mapping())
    code, _, err = _convert(capsys, bag, topics, tmp_path / "ds")
    assert code == 1
    assert str(bag) in err and "stopped at bag time 17000000" in err and "keep_readable" in err
    assert not (tmp_path / "ds").exists()
    code, out, _ = _convert(capsys, bag, topics, tmp_path / "ds", "--source.keep_readable=true")
    assert code == 0
    lost = [line for line in out.splitlines() if "messages lost to a damaged bag" in line]
    assert lost and all(int(line.split("note")[1].split(":")[0]) > 0 for line in lost)


def _garbage_odometry(ts):
    rec = small_recording()
    return [(STATE, "nav_msgs/msg/Odometry", rec.t0 + 1.234, b"\x01\x02\x03")]


@pytest.mark.parametrize("fmt", FORMATS)
def test_undecodable_message_is_dropped_and_counted(tmp_path, fmt):
    bag = write_bag(tmp_path / "bags", fmt, extra=_garbage_odometry)
    mission = BagMission(bag, TopicConfig.from_dict(mapping(), "t.yaml"))
    track = mission.pose_track()
    assert len(track) == 60  # every good message is used
    reason = f"undecodable nav_msgs/msg/Odometry messages on {STATE} dropped"
    assert mission.read_log.counts == {reason: 1}
    assert mission.read_log.times[reason] == [pytest.approx(small_recording().t0 + 1.236, abs=1e-3)]


# ---- invalid poses: dropped and counted per reason with their times; the mission goes on


@pytest.mark.parametrize("fmt", FORMATS)
def test_invalid_poses_are_dropped_and_counted(tmp_path, fmt):
    rules = [(1.0, 1.0, "nan_q"), (1.5, 1.5, "zero_q"), (0.5, 0.5, "nan_p"), (2.0, 2.6, "nan_p")]
    rec = small_recording()
    rec.extra["edit"] = broken_odometry(rules)
    bag = write_bag(tmp_path / "bags", fmt, rec)
    small = WriterConfig(image_height=32, image_width=48)
    with LimoDatasetWriter("test/bad", tmp_path / "ds", small, show_progress=False) as writer:
        report = writer.add_mission(BagMission(bag, TopicConfig.from_dict(mapping(), "t.yaml")))
    prefix = f"pose samples dropped (pose source 'odom', {STATE}): "
    assert report.notes[prefix + "NaN or infinite quaternion"] == 1
    assert report.notes[prefix + "zero-norm quaternion"] == 1
    assert report.notes[prefix + "NaN or infinite position"] == 1 + 13  # 0.5 s and 2.0 .. 2.6 s at 20 Hz
    assert report.times[prefix + "zero-norm quaternion"] == [pytest.approx(rec.t0 + 1.5, abs=1e-3)]
    assert report.times[prefix + "NaN or infinite position"][:2] == pytest.approx(
        [rec.t0 + 0.5, rec.t0 + 2.0], abs=1e-3
    )
    # Single dropped samples are bridged (0.1 s gap); the 0.7 s gap loses the frames inside it, counted.
    gap_drops = report.dropped["no pose at the image time (outside the odometry or across a gap)"]
    assert 6 <= gap_drops <= 8
    assert report.frames_kept == 30 - gap_drops and report.episodes == 2


# ---- an episode is split where a frame is dropped: LeRobot timestamps stay true


@pytest.mark.parametrize("fmt", FORMATS)
def test_episode_split_where_a_frame_is_dropped(tmp_path, capsys, fmt):
    import pyarrow.parquet as pq
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    bag = write_bag(tmp_path / "bags", fmt, small_recording(corrupt_images=(7, 19, 20)))
    topics = write_yaml(tmp_path / "topics.yaml", mapping())
    root = tmp_path / "ds"
    code, out, _ = _convert(capsys, bag, topics, root)
    assert code == 0 and "dropped      3: undecodable image" in out
    assert "new episode: a frame missing" in out
    ds = LeRobotDataset("test/bad", root=root)
    hf = ds.hf_dataset.with_format("numpy")
    episode, timestamp = np.asarray(hf["episode_index"]), np.asarray(hf["timestamp"])
    frames = pq.read_table(root / "meta/limo_frames.parquet").to_pandas()
    assert (frames["episode_index"].to_numpy() == episode).all()
    source = frames["source_time_s"].to_numpy()
    assert ds.meta.total_episodes == 3  # 0-6, 8-18, 21-29
    for e in np.unique(episode):
        inside = episode == e
        since_first = source[inside] - source[inside][0]
        assert np.abs(timestamp[inside] - since_first).max() <= 0.5 / ds.fps


def test_camera_rate_other_than_fps_is_an_error(tmp_path, capsys):
    bag = write_bag(tmp_path / "bags", "mcap", small_recording(image_hz=5.0))
    topics = write_yaml(tmp_path / "topics.yaml", mapping())
    code, _, err = _convert(capsys, bag, topics, tmp_path / "ds")
    assert code == 1 and "runs at about 5.00 Hz but the dataset fps is 10; pass --writer.fps=5" in err
    code, out, _ = _convert(capsys, bag, topics, tmp_path / "ds", "--writer.fps=5")
    assert code == 0 and "kept 15, 1 episode(s)" in out


def test_invalid_poses_in_zarr_and_tf_are_dropped_and_counted(tmp_path):
    import zarr
    from convert_testing import _tf, write_zarr_mission

    from converters.grandtour_zarr import GrandTourZarrMission

    rec = small_recording()
    folder = write_zarr_mission(tmp_path / "2024-11-02-17-18-32", rec)
    dlio = zarr.open_group(str(folder / "data" / "dlio_map_odometry"), mode="r+")
    quat, pos = dlio["pose_orien"][...], dlio["pose_pos"][...]
    quat[10], pos[20] = np.nan, np.nan
    quat[30] = 0.0
    dlio["pose_orien"][...], dlio["pose_pos"][...] = quat, pos
    mission = GrandTourZarrMission(folder)
    assert len(mission.pose_track()) == 60 - 3
    counts = {reason.split(": ")[-1]: n for reason, n in mission.read_log.counts.items()}
    assert counts == {
        "NaN or infinite quaternion": 1,
        "NaN or infinite position": 1,
        "zero-norm quaternion": 1,
    }

    # A /tf chain pose source: a transform with a zero quaternion is dropped and counted, the rest used.
    def tf_with_a_bad_one(ts):
        out = []
        for k, t in enumerate(np.arange(0.0, rec.duration_s, 0.05)):
            msg = _tf(ts, rec.t0 + t, "odom", "base", base_pose_odom(t))
            if k == 7:
                from dataclasses import replace

                tr = msg.transforms[0]
                zero = ts.types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=0.0)
                msg = replace(msg, transforms=[replace(tr, transform=replace(tr.transform, rotation=zero))])
            out.append(("/tf", "tf2_msgs/msg/TFMessage", rec.t0 + t, msg))
        return out

    bag = write_bag(tmp_path / "bags", "sqlite3", extra=tf_with_a_bad_one)
    raw = mapping(poses={"tf": {"type": "tf", "parent_frame": "odom", "child_frame": "base"}}, pose="tf")
    raw["elevation"]["pose"] = "tf"
    mission = BagMission(bag, TopicConfig.from_dict(raw, "t.yaml"))
    track = mission.pose_track()
    assert len(track) == 59
    assert mission.read_log.counts == {"transforms on /tf dropped: zero-norm quaternion": 1}
    np.testing.assert_allclose(track.poses, base_pose_odom(track.times - rec.t0), atol=1e-4)
