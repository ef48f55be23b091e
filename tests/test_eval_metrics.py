"""Hand-computed cases of the evaluation metrics (paper IV-C): SPL, rotated-footprint collisions, geodesic
distance around a wall, the straight-line baseline."""

from __future__ import annotations

import math

import pytest
import torch

from lerobot_limo import metrics
from lerobot_limo.evaluation import straight_line_paths
from lerobot_limo.planning import PlannerConfig, goal_distance_field

RES = 0.04
N = 200
CFG = PlannerConfig()
FOOTPRINT = metrics.footprint_points(CFG.footprint_x, CFG.footprint_y, RES)


def _cells(lo_m: float, hi_m: float) -> slice:
    """Cells whose centres lie in [lo, hi) m on a robot-centric axis."""
    return slice(round((lo_m + 4.0) / RES), round((hi_m + 4.0) / RES))


def _score(paths: torch.Tensor, goal_xy: torch.Tensor, obstacle: torch.Tensor) -> metrics.PathScores:
    b = paths.shape[0]
    field = goal_distance_field(obstacle, goal_xy, torch.zeros(b, 2), CFG).field
    return metrics.score_paths(paths, goal_xy, field, obstacle, RES, FOOTPRINT, radius_m=1.0)


def _polyline(points: list[tuple[float, float]], per_segment: int) -> torch.Tensor:
    """Waypoints [x, y, 0] along a polyline, ``per_segment`` evenly spaced ones per segment (the corners
    included, the first point excluded)."""
    pts = torch.tensor(points, dtype=torch.float32)
    t = torch.arange(1, per_segment + 1, dtype=torch.float32)[:, None] / per_segment
    xy = torch.cat([a + t * (b - a) for a, b in zip(pts[:-1], pts[1:], strict=True)])
    return torch.cat([xy, torch.zeros(len(xy), 1)], dim=-1)


def test_footprint_points_cover_the_rectangle_on_the_grid():
    assert FOOTPRINT.shape == (27 * 13, 2)  # x: -0.52..0.52, y: -0.24..0.24 at 4 cm
    assert float(FOOTPRINT[:, 0].abs().max()) == pytest.approx(0.52)
    assert float(FOOTPRINT[:, 1].abs().max()) == pytest.approx(0.24)


def test_spl_straight_free_path_is_one_detour_half_failure_and_collision_zero():
    free = torch.zeros(1, N, N, dtype=torch.bool)
    goal = torch.tensor([[3.0, 0.0]])
    straight = straight_line_paths(torch.tensor([[3.0, 0.0, 0.0]]))
    twice = _polyline([(0, 0), (4.5, 0), (3.0, 0)], 25)[None]  # 4.5 m out, 1.5 m back: 6 m for a 3 m goal
    short = straight_line_paths(torch.tensor([[1.5, 0.0, 0.0]]))  # ends 1.5 m before the goal
    s = _score(torch.cat([straight, twice, short]), goal.expand(3, 2), free.expand(3, N, N))
    assert s.shortest.tolist() == pytest.approx([3.0, 3.0, 3.0], abs=1e-5)
    assert s.length.tolist() == pytest.approx([3.0, 6.0, 1.5], abs=1e-4)
    assert s.success.tolist() == [True, True, False]
    assert s.spl.tolist() == pytest.approx([1.0, 0.5, 0.0], abs=1e-4)
    assert not s.collided.any()

    wall = torch.zeros(1, N, N, dtype=torch.bool)
    wall[0, _cells(1.4, 1.6), _cells(-0.1, 0.1)] = True  # a post on the straight line
    hit = _score(straight, goal, wall)
    assert hit.collided.tolist() == [True]
    assert hit.final_distance.tolist() == pytest.approx([0.0], abs=1e-5)  # reaches the goal ...
    assert hit.success.tolist() == [False] and hit.spl.tolist() == [0.0]  # ... but collides: SPL 0


