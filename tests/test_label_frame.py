"""The D_GEO frame labeller: K planner paths per valid frame, skip reasons, seeding, batch independence."""

from __future__ import annotations

import numpy as np
import pytest

from lerobot_limo.dataset_schema import NUM_WAYPOINTS
from lerobot_limo.planning import SKIP_TOO_UNKNOWN, SKIP_UNKNOWN_NEAR_ROBOT, GoalSamplingConfig, PlannerConfig
from lerobot_limo.planning.labeller import GeometricLabeller, frame_rng, make_label_frame
from lerobot_limo.planning.scenes import add_box, add_unknown, add_wall, flat_map

# Small MPPI (the defaults are the released 512 x 15, 32 headings) so the tests stay fast.
SMALL = PlannerConfig(population_size=32, num_iterations=4, num_headings=8)


def _maps():
    door = add_wall(flat_map(), 2.0, thickness=0.2, height=1.0, doors=[(-0.6, 0.6)])
    return np.stack([flat_map(), np.full((200, 200), np.nan, np.float32), door])


def test_fills_k_slots_with_paths_from_the_origin_towards_the_goals():
    label = make_label_frame(4, seed=3, planner_config=SMALL)
    goals, paths = label(_maps())
    assert goals.shape == (3, 4, 3) and paths.shape == (3, 4, NUM_WAYPOINTS, 3)
    assert goals.dtype == np.float32 and paths.dtype == np.float32
    for f in (0, 2):
        assert np.isfinite(goals[f]).all() and np.isfinite(paths[f]).all()
        # The first waypoint is one 0.1 s step (at most 1 m/s) from the robot at the origin.
        assert np.linalg.norm(paths[f, :, 0, :2], axis=-1).max() <= 0.1 + 1e-5
        start = np.linalg.norm(goals[f, :, :2], axis=-1)
        final = np.linalg.norm(paths[f, :, -1, :2] - goals[f, :, :2], axis=-1)
        assert (final < start - 0.3).all(), (start, final)  # every path made progress towards its goal
    # The goals are the frame's own draws from the D_GEO Gaussian of docs/DESIGN.md section 4 (stream [seed, frame]).
    rng = frame_rng(3, 0)
    expected = np.array([5.0, 0.0, 0.0]) + rng.standard_normal((4, 3)) * np.array([2.5, 2.0, np.pi / 4])
    expected[:, 2] = (expected[:, 2] + np.pi) % (2 * np.pi) - np.pi
    np.testing.assert_allclose(goals[0], expected, atol=1e-5)


def test_door_frame_paths_never_cross_the_wall():
    label = make_label_frame(6, seed=0, planner_config=SMALL)
    maps = _maps()[2:]
    goals, paths = label(maps)
    wall_x = (paths[0, :, :, 0] >= 1.95) & (paths[0, :, :, 0] <= 2.25)
    assert np.abs(paths[0, :, :, 1][wall_x]).max(initial=0.0) < 0.6  # only through the doorway


def test_skips_invalid_frames_with_their_reason():
    near = add_unknown(flat_map(), (0.1, 0.3), (-0.1, 0.1))  # unknown cells 3-7 cells from the robot
    maps = np.stack([np.full((200, 200), np.nan, np.float32), near, flat_map()])
    labeller = GeometricLabeller(2, seed=0, planner_config=SMALL)
    batch = labeller.label(maps, [10, 11, 12])
    assert batch.skip_reasons == [SKIP_TOO_UNKNOWN, SKIP_UNKNOWN_NEAR_ROBOT, None]
    assert np.isnan(batch.goals[:2]).all() and np.isnan(batch.paths[:2]).all()
    assert batch.filled.tolist() == [[False, False], [False, False], [True, True]]
    s = labeller.summary
    assert (s.frames, s.frames_labelled, s.plans) == (3, 1, 2)
    assert s.skipped == {SKIP_TOO_UNKNOWN: 1, SKIP_UNKNOWN_NEAR_ROBOT: 1}
    assert s.to_dict()["frames_skipped"] == {SKIP_TOO_UNKNOWN: 1, SKIP_UNKNOWN_NEAR_ROBOT: 1}
    assert "skipped      1: too_unknown" in s.format() and "plans/s" in s.format()
    # The released rule can be turned off: the same map is then labelled.
    relaxed = GeometricLabeller(
        2, seed=0, planner_config=SMALL, goal_config=GoalSamplingConfig(min_unknown_distance_cells=0)
    )
    assert relaxed.label(near[None], [11]).skip_reasons == [None]


