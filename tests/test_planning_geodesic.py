"""Geodesic distance field: exact 8-connected distances, walls with gaps, goal clipping, fallbacks."""

import math

import numpy as np
import torch
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from lerobot_limo.planning import (
    PlannerConfig,
    clip_goal_cells,
    geodesic_distance_cells,
    goal_distance_field,
)


def _dijkstra_8(free: np.ndarray, source: tuple[int, int]) -> np.ndarray:
    """Exact 8-connected shortest paths (steps 1 and sqrt 2) between free cells, from ``source``."""
    h, w = free.shape
    free = free.copy()
    free[source] = True
    index = np.arange(h * w).reshape(h, w)
    rows, cols, weights = [], [], []
    for di, dj in ((0, 1), (1, 0), (1, 1), (1, -1)):
        a = index[max(0, -di) : h - max(0, di), max(0, -dj) : w - max(0, dj)]
        b = index[max(0, di) : h - max(0, -di), max(0, dj) : w - max(0, -dj)]
        ok = free.reshape(-1)[a.ravel()] & free.reshape(-1)[b.ravel()]
        rows.append(a.ravel()[ok])
        cols.append(b.ravel()[ok])
        weights.append(np.full(ok.sum(), math.hypot(di, dj)))
    graph = coo_matrix(
        (np.concatenate(weights), (np.concatenate(rows), np.concatenate(cols))), shape=(h * w,) * 2
    )
    return dijkstra(graph.tocsr(), directed=False, indices=source[0] * w + source[1]).reshape(h, w)


def test_matches_exact_dijkstra_on_random_maps_batched():
    g = torch.Generator().manual_seed(0)
    b, n = 4, 60
    # Random blobs of obstacles of increasing density, one goal each.
    free = torch.rand(b, n, n, generator=g) > torch.tensor([0.1, 0.2, 0.3, 0.35]).view(b, 1, 1)
    goals = torch.randint(0, n, (b, 2), generator=g)
    dist, sweeps = geodesic_distance_cells(free, goals, max_sweeps=64)
    assert sweeps < 64  # converged
    for i in range(b):
        ref = _dijkstra_8(free[i].numpy(), tuple(goals[i].tolist()))
        got = dist[i].numpy()
        np.testing.assert_array_equal(np.isfinite(got), np.isfinite(ref))
        finite = np.isfinite(ref)
        assert finite.sum() > n * n / 3
        np.testing.assert_allclose(got[finite], ref[finite], rtol=1e-5, atol=1e-3)


def test_routes_through_the_gap_of_a_wall():
    n = 50
    free = torch.ones(1, n, n, dtype=torch.bool)
    free[0, 25, :] = False
    free[0, 25, 40:44] = True  # the gap, far to the side
    goal = torch.tensor([[40, 10]])
    dist, _ = geodesic_distance_cells(free, goal)
    # Behind the wall at (10, 10): straight line is 30 cells, the way round goes through the gap.
    via_gap = _dijkstra_8(free[0].numpy(), (40, 10))[10, 10]
    assert dist[0, 10, 10] == float(np.float32(via_gap)) or abs(dist[0, 10, 10] - via_gap) < 1e-3
    assert dist[0, 10, 10] > 30 + 20  # had to go sideways to the gap and back
    assert torch.isinf(dist[0, 25, 5])  # inside the wall
    closed = free.clone()
    closed[0, 25, :] = False
    dist_closed, _ = geodesic_distance_cells(closed, goal)
    assert torch.isinf(dist_closed[0, :25]).all() and torch.isfinite(dist_closed[0, 26:]).all()


def test_goal_clipping_onto_the_border_along_the_ray():
    cfg = PlannerConfig()
    goals = torch.tensor([[1.0, 0.5], [9.0, 0.0], [6.0, 6.0], [-8.0, 2.0], [0.0, -20.0]])
    cells = clip_goal_cells(goals, cfg)
    assert cells[0].tolist() == [125, 112]  # inside: its own cell
    assert cells[1].tolist() == [199, 100]
    assert cells[2].tolist() == [199, 199]
    assert cells[3, 0] == 0 and 100 < cells[3, 1] < 150
    assert cells[4].tolist() == [100, 0]


def test_goal_distance_field_fill_and_euclidean_fallback():
    cfg = PlannerConfig()
    obstacle = torch.zeros(2, 200, 200, dtype=torch.bool)
    obstacle[:, 150:155, :] = True  # a wall across the map at x ~ 2 m
    obstacle[1, 95:106, 95:106] = True  # problem 1: the robot cell is walled in
    goal = torch.tensor([[3.0, 0.0], [3.0, 0.0]])
    start = torch.zeros(2, 2)
    out = goal_distance_field(obstacle, goal, start, cfg)
    assert out.robot_reachable.tolist() == [False, False]  # the wall separates robot and goal
    # Euclidean fallback: the field is the distance to the goal cell centre.
    assert abs(float(out.field[0, 100, 100]) - 3.0) < 1e-4  # cell centres (0.02, 0.02) and (3.02, 0.02)
    open_wall = obstacle.clone()
    open_wall[0, 150:155, 90:110] = False
    out = goal_distance_field(open_wall, goal, start, cfg)
    assert out.robot_reachable.tolist() == [True, False]
    assert torch.isfinite(out.field).all()
    unreachable = torch.isinf(out.geodesic[0])
    finite_mean = out.geodesic[0][~unreachable].mean()
    assert unreachable.any() and torch.allclose(
        out.field[0][unreachable], finite_mean.expand(int(unreachable.sum()))
    )
    # Through the doorway the field at the robot is at least the straight-line distance.
    assert float(out.field[0, 100, 100]) >= 3.0
