"""benchmarks/obstacle_probe.py: the encoder + obstacle-map head probe on a tiny LiMo dataset with maps."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from benchmark_testing import benchmark_module
from limo_policy_helpers import write_box_dataset


@pytest.fixture(scope="module")
def probe():
    with benchmark_module("obstacle_probe") as module:
        yield module


@pytest.fixture(scope="module")
def dataset_root(tmp_path_factory):
    """Three episodes of four frames; odd frames have a box 2 m ahead in their map and an orange image."""
    return write_box_dataset(tmp_path_factory.mktemp("probe") / "dataset", "local/probe")


def test_probe_trains_both_encoders_and_reports_against_the_image_free_prior(probe, dataset_root, tmp_path):
    out = tmp_path / "out"
    report = probe.main(
        ["--repo_id=local/probe", f"--root={dataset_root}", "--steps=4", "--eval_every=2",
         f"--output_dir={out}", "--no-progress"]
    )  # fmt: skip
    assert report["frames"] == {"train": 8, "test": 4, "train_episodes": [0, 1], "test_episodes": [2]}
    assert report["grid"] == {"rows": 10, "cols": 20, "cell_m": 0.4, "block": 10}
    assert set(report["curves"]) == {"limo", "cnn"}
    for curve in report["curves"].values():
        assert [row["step"] for row in curve] == [0, 2, 4]
        assert all(np.isfinite(row["bce"]) and 0 <= row["iou"] <= 1 for row in curve)
    # Half the training frames have the box, so the prior marks its cells and nothing else: it is right on
    # the boxed held-out frames and wrong on the others.
    assert report["prior"]["iou"] == pytest.approx(0.5, abs=0.15)
    assert json.loads((out / "report.json").read_text())["prior"] == report["prior"]
    assert (out / "probe.png").stat().st_size > 10_000


def test_scores_and_the_prior(probe):
    target = torch.zeros(2, 10, 20)
    target[:, 4:6, 9:11] = 1
    perfect = probe.scores(target * 20 - 10, target, near_rows=5)
    assert perfect["iou"] == 1.0 and perfect["iou_near"] == 1.0
    assert probe.scores(-10 * torch.ones_like(target), target, 5)["iou"] == 0.0
    logits = probe.prior_logits(target, 3)
    assert logits.shape == (3, 10, 20)
    assert (logits[:, 4:6, 9:11] > 0).all() and (logits[:, :4] < 0).all()


def test_bad_episodes_and_cells_are_refused(probe, dataset_root, tmp_path):
    base = ["--repo_id=local/probe", f"--root={dataset_root}", "--steps=1", f"--output_dir={tmp_path}"]
    with pytest.raises(SystemExit, match=r"--test_episodes: episodes \[7\] are not in the dataset"):
        probe.main([*base, "--test_episodes", "7"])
    with pytest.raises(SystemExit, match="must be disjoint"):
        probe.main([*base, "--test_episodes", "1", "--train_episodes", "1"])
    with pytest.raises(SystemExit, match="--cell_m: obstacle_map_cell_m=0.3"):
        probe.main([*base, "--cell_m=0.3"])


def test_probe_takes_the_side_cameras_a_resolution_and_a_backbone_size(probe, tmp_path):
    root = write_box_dataset(
        tmp_path / "ds", "local/probe3", episodes=2, frames=2, cameras=("front", "left", "right")
    )
    out = tmp_path / "out"
    report = probe.main(
        ["--repo_id=local/probe3", f"--root={root}", "--steps=2", "--eval_every=1", f"--output_dir={out}",
         "--no-progress", "--cameras", "front", "left", "right", "--image_size", "56", "84",
         "--backbone_hidden_size=48", "--backbone_num_layers=2"]
    )  # fmt: skip
    assert report["network"] == {
        "cameras": ["front", "left", "right"], "image_size": [56, 84], "backbone_hidden_size": 48,
        "backbone_num_layers": 2, "backbone_num_heads": 4,
    }  # fmt: skip
    for curve in report["curves"].values():
        assert [row["step"] for row in curve] == [0, 1, 2] and all(np.isfinite(r["bce"]) for r in curve)
    # Several runs in one picture, named by their options; runs that held out other frames are refused.
    curves = probe.main(["--compare", str(out / "report.json"), f"--output_dir={tmp_path / 'cmp'}"])
    assert set(curves) == {
        "limo, front+left+right, 56x84, width 48 depth 2",
        "cnn, front+left+right, 56x84, width 48 depth 2",
    }
    assert (tmp_path / "cmp" / "compare.png").stat().st_size > 10_000
    other = json.loads((out / "report.json").read_text())
    other["frames"]["test_episodes"] = [0]
    (tmp_path / "other.json").write_text(json.dumps(other))
    with pytest.raises(SystemExit, match="held out different frames"):
        probe.main(["--compare", str(out / "report.json"), str(tmp_path / "other.json")])


def test_three_views_give_three_times_the_tokens(probe):
    args = probe.parse_args(["--root=x", "--cameras", "front", "left", "right", "--image_size", "28", "42"])
    config = probe.network_config(args)
    images = torch.rand(2, 3, 3, 28, 42)
    for name in ("limo", "cnn"):
        encoder, head = probe.make_probe(name, config)
        tokens = encoder(images)
        one_view = encoder(images[:, :1])
        assert tokens.shape[:2] == (2, 3 * one_view.shape[1])
        assert head(tokens).shape == (2, *config.obstacle_map_grid[:2])


def test_bad_network_options_are_refused(probe, dataset_root, tmp_path):
    base = ["--repo_id=local/probe", f"--root={dataset_root}", "--steps=1", f"--output_dir={tmp_path}"]
    with pytest.raises(SystemExit, match=r"--cameras: .* has no images of \['left', 'right'\]"):
        probe.main([*base, "--cameras", "front", "left", "right"])
    with pytest.raises(SystemExit, match="network options: image_size=.*multiples"):
        probe.main([*base, "--image_size", "50", "84"])
    with pytest.raises(SystemExit, match="network options: cameras="):
        probe.main([*base, "--cameras", "left"])


def test_probe_dataset_has_the_side_cameras_and_the_probe_reads_them(tmp_path):
    with benchmark_module("obstacle_probe_dataset") as builder:
        with pytest.raises(SystemExit, match="duration_s must be at least 5 s"):
            builder.main([f"--output_dir={tmp_path / 'short'}", "--missions=2", "--duration_s=2"])
        root = builder.main(
            [f"--output_dir={tmp_path / 'probe'}", "--missions=2", "--duration_s=5", "--camera_rate_hz=2",
             "--image_height=28", "--image_width=42", "--cameras", "front", "right"]
        )  # fmt: skip
        with pytest.raises(SystemExit, match="exists; pick a new --output_dir"):
            builder.main([f"--output_dir={tmp_path / 'probe'}", "--missions=2"])
    info = json.loads((root / "meta/info.json").read_text())
    for cam in ("front", "right"):
        assert info["features"][f"observation.images.{cam}"]["shape"][:2] == [28, 42]
    assert "observation.images.left" not in info["features"]
    meta = json.loads((root / "meta/limo.json").read_text())
    held_out = [e["episode_index"] for e in meta["episodes"] if e["split"] == "test"]
    assert len(held_out) == 1 and len(meta["episodes"]) == 2  # the last mission is the test split
    with benchmark_module("obstacle_probe") as probe:
        report = probe.main(
            ["--repo_id=local/limo_obstacle_probe", f"--root={root}", "--steps=1", "--no-progress",
             f"--output_dir={tmp_path / 'out'}", "--image_size", "28", "42", "--encoders", "limo"]
        )  # fmt: skip
        with pytest.raises(SystemExit, match=r"--cameras: .* has no images of \['left'\]"):
            probe.main([f"--root={root}", "--steps=1", "--cameras", "front", "left", "right"])
        # The loader decodes each episode's video of the chosen camera only, in one pass: the same frames
        # (pixel for pixel), maps and episodes as LeRobotDataset's own reading frame by frame.
        images, targets, episodes = probe.load_frames(
            "local/limo_obstacle_probe", root, 10, (28, 42), False, ("right",)
        )
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_limo.obstacle_loss import ObstacleMapTarget

    dataset = LeRobotDataset("local/limo_obstacle_probe", root=root)
    assert images.shape == (len(dataset), 1, 3, 28, 42) and images.dtype == torch.uint8
    for i in (0, len(dataset) // 2, len(dataset) - 1):
        frame = dataset[i]
        expected = (frame["observation.images.right"] * 255).round().to(torch.uint8)
        assert torch.equal(images[i, 0], expected)
        assert torch.equal(targets[i], ObstacleMapTarget(10)(frame["observation.elevation"][None])[0])
        assert episodes[i] == frame["episode_index"]
    assert report["frames"]["test_episodes"] == held_out and report["frames"]["train"] > 0  # by default
