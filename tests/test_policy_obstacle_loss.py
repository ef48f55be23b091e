"""LimoConfig.obstacle_loss_weight: the clearance penalty of lerobot_limo/obstacle_loss.py and its place in
LimoPolicy.forward (a term on top of the paper's L2, 0 by default)."""

from __future__ import annotations

import pytest
import torch
from limo_policy_helpers import fit_on_batch, random_batch, tiny_config

from lerobot_limo.modeling_limo import LimoPolicy
from lerobot_limo.obstacle_loss import BlockedStraightLine, ClearancePenalty

RES, HALF = 0.04, 4.0  # the planner's map: 200 cells of 4 cm, robot at the centre


def _cell(metres: float) -> int:
    return int((metres + HALF) / RES)


def box_map(batch: int = 1) -> torch.Tensor:
    """A flat map with a 0.6 m high, 0.4 m wide box centred at x = 2 m, y = 0."""
    elevation = torch.zeros(batch, 200, 200)
    elevation[:, _cell(1.8) : _cell(2.2), _cell(-0.2) : _cell(0.2)] = 0.6
    return elevation


@pytest.fixture(scope="module")
def penalty():
    return ClearancePenalty(margin_m=0.5)


def test_penalty_is_zero_on_free_ground_and_grows_towards_the_box(penalty):
    grids = penalty.penalty_grids(torch.cat([torch.zeros(1, 200, 200), box_map()]))
    assert grids[0].abs().max() == 0
    centre = _cell(0.0)
    along_x = grids[1, [_cell(0.0), _cell(1.0), _cell(1.4), _cell(1.7)], centre]
    assert along_x[0] == 0 and along_x[1] == 0  # more than the margin away
    assert 0 < along_x[2] < along_x[3]  # inside the margin, worse closer


def test_gradient_pushes_a_waypoint_away_from_the_box(penalty):
    elevation = box_map()
    paths = torch.zeros(1, 2, 50, 3)
    paths[0, 0, :, 0] = 1.6  # 0.2 m in front of the box
    paths[0, 1, :, 0] = -2.0  # behind the robot, nothing there
    paths.requires_grad_(True)
    per_slot = penalty(paths, elevation)
    assert per_slot.shape == (1, 2)
    assert per_slot[0, 0] > 0 and per_slot[0, 1] == 0
    per_slot.sum().backward()
    assert (paths.grad[0, 0, :, 0] > 0).all()  # descending moves the waypoints back, off the box
    assert paths.grad[0, 1].abs().max() == 0


def test_grids_are_cached_per_frame_index_and_bounded():
    penalty = ClearancePenalty(margin_m=0.5, max_cached_frames=2)
    paths = torch.zeros(2, 1, 50, 3)
    paths[..., 0] = 1.6
    first = penalty(paths, box_map(2), torch.tensor([5, 6]))
    # The cached grids are used for known indices: a different map under the same index changes nothing.
    again = penalty(paths, torch.zeros(2, 200, 200), torch.tensor([5, 6]))
    torch.testing.assert_close(first, again, atol=2e-3, rtol=0)
    penalty(paths, torch.zeros(2, 200, 200), torch.tensor([7, 8]))
    assert sorted(penalty._cache) == [7, 8]


def test_policy_adds_the_term_and_logs_it_only_when_asked():
    batch = random_batch(tiny_config(), 2, 4)
    batch["observation.elevation"] = box_map(2)
    torch.manual_seed(0)
    plain = LimoPolicy(tiny_config())
    torch.manual_seed(0)
    with_term = LimoPolicy(tiny_config(obstacle_loss_weight=2.0))
    plain.eval(), with_term.eval()
    loss_plain, logs_plain = plain.forward(batch)
    loss, logs = with_term.forward(batch)
    assert "loss_obstacle" not in logs_plain and logs["loss_obstacle"] >= 0
    assert loss.item() == pytest.approx(loss_plain.item() + 2.0 * logs["loss_obstacle"], rel=1e-5)
    del batch["observation.elevation"]
    with pytest.raises(
        ValueError, match="obstacle_loss_weight=2.0 needs the elevation maps 'observation.elevation'"
    ):
        with_term.forward(batch)


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"obstacle_loss_weight": -1.0}, "obstacle_loss_weight"),
        ({"obstacle_margin_m": 0.0}, "obstacle_margin_m"),
    ],
)
def test_bad_obstacle_settings_are_refused(overrides, message):
    with pytest.raises(ValueError, match=message):
        tiny_config(**overrides)


