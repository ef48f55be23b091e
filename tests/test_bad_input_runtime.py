"""The bad-input contract of limo-infer and limo-export (README "Bad-input contract"): every input gets its
own output, the camera model is never stretched, goals outside the training distribution are flagged,
``--goals`` reaches its parser as typed, and no existing file is replaced without --overwrite; a checkpoint
of another policy type is refused in one line by every command that loads checkpoints."""

from __future__ import annotations

import csv
import json

import cv2
import numpy as np
import pytest
from limo_policy_helpers import save_tiny_checkpoint

from lerobot_limo.cli import export as export_cli
from lerobot_limo.cli import infer


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    return save_tiny_checkpoint(tmp_path_factory.mktemp("ckpt") / "pretrained_model")


def _write_images(folder, names_and_hw):
    folder.mkdir(exist_ok=True)
    rng = np.random.default_rng(0)
    for name, hw in names_and_hw:
        cv2.imwrite(str(folder / name), rng.integers(0, 256, (*hw, 3), dtype=np.uint8))
    return folder


def _infer(capsys, *argv):
    code = infer.main([str(a) for a in argv])
    io = capsys.readouterr()
    return code, io.out, io.err


def _one_error_line(err: str, prefix: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(prefix) and "Traceback" not in err, err
    return lines[0]


def test_images_sharing_a_stem_get_distinct_outputs(tmp_path, checkpoint, capsys):
    images = _write_images(
        tmp_path / "frames", [("x.jpeg", (60, 90)), ("x.png", (60, 90)), ("y.png", (60, 90))]
    )
    out = tmp_path / "out"
    code, _, err = _infer(
        capsys, f"--policy.path={checkpoint}", f"--images={images}", "--goals=[3,0,0]", f"--output_dir={out}"
    )
    assert code == 0, err
    frames = json.loads((out / "paths.json").read_text())["frames"]
    assert [f["image"] for f in frames] == ["x.jpeg", "x.png", "y.png"]
    assert [f["picture"] for f in frames] == ["pictures/x_jpeg.png", "pictures/x_png.png", "pictures/y.png"]
    assert sorted(p.name for p in (out / "pictures").iterdir()) == ["x_jpeg.png", "x_png.png", "y.png"]


@pytest.mark.parametrize(
    ("hw", "crop"),
    [((100, 100), (16, 0, 67, 100)), ((300, 400), (16, 0, 267, 400)), ((60, 180), (0, 45, 60, 90))],
    ids=["square", "4:3", "wide"],
)
def test_camera_model_is_never_stretched(tmp_path, checkpoint, capsys, caplog, hw, crop):
    images = _write_images(tmp_path / "frames", [("img.png", hw)])
    out = tmp_path / "out"
    code, _, err = _infer(
        capsys, f"--policy.path={checkpoint}", f"--images={images}", "--goals=[3,0,0]", f"--output_dir={out}"
    )
    assert code == 0, err
    assert "note: img.png is" in caplog.text and "centred" in caplog.text
    summary = json.loads((out / "paths.json").read_text())
    assert tuple(summary["frames"][0]["crop"]) == crop
    camera = summary["camera"]
    fx, fy = camera["K"][0], camera["K"][4] if len(camera["K"]) == 9 else camera["K"][1]
    assert fx == pytest.approx(fy, rel=0.01)  # the GrandTour calibration scaled uniformly (fx = fy there)
    assert (camera["height"], camera["width"]) == crop[2:]
    picture = cv2.imread(str(out / "pictures" / "img.png"))
    assert picture.shape[1] / picture.shape[0] > 1.5  # camera panel of the crop (3:2) beside the map


def test_same_aspect_ratio_uses_the_whole_image(tmp_path, checkpoint, capsys, caplog):
    images = _write_images(tmp_path / "frames", [("img.png", (128, 192))])
    out = tmp_path / "out"
    code, _, err = _infer(
        capsys, f"--policy.path={checkpoint}", f"--images={images}", "--goals=[3,0,0]", f"--output_dir={out}"
    )
    assert code == 0 and "note:" not in caplog.text, err
    assert json.loads((out / "paths.json").read_text())["frames"][0]["crop"] is None


def test_goals_beyond_the_horizon_are_flagged(tmp_path, checkpoint, capsys, caplog):
    images = _write_images(tmp_path / "frames", [("img.png", (60, 90))])
    out = tmp_path / "out"
    code, stdout, err = _infer(
        capsys,
        f"--policy.path={checkpoint}",
        f"--images={images}",
        "--goals=[[3,0,0],[500,0,0],[4,-4,0]]",
        f"--output_dir={out}",
    )
    assert code == 0, err
    summary = json.loads((out / "paths.json").read_text())
    assert summary["goal_reach_m"] == pytest.approx(5.1, abs=0.01)
    assert summary["frames"][0]["goals_beyond_reach"] == [1, 2]  # 500 m and 5.66 m
    assert summary["num_goals_beyond_reach"] == 2
    assert "goal(s) [1, 2] lie beyond 5.1 m" in caplog.text
    assert "2 goal(s) beyond 5.1 m" in stdout
    with (out / "paths.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    flagged = {int(r["goal_index"]) for r in rows if r["beyond_reach"] == "1"}
    assert flagged == {1, 2} and len(rows) == 3 * 50


@pytest.mark.parametrize(
    ("goals", "expected"),
    [
        ("[[NaN,0,0]]", "--goals: goals must be finite numbers"),
        ("[[1e400,0,0]]", "--goals: goals must be finite numbers"),
        ("[[4,1,0]", "--goals is not valid JSON"),
        ("[[4,1]]", "goals must be [x, y, yaw]"),
        ('"hello"', "is neither inline JSON"),
        ("{img.png: [true, 0, 0]}", "goals must be numbers"),
    ],
    ids=["nan", "overflow", "unclosed", "two-numbers", "string", "bool"],
)
def test_goal_strings_reach_the_parser_as_typed(tmp_path, checkpoint, capsys, goals, expected):
    images = _write_images(tmp_path / "frames", [("img.png", (60, 90))])
    out = tmp_path / "out"
    code, _, err = _infer(
        capsys, f"--policy.path={checkpoint}", f"--images={images}", f"--goals={goals}", f"--output_dir={out}"
    )
    assert code == 1
    assert expected in _one_error_line(err, "limo-infer: error:")
    assert not out.exists() and not any(p.name.startswith(".out") for p in tmp_path.iterdir())


@pytest.mark.parametrize("goals", ['{"img.png": [[3,0,0]]}', "{img.png: [[3,0,0]]}", "{'img': [3, 0, 0]}"])
def test_inline_per_image_goals(tmp_path, checkpoint, capsys, goals):
    images = _write_images(tmp_path / "frames", [("img.png", (60, 90)), ("other.png", (60, 90))])
    out = tmp_path / "out"
    code, _, err = _infer(
        capsys, f"--policy.path={checkpoint}", f"--images={images}", f"--goals={goals}", f"--output_dir={out}"
    )
    assert code == 0, err
    summary = json.loads((out / "paths.json").read_text())
    assert [f["image"] for f in summary["frames"]] == ["img.png"]
    assert summary["skipped_without_goals"] == ["other.png"]


def test_export_never_replaces_a_file_without_overwrite(tmp_path, checkpoint, capsys):
    output = tmp_path / "model.onnx"
    int8 = tmp_path / "model.int8.onnx"
    int8.write_bytes(b"someone's quantised model")
    argv = [f"--policy.path={checkpoint}", f"--output={output}", "--quantize_int8=true"]
    assert export_cli.main(argv) == 1
    line = _one_error_line(capsys.readouterr().err, "limo-export: error:")
    assert f"{int8} exists; pass --overwrite=true" in line
    assert int8.read_bytes() == b"someone's quantised model" and not output.exists()
    # With --overwrite=true a file limo-export did not write is still refused.
    assert export_cli.main([*argv, "--overwrite=true"]) == 1
    assert "is not an ONNX model written by limo-export" in capsys.readouterr().err
    assert int8.read_bytes() == b"someone's quantised model" and not output.exists()
    # Its own models are replaced; nothing is left beside them.
    int8.unlink()
    assert export_cli.main(argv) == 0
    assert export_cli.main(argv) == 1
    assert "exists; pass --overwrite=true" in capsys.readouterr().err
    assert export_cli.main([*argv, "--overwrite=true"]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model.int8.onnx", "model.onnx"]


@pytest.fixture
def act_checkpoint(tmp_path):
    folder = tmp_path / "act_model"
    folder.mkdir()
    (folder / "config.json").write_text(json.dumps({"type": "act", "chunk_size": 100, "n_action_steps": 100}))
    (folder / "model.safetensors").write_bytes(b"")
    return folder


def test_another_policy_type_is_refused_by_every_loader(tmp_path, act_checkpoint, capsys):
    expected = f"--policy.path={act_checkpoint} is not a LiMo checkpoint (type: act)"
    images = _write_images(tmp_path / "frames", [("img.png", (60, 90))])
    code, _, err = _infer(
        capsys,
        f"--policy.path={act_checkpoint}",
        f"--images={images}",
        "--goals=[3,0,0]",
        f"--output_dir={tmp_path / 'infer'}",
    )
    assert code == 1 and expected in _one_error_line(err, "limo-infer: error:")
    assert export_cli.main([f"--policy.path={act_checkpoint}", f"--output={tmp_path / 'm.onnx'}"]) == 1
    assert expected in _one_error_line(capsys.readouterr().err, "limo-export: error:")
    assert not (tmp_path / "m.onnx").exists() and not (tmp_path / "infer").exists()
    # limo-eval refuses it before opening any dataset: the checkpoint is checked with the methods.
    from lerobot_limo.evaluation.methods import load_policy

    with pytest.raises(ValueError, match=r"is not a LiMo checkpoint \(type: act\)"):
        load_policy(str(act_checkpoint))
    # A lerobot-train checkpoint folder holding it is refused alike.
    train_folder = tmp_path / "checkpoints" / "last"
    train_folder.mkdir(parents=True)
    act_checkpoint.rename(train_folder / "pretrained_model")
    assert export_cli.main([f"--policy.path={train_folder}", f"--output={tmp_path / 'm.onnx'}"]) == 1
    assert "is not a LiMo checkpoint (type: act)" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("main", "argv", "expected"),
    [
        (
            export_cli.main,
            ["--policy.path=x", "--output=[1,2"],
            "limo-export: error: --output=[1,2: the value",
        ),
        (
            infer.main,
            ["--policy.path=x", "--images=y", "--goals=[1,0,0]", "--camera.K=[1,2"],
            "--camera.K=[1,2",
        ),
    ],
    ids=["export", "infer"],
)
def test_malformed_flag_value_is_one_line(capsys, main, argv, expected):
    assert main(argv) == 1
    line = _one_error_line(capsys.readouterr().err, main.__module__.rsplit(".", 1)[-1].join(["limo-", ""]))
    assert expected in line and "not valid YAML" in line
