"""limo-convert CLI: flags, summary, split file, overwrite refusal, the geometric hook."""

from __future__ import annotations

import numpy as np
import pytest
from convert_testing import Recording, write_ros1_mission

from converters.grandtour_bags import GrandTourBagMission
from converters.to_lerobot import LimoDatasetWriter, MissionSplit, WriterConfig, load_limo_metadata
from lerobot_limo.cli import convert as cli
from lerobot_limo.dataset_schema import NUM_WAYPOINTS, SOURCE_EMPTY, SOURCE_GEOMETRIC

REPO_ROOT = __import__("pathlib").Path(__file__).resolve().parents[1]
MISSIONS = ("2024-11-02-17-18-32", "2024-11-14-13-45-37")


@pytest.fixture(scope="module")
def missions_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("gt")
    for name in MISSIONS:
        write_ros1_mission(root / name, Recording(duration_s=4.0, map_hz=2.0), mission=name)
    return root


def _args(missions_dir, out, *extra):
    return [
        "--source.type=grandtour_bags",
        f"--source.path={missions_dir}",
        "--repo_id=test/cli",
        f"--root={out}",
        "--writer.image_height=32",
        "--writer.image_width=48",
        "--progress=false",
        *extra,
    ]


def test_cli_converts_folder_with_split_and_summary(missions_dir, tmp_path, capsys):
    out = tmp_path / "ds"
    split = REPO_ROOT / "configs" / "grandtour_split.yaml"
    assert cli.main(_args(missions_dir, out, f"--split_file={split}", "--teleop.variant=released")) == 0
    printed = capsys.readouterr().out
    assert "read 40, kept 40" in printed and "total: read 80 frames, kept 80" in printed
    assert "teleop slot empty" in printed  # the reason for each empty slot is listed
    meta = load_limo_metadata(out)
    assert meta["splits"] == {"test": [MISSIONS[0]], "val": [MISSIONS[1]]}
    assert [e["mission"] for e in meta["episodes"]] == list(MISSIONS)
    assert meta["teleop"]["variant"] == "released"
    # Existing dataset: refused without --overwrite, replaced with it.
    assert cli.main(_args(missions_dir, out)) == 1
    assert "already exists" in capsys.readouterr().err
    assert (
        cli.main(_args(missions_dir, out, "--overwrite=true", "--split=train", f"--missions=[{MISSIONS[1]}]"))
        == 0
    )
    meta = load_limo_metadata(out)
    assert meta["splits"] == {"train": [MISSIONS[1]]}


def test_geometric_flags_are_checked_before_anything_is_written(missions_dir, tmp_path, capsys):
    out = tmp_path / "ds"
    assert cli.main(_args(missions_dir, out, "--geometric.goals_per_frame=2", "--device=gpu0")) == 1
    assert "gpu0" in capsys.readouterr().err
    assert not out.exists()


def test_label_frame_hook_fills_geometric_slots(missions_dir, tmp_path):
    calls = []

    def label_frame(elevation):
        b = len(elevation)
        calls.append(elevation.shape)
        goals = np.tile(np.array([[2.0, 0.5, 0.1], [np.nan, np.nan, np.nan]], np.float32), (b, 1, 1))
        paths = np.zeros((b, 2, NUM_WAYPOINTS, 3), np.float32)
        paths[:, 0, :, 0] = np.linspace(0, 2, NUM_WAYPOINTS)
        return goals, paths

    with LimoDatasetWriter(
        "test/geo",
        tmp_path / "ds",
        WriterConfig(image_height=32, image_width=48, with_elevation=False, batch_size=8),
        geometric_goals_per_frame=2,
        label_frame=label_frame,
        show_progress=False,
    ) as writer:
        writer.add_mission(GrandTourBagMission(missions_dir / MISSIONS[0]))
    assert calls and all(c[1:] == (200, 200) and c[0] <= 8 for c in calls)
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("test/geo", root=writer.root)
    assert "observation.elevation" not in ds.features
    hf = ds.hf_dataset.with_format("numpy")
    src = np.asarray(hf["observation.goal_source"])
    goals = np.asarray(hf["observation.goal"])
    assert src.shape == (40, 3)
    assert (src[:, 1] == SOURCE_GEOMETRIC).all() and (src[:, 2] == SOURCE_EMPTY).all()
    np.testing.assert_allclose(goals[:, 1], [[2.0, 0.5, 0.1]] * 40)
    assert load_limo_metadata(writer.root)["geometric_labelled"] is True