def test_collision_found_only_because_the_footprint_turns_with_the_yaw():
    obstacle = torch.zeros(2, N, N, dtype=torch.bool)
    obstacle[:, _cells(1.0, 1.08), _cells(0.36, 0.44)] = True  # 0.4 m left of a waypoint at (1, 0)
    waypoint = torch.tensor([1.0, 0.0])
    paths = torch.stack(
        [torch.cat([waypoint, torch.tensor([0.0])]), torch.cat([waypoint, torch.tensor([math.pi / 2])])]
    )[:, None]
    # Facing forward the 0.26 m half-width misses it; turned 90 degrees the 0.55 m half-length covers it.
    assert metrics.footprint_collision_mask(paths, obstacle, RES, FOOTPRINT).tolist() == [False, True]
    assert metrics.collision_mask(paths, obstacle, RES).tolist() == [False, False]  # the centre never touches


def test_footprint_points_off_the_map_are_not_collisions():
    obstacle = torch.ones(1, N, N, dtype=torch.bool)
    obstacle[0, :, :] = False
    obstacle[0, -1, :] = True  # the last row of cells (x = 3.96 .. 4 m)
    beyond = torch.tensor([[[5.0, 0.0, 0.0]]])  # footprint x 4.48 .. 5.52: all off the map
    at_edge = torch.tensor([[[4.3, 0.0, 0.0]]])  # footprint reaches back over the last row
    masks = [metrics.footprint_collision_mask(p, obstacle, RES, FOOTPRINT).item() for p in (beyond, at_edge)]
    assert masks == [False, True]


def test_geodesic_distance_goes_around_a_wall():
    wall = torch.zeros(1, N, N, dtype=torch.bool)
    wall[0, _cells(1.5, 1.7), _cells(-2.0, 2.0)] = True  # 4 m wide, 0.2 m thick, between robot and goal
    goal = torch.tensor([[3.0, 0.0]])
    field = goal_distance_field(wall, goal, torch.zeros(1, 2), CFG).field
    d = metrics.geodesic_distance_to_goal(field, torch.zeros(1, 1, 2), goal, RES)[0, 0].item()
    # Taut string around a wall end (corners at x 1.5 and 1.7, y 2.0): 2.50 + 0.2 + 2.39 = 5.09 m; the
    # 8-connected grid distance is at most 8.3 % longer than the Euclidean one.
    taut = math.hypot(1.5, 2.0) + 0.2 + math.hypot(1.3, 2.0)
    assert taut - 0.1 <= d <= taut * 1.083 + 0.1
    free = goal_distance_field(torch.zeros(1, N, N, dtype=torch.bool), goal, torch.zeros(1, 2), CFG).field
    straight = metrics.geodesic_distance_to_goal(free, torch.zeros(1, 1, 2), goal, RES)[0, 0].item()
    assert straight == pytest.approx(3.0, abs=1e-5)


def test_straight_line_reaches_near_goals_and_stops_at_5_m():
    goals = torch.tensor([[3.0, 0.0, 0.0], [0.0, 8.0, 0.0]])
    paths = straight_line_paths(goals)
    assert paths.shape == (2, 50, 3)
    assert torch.allclose(paths[0, -1, :2], torch.tensor([3.0, 0.0]))
    assert torch.allclose(paths[1, -1, :2], torch.tensor([0.0, 5.0]), atol=1e-5)
    assert torch.allclose(paths[1, :, 2], torch.full((50,), math.pi / 2))
    steps = torch.linalg.vector_norm(paths[0, 1:, :2] - paths[0, :-1, :2], dim=-1)
    assert torch.allclose(steps, steps[0].expand_as(steps), atol=1e-5)  # evenly spaced
    assert straight_line_paths(goals[None]).shape == (1, 2, 50, 3)  # goal sets (F, G, 3) too


def test_open_loop_success_takes_the_closest_waypoint():
    free = torch.zeros(1, N, N, dtype=torch.bool)
    overshoot = _polyline([(0, 0), (3.0, 0), (3.0, 2.5)], 25)[None]  # passes the goal, ends 2.5 m beside it
    s = _score(overshoot, torch.tensor([[3.0, 0.0]]), free)
    assert s.success.tolist() == [False] and s.success_closest.tolist() == [True]
