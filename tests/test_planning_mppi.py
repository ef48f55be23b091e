"""Batched MPPI: dynamics, behaviour on hand-made maps, batching/seed invariance, fast vs exact, devices."""

import math

import numpy as np
import pytest
import torch

from lerobot_limo.planning import (
    PlannerConfig,
    plan_paths,
    prepare_maps,
    rollout,
    zero_small_actions,
)
from lerobot_limo.planning.scenes import add_box, add_wall, flat_map

SMALL = {"population_size": 96, "num_iterations": 6}


def test_rollout_integrates_with_pre_step_yaw_as_spec_says():
    g = torch.Generator().manual_seed(0)
    actions = torch.rand(2, 7, 3, generator=g) - 0.3
    start = torch.tensor([[0.5, -1.0, 0.3], [0.0, 0.0, -2.0]])
    dt = 0.1
    for post in (False, True):
        states = rollout(actions, start, dt, post_step_yaw=post)
        for b in range(2):
            x, y, yaw = start[b].tolist()
            for i in range(7):
                vx, vy, wz = actions[b, i].tolist()
                new_yaw = yaw + wz * dt
                rot = new_yaw if post else yaw
                x += (math.cos(rot) * vx - math.sin(rot) * vy) * dt
                y += (math.sin(rot) * vx + math.cos(rot) * vy) * dt
                yaw = new_yaw
                assert states[b, i].tolist() == pytest.approx([x, y, yaw], abs=1e-5)


def test_small_commands_are_zeroed():
    a = torch.tensor([[0.1, 0.1, 0.1], [0.19, 0.05, -0.3], [0.0, 0.25, 0.19], [-0.2, 0.0, 0.2]])
    z = zero_small_actions(a, 0.2, 0.2)
    # planar speed sqrt(0.02) < 0.2 -> zeroed; 0.196 < 0.2 -> zeroed; 0.25 kept; |wz| 0.19 zeroed; 0.2 kept
    expected = torch.tensor([[0.0, 0.0, 0.0], [0.0, 0.0, -0.3], [0.0, 0.25, 0.0], [-0.2, 0.0, 0.2]])
    assert torch.equal(z, expected)


def _scenes():
    free = flat_map()
    doorway = add_wall(flat_map(), 1.2, thickness=0.2, height=1.0, doors=[(0.4, 1.8)])
    blocked_goal = add_box(flat_map(), (2.0, 3.0), (-0.5, 0.5), 1.0)
    sealed = flat_map()  # a closed room around the goal (a wall across the map would leave the unknown
    for x, y in (
        ((2.0, 2.2), (-1.0, 1.0)),
        ((3.8, 4.0), (-1.0, 1.0)),
        ((2.0, 4.0), (-1.0, -0.8)),
        ((2.0, 4.0), (0.8, 1.0)),
    ):
        add_box(sealed, x, y, 1.0)  # border cells open, as in the reference)
    return torch.from_numpy(np.stack([free, doorway, blocked_goal, sealed]))


def test_planner_behaviour_on_hand_made_maps_with_default_parameters():
    cfg = PlannerConfig()  # released defaults: 512 samples, 15 iterations, horizon 50
    maps = prepare_maps(_scenes(), cfg)
    goals = torch.tensor([[2.5, 0.0, 0.0], [2.5, 1.1, 0.0], [2.5, 0.0, 0.0], [3.0, 0.0, 0.0]])
    result = plan_paths(maps, goals, cfg, seed=0)
    assert result.paths.shape == (4, 50, 3) and result.actions.shape == (4, 50, 3)
    assert not result.collided_mask.any()
    lo, hi = torch.tensor(cfg.lower_bound), torch.tensor(cfg.upper_bound)
    assert ((result.actions >= lo - 1e-6) & (result.actions <= hi + 1e-6)).all()

    # Free goal straight ahead: reached, close to the straight line.
    assert result.reached_mask[0] and result.final_distance[0] < 0.3
    assert result.paths[0, :, 1].abs().max() < 0.5

    # Doorway: the path crosses the wall line inside the door (y in [0.4, 1.8]) and reaches the goal.
    path = result.paths[1]
    crossing = torch.nonzero((path[:-1, 0] < 1.3) & (path[1:, 0] >= 1.3))
    assert len(crossing) >= 1
    y_cross = float(path[int(crossing[0]), 1])
    assert 0.4 + 0.2 < y_cross < 1.8 - 0.2
    assert result.reached_mask[1]

    # Goal inside a box (so not reachable either): the path stops in front of it, never inside an obstacle.
    obstacle = maps.obstacle[2]
    ij = torch.floor((result.paths[2, :, :2] + 4.0) / 0.04).long()
    assert not obstacle[ij[:, 0], ij[:, 1]].any()
    assert result.final_distance[2] < result.start_distance[2]

    # Closed room: goal unreachable, the planner falls back to Euclidean distance and returns a safe path
    # that stops short of the room's wall.
    assert not result.robot_reachable[3] and result.robot_reachable[:2].all()
    assert not result.reached_mask[3] and result.paths[3, :, 0].max() < 2.0
    assert result.final_distance[3] <= result.start_distance[3]


