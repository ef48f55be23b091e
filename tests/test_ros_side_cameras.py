"""Side cameras in the closed loop (limo_nav and limo-sim-ros render them for side-camera checkpoints)."""

from __future__ import annotations

import numpy as np
import pytest

from lerobot_limo.dataset_schema import image_key
from lerobot_limo.envs.configuration import ConfigFlagError, LimoNavConfig
from lerobot_limo.envs.limo_nav import LimoNavEnv


def test_env_renders_front_left_and_right():
    config = LimoNavConfig(
        difficulty="mixed", world_seed=3, cameras=["front", "left", "right"], image_height=48, image_width=72
    )
    assert [config.features_map[f"pixels/{c}"] for c in config.cameras] == [
        image_key(c) for c in ("front", "left", "right")
    ]
    env = LimoNavEnv(config)
    obs, _ = env.reset(seed=5)
    assert set(obs["pixels"]) == {"front", "left", "right"}
    assert env.observation_space["pixels"].contains(obs["pixels"])
    front, left, right = (obs["pixels"][c].astype(np.int16) for c in ("front", "left", "right"))
    assert front.shape == left.shape == right.shape == (48, 72, 3)
    # Three different views of the same world (the side cameras look 90 degrees left and right).
    assert (
        np.abs(front - left).mean() > 2
        and np.abs(front - right).mean() > 2
        and np.abs(left - right).mean() > 2
    )
    # A left camera turned left by 90 degrees sees what the front camera sees after the robot turns left.
    pose = env.episode.pose.copy()
    env.episode.pose = pose + np.array([0.0, 0.0, np.pi / 2])
    turned = env.camera_images()["front"].astype(np.int16)
    env.episode.pose = pose
    assert np.abs(turned - left).mean() < np.abs(turned - right).mean()


@pytest.mark.parametrize("cameras", [["left"], ["front", "top"], ["front", "front"]])
def test_env_cameras_are_checked(cameras):
    with pytest.raises(ConfigFlagError, match="--env.cameras"):
        LimoNavConfig(cameras=cameras)