def _train_through_the_box(obstacle_loss_weight: float, steps: int = 20) -> float:
    """A tiny network trained for a few steps on labels that run straight through the box; returns the
    clearance penalty of its paths afterwards."""
    torch.manual_seed(0)
    config = tiny_config(
        num_slots=1, obstacle_loss_weight=obstacle_loss_weight, path_velocity_loss_weight=0.0
    )
    policy = LimoPolicy(config)
    batch = random_batch(config, 4, 1)
    batch["observation.elevation"] = box_map(4)
    batch["observation.goal"] = torch.tensor([3.0, 0.0, 0.0]).expand(4, 1, 3).clone()
    batch["observation.goal_source"] = torch.zeros(4, 1, dtype=torch.long)
    line = torch.linspace(0.06, 3.0, 50)
    batch["action"] = torch.stack([line, torch.zeros(50), torch.zeros(50)], -1).expand(4, 1, 50, 3).clone()
    fit_on_batch(policy, batch, steps)
    with torch.no_grad():
        paths = policy.model(batch["observation.images.front"][:, None], batch["observation.goal"])
        return ClearancePenalty(0.5)(paths, batch["observation.elevation"]).mean().item()


def test_training_with_the_term_keeps_paths_off_the_box():
    """Labels through a box: the plain L2 learns to drive through it, the obstacle term keeps the paths
    out of most of its margin."""
    without, with_term = _train_through_the_box(0.0), _train_through_the_box(5.0)
    assert without > 0.05, without
    assert with_term < 0.5 * without, (without, with_term)


def test_blocked_straight_lines_are_the_goals_behind_the_box_for_the_robots_footprint():
    blocked = BlockedStraightLine(num_waypoints=50)
    goals = torch.tensor(
        [
            [4.0, 0.0, 0.0],  # straight through the box
            [4.0, 0.5, 0.0],  # the line passes 0.25 m beside the box: the 0.52 m wide robot touches it
            [4.0, 2.0, 0.0],  # 1 m beside it at x = 2 m
            [0.0, 3.0, 0.0],  # to the left, nowhere near it
            [1.0, 0.0, 0.0],  # stops 0.8 m short of it (the robot's front half reaches 1.55 m)
        ]
    )[None]
    assert blocked(goals, box_map()).tolist() == [[True, True, False, False, False]]
    assert not blocked(goals, torch.zeros(1, 200, 200)).any()
    nan = torch.full((1, 200, 200), float("nan"))  # unknown cells are never obstacles
    assert not blocked(goals, nan).any()


def test_blocked_line_criterion_weighs_the_slots_where_going_straight_collides():
    torch.manual_seed(0)
    config = tiny_config(
        num_slots=2,
        dropout=0.0,
        path_velocity_loss_weight=0.0,
        detour_loss_weight=3.0,
        detour_criterion="blocked_line",
    )
    policy = LimoPolicy(config)
    batch = random_batch(config, batch_size=2, num_slots=2)
    batch["observation.goal_source"] = torch.tensor([[0, 1], [0, 1]])
    batch["observation.goal"] = torch.tensor([[[4.0, 0, 0], [0.0, 3.0, 0]], [[4.0, 0, 0], [0.0, 3.0, 0]]])
    batch["observation.elevation"] = torch.stack([box_map()[0], torch.zeros(200, 200)])
    with torch.no_grad():
        paths = policy.model(batch["observation.images.front"][:, None], batch["observation.goal"])
    per_slot = (paths - batch["action"]).square().mean(dim=(-1, -2))
    weighted, logs = policy(batch)
    weights = torch.tensor([[4.0, 1.0], [1.0, 1.0]])  # only frame 0 has the box, on its first goal's line
    torch.testing.assert_close(weighted, (weights * per_slot).sum() / weights.sum())
    assert logs["detour_slot_share"] == pytest.approx(0.25)
    del batch["observation.elevation"]
    with pytest.raises(ValueError, match="detour_loss_weight=3.0 needs the elevation maps"):
        policy(batch)
    with pytest.raises(ValueError, match="detour_criterion must be one of"):
        tiny_config(detour_criterion="blocked")