def test_batched_equals_one_at_a_time_for_the_same_seed():
    cfg = PlannerConfig(**SMALL, batch_size=3)
    elevation = _scenes()[:2]
    maps = prepare_maps(elevation, cfg, with_footprint=True)
    single_maps = [prepare_maps(elevation[k : k + 1], cfg, with_footprint=True) for k in range(2)]
    goals = torch.tensor(
        [[2.0, 0.5, 0.3], [2.5, 1.0, 0.0], [1.0, -1.0, -1.0], [3.0, 2.0, 0.5], [4.5, 0.0, 0.0]]
    )
    map_index = torch.tensor([0, 1, 0, 1, 1])
    seeds = [11, 12, 13, 14, 15]
    batched = plan_paths(maps, goals, cfg, seed=seeds, map_index=map_index)
    for i in range(5):
        single = plan_paths(single_maps[int(map_index[i])], goals[i : i + 1], cfg, seed=seeds[i])
        assert torch.allclose(single.paths[0], batched.paths[i], atol=1e-5)
        assert torch.allclose(single.cost[0], batched.cost[i], rtol=1e-5)
        assert single.reached_mask[0] == batched.reached_mask[i]
    # From raw elevation (footprint tables built per chunk of whole maps), an int seed meaning seed + index.
    again = plan_paths(elevation, goals, cfg, seed=11, map_index=map_index)
    assert torch.allclose(again.paths, batched.paths, atol=1e-5)
    other = plan_paths(maps, goals, cfg, seed=99, map_index=map_index)
    assert not torch.allclose(other.paths, batched.paths, atol=1e-3)


def test_exact_mode_agrees_with_fast_mode():
    elevation = _scenes()[2:3]  # the box ahead: footprint costs matter near it
    goals = torch.tensor([[1.5, 1.0, 0.5]])
    fast = plan_paths(elevation, goals, PlannerConfig(**SMALL), seed=3)
    exact = plan_paths(elevation, goals, PlannerConfig(**SMALL, mode="exact"), seed=3)
    assert fast.reached_mask.all() and exact.reached_mask.all()
    assert not exact.collided_mask.any()
    assert abs(float(fast.cost[0] - exact.cost[0])) / float(exact.cost[0].abs()) < 0.1


def test_bad_inputs_raise_clear_errors():
    cfg = PlannerConfig(**SMALL)
    elevation = _scenes()[:2]
    with pytest.raises(ValueError, match="map_index"):
        plan_paths(elevation, torch.zeros(3, 3), cfg)
    with pytest.raises(ValueError, match=r"goals must be \(B, 3\)"):
        plan_paths(elevation, torch.zeros(2, 2), cfg)
    with pytest.raises(ValueError, match="seeds"):
        plan_paths(elevation, torch.zeros(2, 3), cfg, seed=[1])
    with pytest.raises(ValueError, match="mode"):
        PlannerConfig(mode="slow")


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cuda_matches_shapes_and_reaches_free_goal():
    cfg = PlannerConfig(**SMALL)
    goals = torch.tensor([[2.5, 0.0, 0.0]], device="cuda")
    result = plan_paths(_scenes()[:1].cuda(), goals, cfg, seed=0)
    assert result.paths.device.type == "cuda" and result.reached_mask.all()


def test_planner_preset_yaml_holds_the_defaults():
    from pathlib import Path

    import yaml

    preset = yaml.safe_load((Path(__file__).resolve().parents[1] / "configs" / "planner.yaml").read_text())
    assert PlannerConfig(**preset) == PlannerConfig()
