"""benchmarks/closed_loop.py --picture: the straight line and a LiMo checkpoint on one world, side by side."""

from __future__ import annotations

import cv2
import pytest
from benchmark_testing import benchmark_module


@pytest.fixture(scope="module")
def closed_loop():
    with benchmark_module("closed_loop") as module:
        yield module


def test_picture_shows_both_methods_on_one_world(closed_loop, tmp_path):
    from limo_policy_helpers import save_tiny_checkpoint

    from lerobot_limo.envs import LimoNavConfig

    checkpoint = save_tiny_checkpoint(tmp_path / "ckpt", num_slots=1)
    config = LimoNavConfig(image_height=32, image_width=48, world_size_m=16, episode_time_s=1.0)
    out = tmp_path / "picture.png"
    outcomes = closed_loop.save_comparison(str(out), str(checkpoint), 1000, config, "tiny LiMo", scale=2)
    assert list(outcomes) == ["straight line (<= 5 m)", "tiny LiMo"]
    assert all(o in ("success", "collision", "timeout") for o in outcomes.values()), outcomes
    image = cv2.imread(str(out))
    assert image is not None
    # Two panels (camera + bird's-eye, each 32 px tall, twice enlarged) with a title bar and a gap.
    assert image.shape[0] == 28 + 2 * 32
    assert image.shape[1] == 2 * (2 * (48 + 32)) + 8


def _seed_folder(tmp_path, line, limo):
    import json

    folder = tmp_path / "seed_0"
    (folder / "closed_loop").mkdir(parents=True)
    methods = {"straight_line": {"outcomes": line}, "limo_d_aug": {"outcomes": limo}}
    record = {"result": {"start_seed": 100000, "methods": methods}}
    (folder / "closed_loop" / "stage.json").write_text(json.dumps(record))
    for k in (0, 10):
        (folder / f"train_k{k}").mkdir()
        marker = {"settings": {"k": k}, "result": {"checkpoint": f"ckpt_k{k}"}}
        (folder / f"train_k{k}" / "stage.json").write_text(json.dumps(marker))
    return folder


def test_picture_from_picks_the_first_world_the_line_hits_and_d_aug_drives(closed_loop, tmp_path):
    import pytest

    line = ["success", "collision", "collision", "collision"]
    limo = ["success", "collision", "timeout", "success"]
    folder = _seed_folder(tmp_path, line, limo)
    assert closed_loop.pick_world(folder) == ("ckpt_k10", 100003, 3)
    none = _seed_folder(tmp_path / "none", ["collision"], ["collision"])
    with pytest.raises(ValueError, match="no closed-loop episode"):
        closed_loop.pick_world(none)
