"""limo-infer end to end on a tiny checkpoint: a folder of images and a bag's image topic give paths (JSON,
CSV) and pictures; goals inline, per image or from CSV; one clear line for a bad checkpoint, an image of
the wrong kind, a missing topic."""

from __future__ import annotations

import csv
import json

import cv2
import numpy as np
import pytest
import torch
from convert_testing import Recording, write_ros1_mission, write_ros2_mission
from limo_policy_helpers import save_tiny_checkpoint

from lerobot_limo.cli import infer
from lerobot_limo.modeling_limo import LimoPolicy

GOALS = [[4.0, 1.0, 0.0], [3.0, -2.0, 0.5]]
FRONT_TOPIC = "/boxi/hdr/front/image_raw/compressed"


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    return save_tiny_checkpoint(tmp_path_factory.mktemp("ckpt") / "pretrained_model")


def _image_folder(folder, count=3, hw=(60, 90)):
    folder.mkdir()
    rng = np.random.default_rng(0)
    for k in range(count):
        cv2.imwrite(str(folder / f"frame_{k}.png"), rng.integers(0, 256, (*hw, 3), dtype=np.uint8))
    return folder


def _run(argv, capsys):
    code = infer.main([str(a) for a in argv])
    return code, capsys.readouterr()


def test_folder_of_images_gives_paths_csv_and_pictures(tmp_path, checkpoint, capsys):
    images = _image_folder(tmp_path / "frames")
    out = tmp_path / "out"
    code, io = _run(
        [
            f"--policy.path={checkpoint}",
            f"--images={images}",
            f"--goals={json.dumps(GOALS)}",
            f"--output_dir={out}",
        ],
        capsys,
    )
    assert code == 0, io.err
    summary = json.loads((out / "paths.json").read_text())
    assert [f["image"] for f in summary["frames"]] == ["frame_0.png", "frame_1.png", "frame_2.png"]
    paths = np.array(summary["frames"][1]["paths"])
    assert paths.shape == (2, 50, 3)

    # The same paths as LimoPolicy on the same image through its processors.
    from lerobot.policies.factory import make_pre_post_processors

    policy = LimoPolicy.from_pretrained(checkpoint).eval()
    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(checkpoint))
    rgb = cv2.cvtColor(cv2.imread(str(images / "frame_1.png")), cv2.COLOR_BGR2RGB)
    observation = {
        "observation.images.front": torch.from_numpy(rgb).permute(2, 0, 1),
        "observation.goal": torch.tensor(GOALS),
    }
    expected = post(policy.select_action(pre(observation)))[0].numpy()
    np.testing.assert_allclose(paths, expected, atol=1e-5)

    with (out / "paths.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == 3 * 2 * 50
    assert float(rows[-1]["x"]) == pytest.approx(summary["frames"][2]["paths"][1][49][0], abs=1e-3)
    pictures = sorted(p.name for p in (out / "pictures").iterdir())
    assert pictures == ["frame_0.png", "frame_1.png", "frame_2.png"]
    picture = cv2.imread(str(out / "pictures" / "frame_0.png"))
    assert picture.shape[0] == 480 and picture.shape[1] == 720 + 480  # camera panel (90:60) + bird's eye

    # A second run refuses to replace the folder without --overwrite, and replaces it with it.
    argv = [f"--policy.path={checkpoint}", f"--images={images}", "--goals=[1,0,0]", f"--output_dir={out}"]
    assert _run(argv, capsys)[0] == 1
    assert _run([*argv, "--overwrite=true"], capsys)[0] == 0
    assert np.array(json.loads((out / "paths.json").read_text())["frames"][0]["paths"]).shape == (1, 50, 3)


@pytest.mark.parametrize("bag_kind", ["ros1", "ros2_mcap"])
def test_bag_image_topic_uses_its_camera_info(tmp_path, checkpoint, capsys, bag_kind, monkeypatch):
    monkeypatch.setenv("LIMO_CPU_BF16", "force")  # --policy.use_amp=true runs bf16 even where emulated
    recording = Recording(duration_s=0.5, with_maps=False, image_hw=(64, 96))
    if bag_kind == "ros1":
        bag = (
            write_ros1_mission(tmp_path / "bags", recording, split_bags=False) / "2024-11-02-17-18-32_all.bag"
        )
    else:
        bag = write_ros2_mission(tmp_path / "bag2", recording, storage="mcap")
    out = tmp_path / "out"
    code, io = _run(
        [
            f"--policy.path={checkpoint}",
            f"--images={bag}",
            f"--topic={FRONT_TOPIC}",
            f"--goals={json.dumps(GOALS)}",
            f"--output_dir={out}",
            "--stride=2",
            "--policy.use_amp=true",
        ],
        capsys,
    )
    assert code == 0, io.err
    summary = json.loads((out / "paths.json").read_text())
    assert summary["use_amp"] and summary["topic"] == FRONT_TOPIC
    assert [f["image"] for f in summary["frames"]] == ["000000", "000002", "000004"]
    assert all(f["timestamp_s"] > 1.7e9 for f in summary["frames"])
    # The bag's CameraInfo (equidistant, fx = 50) drives the projection.
    assert summary["camera"]["model"] == "FisheyeCamera" and summary["camera"]["K"][0] == 50.0
    assert len(list((out / "pictures").iterdir())) == 3


def test_per_image_goals_from_json_and_csv(tmp_path, checkpoint, capsys):
    images = _image_folder(tmp_path / "frames", count=2)
    per_image = tmp_path / "goals.json"
    per_image.write_text(json.dumps({"frame_0.png": GOALS, "frame_1": [2.0, 0.0, 0.0]}))
    out = tmp_path / "out_json"
    code, io = _run(
        [f"--policy.path={checkpoint}", f"--images={images}", f"--goals={per_image}", f"--output_dir={out}"],
        capsys,
    )
    assert code == 0, io.err
    frames = json.loads((out / "paths.json").read_text())["frames"]
    assert [np.array(f["paths"]).shape for f in frames] == [(2, 50, 3), (1, 50, 3)]

    table = tmp_path / "goals.csv"
    table.write_text("image,x,y,yaw\nframe_1.png,4,1,0\nframe_1.png,3,-2,0.5\nframe_1.png,1,1,1\n")
    out = tmp_path / "out_csv"
    code, io = _run(
        [f"--policy.path={checkpoint}", f"--images={images}", f"--goals={table}", f"--output_dir={out}"],
        capsys,
    )
    assert code == 0, io.err
    summary = json.loads((out / "paths.json").read_text())
    assert [f["image"] for f in summary["frames"]] == ["frame_1.png"]
    assert summary["skipped_without_goals"] == ["frame_0.png"]
    assert np.array(summary["frames"][0]["goals"]).tolist() == [[4, 1, 0], [3, -2, 0.5], [1, 1, 1]]


def test_pinhole_camera_from_flags(tmp_path, checkpoint, capsys):
    images = _image_folder(tmp_path / "frames", count=1, hw=(48, 64))
    out = tmp_path / "out"
    code, io = _run(
        [
            f"--policy.path={checkpoint}",
            f"--images={images}",
            "--goals=[3,0,0]",
            f"--output_dir={out}",
            "--camera.model=pinhole",
            "--camera.K=[40,40,32,24]",
            "--camera.rpy_deg=[0,20,0]",
        ],
        capsys,
    )
    assert code == 0, io.err
    camera = json.loads((out / "paths.json").read_text())["camera"]
    assert camera["model"] == "PinholeCamera" and camera["distortion_model"] == "plumb_bob"


def _bad_checkpoints(tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    other = tmp_path / "other"
    other.mkdir()
    (other / "config.json").write_text(json.dumps({"type": "act"}))
    return {
        "empty": (empty, "is not a LiMo checkpoint: no config.json"),
        "other": (other, "is not a LiMo checkpoint (type: act)"),
    }


@pytest.mark.parametrize("kind", ["empty", "other", "broken_weights"])
def test_bad_checkpoint_is_one_line(tmp_path, checkpoint, capsys, kind):
    if kind == "broken_weights":
        broken = tmp_path / "broken"
        broken.mkdir()
        for item in checkpoint.iterdir():
            (broken / item.name).write_bytes(item.read_bytes())
        (broken / "model.safetensors").write_bytes(b"not safetensors")
        path, expected = broken, "could not be loaded as a LiMo checkpoint"
    else:
        path, expected = _bad_checkpoints(tmp_path)[kind]
    images = _image_folder(tmp_path / "frames", count=1)
    code, io = _run(
        [
            f"--policy.path={path}",
            f"--images={images}",
            "--goals=[3,0,0]",
            f"--output_dir={tmp_path / 'out'}",
        ],
        capsys,
    )
    assert code == 1 and expected in io.err and "Traceback" not in io.err
    assert len(io.err.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    ("write", "expected"),
    [
        (lambda p: p.write_text("hello"), "is not a readable image"),
        (lambda p: cv2.imwrite(str(p), np.zeros((20, 30), np.uint8)), "is a single-channel (grey) image"),
        (lambda p: cv2.imwrite(str(p), np.zeros((20, 30), np.uint16)), "is a uint16 image with 1 channel(s)"),
    ],
    ids=["not-an-image", "grey", "depth-16bit"],
)
def test_image_of_the_wrong_kind_is_one_line(tmp_path, checkpoint, capsys, write, expected):
    image = tmp_path / "frame.png"
    write(image)
    out = tmp_path / "out"
    code, io = _run(
        [f"--policy.path={checkpoint}", f"--images={image}", "--goals=[3,0,0]", f"--output_dir={out}"], capsys
    )
    assert code == 1 and expected in io.err and str(image) in io.err and "Traceback" not in io.err
    assert not out.exists() and not [p for p in tmp_path.iterdir() if p.name.startswith(".out")]


def test_missing_topic_lists_the_image_topics(tmp_path, checkpoint, capsys):
    bag = write_ros1_mission(tmp_path / "bags", Recording(duration_s=0.3, with_maps=False), split_bags=False)
    bag = bag / "2024-11-02-17-18-32_all.bag"
    argv = [
        f"--policy.path={checkpoint}",
        f"--images={bag}",
        "--goals=[3,0,0]",
        f"--output_dir={tmp_path / 'out'}",
    ]
    code, io = _run([*argv, "--topic=/camera/missing"], capsys)
    assert code == 1 and "topic /camera/missing is not in" in io.err and FRONT_TOPIC in io.err
    code, io = _run([*argv, "--topic=/boxi/hdr/front/camera_info"], capsys)
    assert code == 1 and "is sensor_msgs/msg/CameraInfo, not an image" in io.err
    assert "Traceback" not in io.err


def test_bad_goals_and_flags_are_one_line(tmp_path, checkpoint, capsys):
    images = _image_folder(tmp_path / "frames", count=1)
    base = [f"--policy.path={checkpoint}", f"--images={images}", f"--output_dir={tmp_path / 'out'}"]
    assert _run([*base, "--goals=[[1,2]]"], capsys)[1].err.count("goals must be [x, y, yaw]") == 1
    assert "give the goals" in _run(base, capsys)[1].err
    assert "--backend='tensorrt'" in _run([*base, "--goals=[1,0,0]", "--backend=tensorrt"], capsys)[1].err


def test_onnx_backend_gives_the_torch_paths(tmp_path, checkpoint, capsys):
    images = _image_folder(tmp_path / "frames", count=2)
    base = [
        f"--policy.path={checkpoint}",
        f"--images={images}",
        f"--goals={json.dumps(GOALS)}",
        "--pictures=false",
    ]
    assert _run([*base, f"--output_dir={tmp_path / 'torch'}"], capsys)[0] == 0
    code, io = _run([*base, f"--output_dir={tmp_path / 'onnx'}", "--backend=onnx"], capsys)
    assert code == 0, io.err
    assert (tmp_path / "onnx" / "model.onnx").is_file()  # exported from the checkpoint on the way
    by_backend = {b: json.loads((tmp_path / b / "paths.json").read_text()) for b in ("torch", "onnx")}
    assert by_backend["onnx"]["backend"] == "onnx"
    for torch_frame, onnx_frame in zip(
        by_backend["torch"]["frames"], by_backend["onnx"]["frames"], strict=True
    ):
        np.testing.assert_allclose(onnx_frame["paths"], torch_frame["paths"], atol=1e-4)
    assert not (tmp_path / "torch" / "pictures").exists()
