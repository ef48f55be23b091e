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