def test_split_file_parsing(tmp_path):
    split = MissionSplit.from_yaml(REPO_ROOT / "configs" / "grandtour_split.yaml")
    assert split.split_of("2024-11-02-17-18-32") == "test"
    assert split.split_of("2024-11-18-13-48-19") == "val"
    assert split.split_of("2024-11-10-10-10-10") == "train"
    assert split.split_of("2024-11-04-16-52-38") is None
    bad = tmp_path / "bad.yaml"
    bad.write_text("test: [a]\nval: [a]\n")
    with pytest.raises(ValueError, match="mission a is in both test and val"):
        MissionSplit.from_yaml(bad)


def test_folder_with_a_corrupt_mission(missions_dir, tmp_path, capsys):
    import shutil

    src = tmp_path / "missions"
    shutil.copytree(missions_dir, src)
    bad = src / MISSIONS[1] / f"{MISSIONS[1]}_dlio.bag"
    bad.write_bytes(bad.read_bytes()[:100])  # truncated download
    out = tmp_path / "ds"
    args = _args(src, out)
    args[0:2] = ["--source.type=grandtour_bags", f"--source.path={src}"]
    assert cli.main(args) == 1
    assert f"{MISSIONS[1]}_dlio.bag" in capsys.readouterr().err
    assert not out.exists()
    assert cli.main([*args, "--skip_failed_missions=true"]) == 0
    printed = capsys.readouterr().out
    assert f"{MISSIONS[1]} [train]: read 0, kept 0, ERROR: cannot open bag" in printed
    meta = load_limo_metadata(out)
    assert meta["splits"] == {"train": [MISSIONS[0]]}
    assert "cannot open bag" in meta["missions"][MISSIONS[1]]["counts"]["error"]


def test_video_codec_and_preset_reach_the_encoder_and_the_video_decodes(missions_dir, tmp_path):
    import av
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    out = tmp_path / "ds"
    flags = ("--writer.vcodec=h264", "--writer.video_preset=ultrafast", f"--missions=[{MISSIONS[0]}]")
    assert cli.main(_args(missions_dir, out, *flags)) == 0
    video = next((out / "videos").rglob("*.mp4"))
    with av.open(str(video)) as container:
        stream = container.streams.video[0]
        assert stream.codec_context.name == "h264"
        frames = sum(1 for _ in container.decode(stream))
    assert frames == 40
    with av.open(str(video)) as container:  # x264 writes its settings into the stream
        sei = bytes(next(container.demux(video=0)))
    assert b"x264" in sei and b"subme=0" in sei  # ultrafast's sub-pixel search level, not medium's 7
    dataset = LeRobotDataset("test/cli", root=out, video_backend="pyav")
    image = dataset[17]["observation.images.front"]
    assert tuple(image.shape) == (3, 32, 48) and float(image.std()) > 0


@pytest.mark.parametrize(
    ("flags", "expected"),
    [
        (["--writer.vcodec=h264", "--writer.video_preset=turbo"], "must be one of ultrafast, superfast"),
        (["--writer.video_preset=fast"], "for libsvtav1 must be 0-13, got 'fast'"),
        (["--writer.video_preset=14"], "for libsvtav1 must be 0-13"),
    ],
)
def test_bad_video_preset_is_one_clear_line_before_anything_is_written(
    missions_dir, tmp_path, capsys, flags, expected
):
    out = tmp_path / "ds"
    assert cli.main(_args(missions_dir, out, *flags)) == 1
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(err) == 1 and expected in err[0], err
    assert not out.exists()
