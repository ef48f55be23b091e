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
    image = cv2.imread(str(out))[..., ::-1]  # RGB
    assert image is not None
    # A legend line per method above the map, in its trail's colour; the straight line's trail on the map
    # (the tiny random LiMo may hardly move in its 6 steps).
    assert image.shape[0] > 2 * 28 and image.shape[1] > 100
    for row, colour in enumerate(closed_loop.TRAIL_COLOURS):
        assert (image[28 * row : 28 * (row + 1)] == colour).all(axis=-1).any(), colour
    assert (image[56:] == closed_loop.TRAIL_COLOURS[0]).all(axis=-1).any()


def test_trails_are_drawn_where_the_records_say(closed_loop):
    import numpy as np

    from lerobot_limo.envs import LimoNavConfig
    from lerobot_limo.envs.limo_nav import LimoNavEnv

    env = LimoNavEnv(LimoNavConfig(image_height=32, image_width=48, world_size_m=16))
    env.reset(seed=1000)
    start = env.episode.start[:2]
    goal = [float(start[0]) + 3.0, float(start[1]), 0.0]
    line = {
        "trail_xy": [start.tolist(), [start[0] + 3.0, start[1]]],
        "goal": goal,
        "outcome": "success",
        "distance_driven_m": 3.0,
    }
    bend = {
        "trail_xy": [start.tolist(), [start[0] + 1.5, start[1] + 1.5]],
        "goal": goal,
        "outcome": "collision",
        "distance_driven_m": 2.1,
    }
    image = closed_loop.draw_trails(env.world, {"line": line, "bend": bend}, scale=2, margin_m=1.0)
    panel = image[2 * 28 :]
    line_px = np.argwhere((panel == closed_loop.TRAIL_COLOURS[0]).all(-1))
    bend_px = np.argwhere((panel == closed_loop.TRAIL_COLOURS[1]).all(-1))
    assert line_px.size and bend_px.size
    # North-up: the line runs east (one row band), the bend goes north-east (up, to smaller rows).
    assert np.ptp(line_px[:, 0]) < 12 and np.ptp(line_px[:, 1]) > 50
    assert bend_px[:, 0].min() < line_px[:, 0].min() - 20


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
