"""D_GEO goal sampling, frame validity rules, and the navigation metrics."""

import math

import numpy as np
import pytest
import torch

from lerobot_limo import metrics
from lerobot_limo.planning import (
    SKIP_TOO_UNKNOWN,
    SKIP_UNKNOWN_NEAR_ROBOT,
    GoalSamplingConfig,
    check_frame,
    check_frames,
    sample_goals,
)


def test_goal_distribution_matches_spec_and_is_seeded():
    goals = sample_goals(torch.Generator().manual_seed(0), 20000)
    assert goals.shape == (20000, 3)
    assert goals[:, 0].mean() == pytest.approx(5.0, abs=0.06)
    assert goals[:, 1].mean() == pytest.approx(0.0, abs=0.05)
    assert goals[:, 0].std() == pytest.approx(2.5, rel=0.03)
    assert goals[:, 1].std() == pytest.approx(2.0, rel=0.03)
    assert goals[:, 2].std() == pytest.approx(math.pi / 4, rel=0.05)  # wrapping barely matters at pi/4
    assert goals[:, 2].abs().max() <= math.pi
    assert torch.equal(sample_goals(7, 10), sample_goals(7, 10))
    assert sample_goals(np.random.default_rng(0), 10, num_frames=4).shape == (4, 10, 3)
    folded = sample_goals(1, 5000, config=GoalSamplingConfig(fold_forward=True))
    assert (folded[:, 0] >= 0).all()
    with pytest.raises(TypeError, match="rng"):
        sample_goals("seed", 3)


def test_frame_validity_rules_and_reasons():
    ok = np.zeros((200, 200), np.float32)
    mostly_unknown = ok.copy()
    mostly_unknown[:, :160] = np.nan  # 80 % unknown
    hole_near_robot = ok.copy()
    hole_near_robot[105, 103] = np.nan  # 5.8 cells from the centre
    hole_far = ok.copy()
    hole_far[100, 111:] = np.nan  # 11 cells away: allowed
    reasons = check_frames(np.stack([ok, mostly_unknown, hole_near_robot, hole_far]))
    assert reasons == [None, SKIP_TOO_UNKNOWN, SKIP_UNKNOWN_NEAR_ROBOT, None]
    assert check_frame(torch.from_numpy(hole_near_robot)) == SKIP_UNKNOWN_NEAR_ROBOT
    paper_only = GoalSamplingConfig(min_unknown_distance_cells=0)
    assert check_frame(hole_near_robot, paper_only) is None
    with pytest.raises(ValueError, match="check_frames"):
        check_frame(np.zeros((2, 200, 200)))


def test_metrics_success_collision_spl():
    res = 0.04
    obstacle = torch.zeros(3, 200, 200, dtype=torch.bool)
    obstacle[1, 125:130, :] = True  # a wall at x = 1.0 .. 1.2 m in problem 1
    t = torch.linspace(0.1, 2.0, 20)
    straight = torch.stack([t, torch.zeros_like(t), torch.zeros_like(t)], dim=-1)
    paths = torch.stack([straight, straight, straight * 0.5])
    collided = metrics.collision_mask(paths, obstacle, res)
    assert collided.tolist() == [False, True, False]
    goal = torch.tensor([[2.0, 0.0], [2.0, 0.0], [2.0, 0.0]])
    field = torch.zeros(3, 200, 200) + 10.0  # geodesic larger than Euclidean everywhere but at the goal
    final = metrics.geodesic_distance_to_goal(field, paths[:, -1, :2], goal, res)
    assert final.tolist() == pytest.approx([10.0, 10.0, 10.0])
    field = torch.zeros(3, 200, 200)
    final = metrics.geodesic_distance_to_goal(field, paths[:, -1, :2], goal, res)
    assert final.tolist() == pytest.approx([0.0, 0.0, 1.0])
    success = metrics.success_mask(final, collided, 1.0)
    assert success.tolist() == [True, False, True]
    length = metrics.path_length(paths)
    assert length.tolist() == pytest.approx([1.9, 1.9, 0.95], abs=1e-5)
    assert metrics.path_length(paths, start=torch.zeros(3, 3)).tolist() == pytest.approx(
        [2.0, 2.0, 1.0], abs=1e-5
    )
    shortest = torch.tensor([2.0, 2.0, 2.0])
    terms = metrics.spl_terms(success, shortest, length)
    assert terms.tolist() == pytest.approx([1.0, 0.0, 1.0])  # l / max(p, l) with p < l is 1
    summary = metrics.summarize(success, collided, shortest, length)
    assert summary["success_pct"] == pytest.approx(200 / 3)
    assert summary["collision_pct"] == pytest.approx(100 / 3)
    assert summary["spl_pct"] == pytest.approx(200 / 3)