def test_reproducible_and_independent_of_batching():
    maps = np.stack([add_box(flat_map(), (1.0, 1.6), (-0.5, 0.5), 0.5), _maps()[2]])
    a = GeometricLabeller(3, seed=7, planner_config=SMALL).label(maps, [0, 1])
    b = GeometricLabeller(3, seed=7, planner_config=SMALL).label(maps, [0, 1])
    np.testing.assert_array_equal(a.goals, b.goals)
    np.testing.assert_array_equal(a.paths, b.paths)
    # One frame at a time, in another order, gives the same labels per frame id.
    single = GeometricLabeller(3, seed=7, planner_config=SMALL)
    for f in (1, 0):
        one = single.label(maps[f : f + 1], [f])
        np.testing.assert_allclose(one.goals[0], a.goals[f], atol=1e-6)
        np.testing.assert_allclose(one.paths[0], a.paths[f], atol=1e-4)
    # The hook numbers frames in call order, so its batch sizes do not matter either.
    hook = make_label_frame(3, seed=7, planner_config=SMALL)
    g1, p1 = hook(maps[:1])
    g2, p2 = hook(maps[1:])
    np.testing.assert_allclose(np.concatenate([g1, g2]), a.goals, atol=1e-6)
    np.testing.assert_allclose(np.concatenate([p1, p2]), a.paths, atol=1e-4)
    other = GeometricLabeller(3, seed=8, planner_config=SMALL).label(maps[:1], [0])
    assert not np.allclose(other.goals[0], a.goals[0])


def test_collided_plans_are_kept_by_default_and_dropped_on_request():
    # The robot stands on a 0.6 m pillar: every plan starts on an obstacle cell.
    pillar = add_box(flat_map(), (-0.2, 0.2), (-0.2, 0.2), 0.6)[None]
    kept = GeometricLabeller(2, seed=0, planner_config=SMALL)
    batch = kept.label(pillar, [0])
    assert batch.filled.all() and np.isfinite(batch.paths).all()
    assert kept.summary.plans_collided == 2 and kept.summary.slots_dropped == 0
    dropping = GeometricLabeller(2, seed=0, planner_config=SMALL, drop_collided=True)
    batch = dropping.label(pillar, [0])
    assert not batch.filled.any() and np.isnan(batch.goals).all()
    assert dropping.summary.slots_dropped == 2
    assert dropping.metadata()["drop_collided"] is True


def test_bad_arguments_fail_clearly():
    with pytest.raises(ValueError, match="goals_per_frame must be >= 1"):
        GeometricLabeller(0)
    with pytest.raises(ValueError, match="horizon must be 50"):
        GeometricLabeller(2, planner_config=PlannerConfig(horizon=20))
    with pytest.raises(ValueError, match=r"elevation must be \(B, 200, 200\)"):
        GeometricLabeller(2, planner_config=SMALL).label(np.zeros((1, 100, 100), np.float32), [0])


def test_goal_sampling_is_nested_under_geometric_not_copied():
    """``--geometric.sampling.*`` is planning's own GoalSamplingConfig, handed to the labeller as it is."""
    import draccus

    from lerobot_limo.planning.labeller import GeometricLabelConfig

    cfg = draccus.parse(
        GeometricLabelConfig,
        args=["--goals_per_frame=3", "--sampling.min_unknown_distance_cells=0", "--sampling.mean=[4, 0, 0]"],
    )
    assert cfg.sampling == GoalSamplingConfig(min_unknown_distance_cells=0, mean=[4.0, 0.0, 0.0])
    labeller = cfg.make_labeller(SMALL)
    assert labeller.goals_per_frame == 3 and labeller.goal_config is cfg.sampling
    assert labeller.metadata()["goal_sampling"]["min_unknown_distance_cells"] == 0
