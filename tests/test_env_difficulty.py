"""World difficulty presets: open worlds are free, mixed worlds put obstacles between robot and goal."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from lerobot_limo.envs import LimoNavConfig
from lerobot_limo.envs.limo_nav import LimoNavEnv
from lerobot_limo.evaluation.methods import straight_line_paths
from lerobot_limo.sim.world import WorldConfig, make_world

SMALL = {"image_height": 32, "image_width": 48, "episode_time_s": 15.0}


def straight_line_outcomes(difficulty: str, episodes: int) -> list[str]:
    """Closed-loop outcomes of the straight line, a new held-out world per episode (seeds 1000, ...)."""
    env = LimoNavEnv(LimoNavConfig(**SMALL, difficulty=difficulty))
    outcomes = []
    for seed in range(1000, 1000 + episodes):
        obs, _ = env.reset(seed=seed)
        done = False
        while not done:
            action = straight_line_paths(torch.from_numpy(obs["goal"][None]))[0].numpy().ravel()
            obs, _, terminated, truncated, _ = env.step(action)
            done = terminated or truncated
        outcomes.append(env.episode_record["outcome"])
    return outcomes


def test_presets_and_explicit_knobs():
    open_cfg = WorldConfig(size_m=16.0, difficulty="open")
    assert open_cfg.boxes_per_1600m2 == (0, 0) and open_cfg.interior_walls == (0, 0)
    assert WorldConfig(difficulty="cluttered", boxes_per_1600m2=(1, 2)).boxes_per_1600m2 == (1, 2)
    mixed, cluttered = WorldConfig(size_m=16.0), WorldConfig(size_m=16.0, difficulty="cluttered")
    assert make_world(0, cluttered).obstacle.mean() > make_world(0, mixed).obstacle.mean()
    world = make_world(0, open_cfg)
    inside = world.obstacle[13:-13, 13:-13]  # inside the 0.5 m perimeter wall
    assert not inside.any() and np.ptp(world.height[13:-13, 13:-13]) == 0.0
    with pytest.raises(ValueError, match="difficulty"):
        WorldConfig(difficulty="hard")


def test_open_worlds_have_no_obstacle_in_the_way_and_the_straight_line_always_succeeds():
    assert straight_line_outcomes("open", 6) == ["success"] * 6


def test_mixed_worlds_put_obstacles_between_robot_and_a_good_share_of_goals():
    outcomes = straight_line_outcomes("mixed", 12)
    # A straight line meets an obstacle on a good share of the goals (paper: 23.1 % on D_AUG goals) ...
    assert outcomes.count("collision") >= 2
    # ... but most goals are still in the open.
    assert outcomes.count("success") >= 6
