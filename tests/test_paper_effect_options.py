"""benchmarks/paper_effect.py's ablation options (train_episodes, train_flags, train_d_tel) and the per-seed
orderings of issue 19 (SPL margin over D_TEL, closed-loop collisions against the straight line)."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from benchmark_testing import benchmark_module


@pytest.fixture(scope="module")
def pe():
    with benchmark_module("paper_effect") as module:
        yield module


def _train_command(pe, tmp_path, monkeypatch, **options) -> list[str]:
    cfg = pe.PaperEffectConfig(output_dir=tmp_path, train_missions=3, **options)
    seen = {}

    def fake_run(command, env, log_path, steps, desc, progress):
        seen["command"] = command
        log_path.write_text("")
        return 0

    monkeypatch.setattr(pe, "_run_logged", fake_run)
    # The map-free copy is tested on a real dataset in tests/test_label_dataset.py; here only which root.
    monkeypatch.setattr(pe, "training_view", lambda root, repo_id, new_root, backend: new_root)
    dataset = {"root": str(tmp_path / "ds"), "episodes": {"train": [0, 1, 2], "test": [3]}}
    pe.train(cfg, 0, cfg.goals_per_frame, dataset, tmp_path)
    return seen["command"]


def test_train_episodes_and_flags_reach_lerobot_train(pe, tmp_path, monkeypatch):
    default = _train_command(pe, tmp_path, monkeypatch)
    assert "--dataset.episodes=[0, 1, 2]" in default
    ablated = _train_command(
        pe, tmp_path, monkeypatch, train_episodes=2, train_flags=["--policy.path_velocity_loss_weight=0"]
    )
    assert "--dataset.episodes=[0, 1]" in ablated
    assert ablated[-1] == "--policy.path_velocity_loss_weight=0"
    assert set(ablated) - set(default) == {
        "--dataset.episodes=[0, 1]",
        "--policy.path_velocity_loss_weight=0",
    }


def test_training_reads_the_copy_without_maps_unless_the_obstacle_term_needs_them(pe, tmp_path, monkeypatch):
    view = f"--dataset.root={tmp_path / 'dataset_without_maps'}"
    assert view in _train_command(pe, tmp_path, monkeypatch)
    assert view in _train_command(pe, tmp_path, monkeypatch, train_flags=["--policy.obstacle_loss_weight=0"])
    with_maps = _train_command(pe, tmp_path, monkeypatch, train_flags=["--policy.obstacle_loss_weight=1"])
    assert f"--dataset.root={tmp_path / 'ds'}" in with_maps
    head = _train_command(pe, tmp_path, monkeypatch, train_flags=["--policy.obstacle_map_loss_weight=0.5"])
    assert f"--dataset.root={tmp_path / 'ds'}" in head
    label_offset = ["--policy.detour_loss_weight=4"]
    assert view in _train_command(pe, tmp_path, monkeypatch, train_flags=label_offset)
    blocked = [*label_offset, "--policy.detour_criterion=blocked_line"]
    assert f"--dataset.root={tmp_path / 'ds'}" in _train_command(
        pe, tmp_path, monkeypatch, train_flags=blocked
    )
    assert not pe.uses_elevation_maps(["--policy.detour_criterion=blocked_line"])  # weight 0: no term
    assert not pe.uses_elevation_maps(["--policy.obstacle_loss_weight=1", "--policy.obstacle_loss_weight=0"])
    pick = ["--policy.num_path_hypotheses=3", "--policy.hypothesis_score_target=collision_free"]
    assert pe.uses_elevation_maps(pick)
    assert not pe.uses_elevation_maps(pick[:1])  # the pick learns from the label: no maps
    assert not pe.uses_elevation_maps([*pick, "--policy.num_path_hypotheses=1"])  # one path: nothing to pick


def test_train_d_tel_false_trains_only_the_geometric_policies(pe, tmp_path):
    cfg = pe.PaperEffectConfig(output_dir=tmp_path, ablation_goals=[0, 4, 10], train_d_tel=False)
    assert cfg.trained_goals == [10, 4]
    assert pe.PaperEffectConfig(output_dir=tmp_path, ablation_goals=[0, 4, 10]).trained_goals == [0, 10, 4]


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"train_episodes": 5}, "--train_episodes must be in 0..train_missions=4"),
        ({"train_flags": ["policy.use_amp=true"]}, "--train_flags"),
        ({"train_flags": ["--policy.use_amp"]}, "--train_flags"),
        (
            {"cameras": ["front", "left"]},
            "--cameras=['front', 'left']: expected [front] or [front,left,right]",
        ),
    ],
)
def test_bad_ablation_options_are_one_clear_error(pe, tmp_path, options, message):
    with pytest.raises(ValueError, match=message.replace("[", r"\[").replace(".", r"\.")):
        pe.PaperEffectConfig(output_dir=tmp_path, **options)


def _stage_settings(pe, tmp_path, **options) -> dict[str, dict]:
    """Every stage's settings of one seed, with every stage "already done" so that nothing runs."""
    captured = {}
    real_stage = pe.Stage

    class Recording(real_stage):
        def __init__(self, folder, settings):
            captured[Path(folder).name] = settings
            super().__init__(folder, settings)

        def done(self):
            return {"result": {}, "seconds": 0}

    cfg = pe.PaperEffectConfig(output_dir=tmp_path, seeds=[0], ablation_goals=[0, 10], **options)
    pe.Stage = Recording
    try:
        pe.run_seed(cfg, 0, bar=type("Bar", (), {"update": lambda self: None, "write": print})())
    finally:
        pe.Stage = real_stage
    return captured


def test_default_options_keep_earlier_fingerprints(pe, tmp_path):
    # A run started before the ablation options existed must still be reused stage by stage: the train
    # and closed-loop stages' settings gain or lose keys only when an option is set.
    default = _stage_settings(pe, tmp_path)
    assert set(default["train_k10"]) == {"upstream", "k", "steps", "batch", "lr", "backbone"}
    assert set(default["closed_loop"]["trained"]) == {0, 10}
    ablated = _stage_settings(pe, tmp_path, train_flags=["--policy.use_amp=true"], closed_loop_d_tel=False)
    assert ablated["train_k10"]["train_flags"] == ["--policy.use_amp=true"]
    assert set(ablated["closed_loop"]["trained"]) == {10}


def test_the_side_cameras_reach_synthesis_conversion_training_and_their_fingerprints(
    pe, tmp_path, monkeypatch
):
    assert "--policy.cameras=[front]" in _train_command(pe, tmp_path, monkeypatch)
    three = ["front", "left", "right"]
    assert "--policy.cameras=[front, left, right]" in _train_command(pe, tmp_path, monkeypatch, cameras=three)
    default = _stage_settings(pe, tmp_path)
    assert "cameras" not in default["synth"] and "cameras" not in default["convert"]  # earlier runs reused
    sides = _stage_settings(pe, tmp_path, cameras=three)
    assert sides["synth"]["cameras"] == three and sides["convert"]["cameras"] == three
    assert sides["train_k10"]["upstream"] != default["train_k10"]["upstream"]  # trained again on them


def test_missions_render_the_chosen_cameras_in_the_chosen_worlds(pe, tmp_path):
    three = pe.mission_config(pe.PaperEffectConfig(output_dir=tmp_path, cameras=["front", "left", "right"]))
    assert three.cameras == ("hdr_front", "hdr_left", "hdr_right")
    cfg = pe.PaperEffectConfig(output_dir=tmp_path, difficulty="cluttered", duration_s=20)
    front = pe.mission_config(cfg)
    assert front.cameras == ("hdr_front",) and front.duration_s == 20
    assert front.world.difficulty == "cluttered"
    assert pe.mission_config(cfg, cameras=["front", "right"]).cameras == ("hdr_front", "hdr_right")
    assert pe.mission_seed(2, 5) == 2005  # seeds of different runs' missions never overlap


def _seed_eval(d_aug_spl, d_tel_spl, line_spl, d_aug_col, line_col, closed=None):
    def m(spl, col):
        return {"spl": spl, "collision": col}

    ev = {
        "goal_sets": {
            "d_aug": {
                "methods": {
                    "limo_d_aug": m(d_aug_spl, d_aug_col),
                    "limo_d_tel": m(d_tel_spl, 20.0),
                    "straight_line": m(line_spl, line_col),
                }
            }
        }
    }
    if closed is not None:
        ev["closed_loop"] = {"methods": closed}
    return ev


def test_hypothesis_checks_spl_margin_and_closed_loop(pe):
    checks = pe.hypothesis_checks(_seed_eval(75.0, 60.0, 80.0, 15.0, 20.0))
    assert checks["d_aug_spl_above_d_tel"] and checks["d_aug_spl_10_points_above_d_tel"]
    assert not checks["d_aug_spl_at_least_straight_line"]
    assert checks["d_aug_fewer_collisions_than_straight_line"]
    assert not any(name.startswith("closed_loop") for name in checks)  # no closed loop in this seed

    near = pe.hypothesis_checks(_seed_eval(65.0, 60.0, 60.0, 15.0, 20.0))
    assert near["d_aug_spl_above_d_tel"] and not near["d_aug_spl_10_points_above_d_tel"]

    def cl(col, succ):
        return {"collision_pct": col, "success_pct": succ}

    held = pe.hypothesis_checks(
        _seed_eval(75, 60, 80, 15, 20, {"limo_d_aug": cl(24.0, 70.0), "straight_line": cl(40.0, 60.0)})
    )
    assert held["closed_loop_d_aug_collisions_at_most_0.6x_straight_line"]
    assert held["closed_loop_d_aug_success_at_least_straight_line"]
    failed = pe.hypothesis_checks(
        _seed_eval(75, 60, 80, 15, 20, {"limo_d_aug": cl(25.0, 55.0), "straight_line": cl(40.0, 60.0)})
    )
    assert not failed["closed_loop_d_aug_collisions_at_most_0.6x_straight_line"]
    assert not failed["closed_loop_d_aug_success_at_least_straight_line"]

    # --train_d_tel=false: the orderings against the straight line are still checked.
    without_d_tel = _seed_eval(75, 60, 80, 15, 20)
    del without_d_tel["goal_sets"]["d_aug"]["methods"]["limo_d_tel"]
    assert pe.hypothesis_checks(without_d_tel) == {
        "d_aug_spl_at_least_straight_line": False,
        "d_aug_fewer_collisions_than_straight_line": True,
    }


def test_blind_probe_gives_the_policy_one_uniform_colour_and_the_same_goals(pe):
    import torch

    from lerobot_limo.evaluation.dataset import FrameBatch

    seen = {}

    def predict(batch):
        seen["batch"] = batch
        return torch.zeros(batch.goals.shape[:2] + (50, 3))

    gen = torch.Generator().manual_seed(0)
    images = {"observation.images.front": torch.rand(4, 3, 8, 12, generator=gen)}
    goals = torch.randn(4, 2, 3, generator=gen)
    none = torch.zeros(4)
    batch = FrameBatch(images, goals, none, none, none, none, None, none, none, none)
    pe.BlindPredictor(predict)(batch)
    blind = seen["batch"].images["observation.images.front"]
    assert blind.shape == (4, 3, 8, 12)
    mean = images["observation.images.front"].mean(dim=(0, 2, 3))
    torch.testing.assert_close(blind, mean[None, :, None, None].expand(4, 3, 8, 12))
    assert seen["batch"].goals is goals
    assert batch.images["observation.images.front"] is images["observation.images.front"]  # not modified


def test_label_budgets_parse_and_bad_ones_are_refused(pe, tmp_path):
    cfg = pe.PaperEffectConfig(output_dir=tmp_path, eval_label_budgets=["512x15", "256x12"])
    assert cfg.label_budgets == [(512, 15), (256, 12)]
    for bad in ("512", "512x0", "1x15", "ax15"):
        with pytest.raises(
            ValueError, match=f"--eval_label_budgets: '{bad}' is not '<population>x<iterations>'"
        ):
            pe.PaperEffectConfig(output_dir=tmp_path, eval_label_budgets=[bad])


def test_replanned_labels_plan_on_the_recorded_map_not_the_batch_one(pe, tmp_path):
    """The method reads each frame's own (recorded) map from the dataset: with the box in the recorded map,
    the 3 m geometric goal's plan goes around it even though the batch's map is empty; empty slots stay NaN."""
    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from limo_policy_helpers import write_box_dataset

    from lerobot_limo.evaluation.dataset import FrameBatch
    from lerobot_limo.planning import PlannerConfig
    from lerobot_limo.planning.costs import prepare_maps
    from lerobot_limo.planning.mppi import plan_paths

    root = write_box_dataset(tmp_path / "ds", "local/replan", episodes=1, frames=2)
    ds = LeRobotDataset("local/replan", root=root)
    method = pe.replanned_labels_method(ds, 64, 4, seed=0)
    assert method.name == "labels_64x4" and "64 x 4" in method.label
    goals = torch.tensor([[[1.5, 0.0, 0.0], [3.0, 0.0, 0.0]]] * 2)
    sources = torch.tensor([[0, 1], [0, -1]])  # frame 1's second slot is empty
    batch = FrameBatch(
        images={}, goals=goals, sources=sources, labels=torch.zeros(2, 2, 50, 3), states=torch.zeros(2, 3),
        elevation=torch.zeros(2, 200, 200), maps=None, oracle_paths=torch.zeros(2, 2, 50, 3),
        indices=torch.tensor([0, 1]), episodes=torch.tensor([0, 0]),
    )  # fmt: skip
    paths = method(batch)
    assert paths.shape == (2, 2, 50, 3)
    assert torch.isfinite(paths[0]).all() and torch.isfinite(paths[1, 0]).all() and paths[1, 1].isnan().all()
    # Frame 1 has the box: its plans are those made on the recorded map (same seeds), not on a free one.
    planner = PlannerConfig(population_size=64, num_iterations=4)
    recorded = torch.from_numpy(ds.hf_dataset.with_format("numpy")[1]["observation.elevation"]).float()[None]
    expected = plan_paths(prepare_maps(recorded, planner), goals[1, :1], planner, seed=[2]).paths
    torch.testing.assert_close(paths[1, :1], expected.float())


def _bump_path(length: float, side: float, toward_y: bool = False):
    """50 waypoints from the robot to (length, 0) leaving the line by ``side`` metres half-way."""
    t = torch.linspace(0.02, 1, 50)
    along, across = length * t, side * torch.sin(torch.pi * t)
    xy = torch.stack([-across, along] if toward_y else [along, across], dim=-1)
    return torch.cat([xy, torch.zeros(50, 1)], dim=-1)


def test_lateral_offset_is_signed_left_of_the_line_to_the_goal(pe):
    paths = torch.stack(
        [_bump_path(4, 1.0), _bump_path(4, -0.5), _bump_path(4, 0.0), _bump_path(3, 0.8, True)]
    )
    goals = torch.tensor([[4.0, 0, 0], [4.0, 0, 0], [4.0, 0, 0], [0, 3.0, 1.57]])
    offset = pe.path_shape(paths, goals)["lateral_offset_m"]
    assert offset.tolist() == pytest.approx([1.0, -0.5, 0.0, 0.8], abs=0.01)
    assert "lateral_offset_m" not in pe.path_shape(paths)  # without goals: no line to measure from


def test_detours_score_the_side_and_depth_where_the_label_leaves_the_line(pe):
    import numpy as np

    offset = np.array([1.0, 0.5, -0.5, 0.0, 2.0])
    label = np.array([1.0, 1.0, 1.0, 0.1, 1.0])  # the fourth label barely detours, the fifth is not chosen
    chosen = np.array([True, True, True, True, False])
    stats = pe.detour_stats(offset, label, chosen)
    assert stats["detour_goals"] == 3
    assert stats["detour_same_side_pct"] == pytest.approx(200 / 3)
    assert stats["detour_offset_ratio"] == pytest.approx(0.5)
    assert pe.detour_stats(offset, label, np.zeros(5, bool)) == {}  # nothing to detour around: no entry


def test_short_of_the_goal_counts_paths_that_neither_arrive_nor_collide(pe):
    import numpy as np

    length = np.array([3.0, 2.0, 1.5, 4.0, 9.0])
    shortest = np.array([3.0, 4.0, 5.0, 4.0, 9.0])
    success = np.array([True, False, False, False, False])
    collided = np.array([False, False, False, True, False])
    chosen = np.array([True, True, True, True, False])  # the fifth goal is not scored
    stats = pe.short_of_goal_stats(length, shortest, chosen, success, collided)
    assert stats["short_of_goal_pct"] == pytest.approx(50.0)  # goals 2 and 3 of the 4 chosen
    assert stats["length_over_geodesic_short_of_goal"] == pytest.approx(np.median([0.5, 0.3]))
    none = pe.short_of_goal_stats(length, shortest, chosen & success, success, collided)
    assert none["short_of_goal_pct"] == 0.0 and np.isnan(none["length_over_geodesic_short_of_goal"])


def test_each_hypothesis_is_scored_alone_and_the_best_per_goal(pe, tmp_path):
    """--eval_hypotheses: one method per path hypothesis of the checkpoint, predicting exactly that
    hypothesis, and the per-goal best of them (highest SPL, a collision-free one first among equals)."""
    from types import SimpleNamespace

    import numpy as np
    from limo_policy_helpers import save_tiny_checkpoint

    from lerobot_limo.evaluation.core import GoalScores
    from lerobot_limo.evaluation.methods import load_policy

    folder = save_tiny_checkpoint(tmp_path / "ckpt", num_path_hypotheses=3, path_prior="straight_line")
    methods = pe.hypothesis_methods(str(folder), "cpu", "limo_d_aug", "LiMo")
    assert [m.name for m in methods] == ["limo_d_aug_hyp0", "limo_d_aug_hyp1", "limo_d_aug_hyp2"]
    policy, _, _ = load_policy(str(folder))
    gen = torch.Generator().manual_seed(0)
    batch = SimpleNamespace(
        images={"observation.images.front": torch.rand(2, 3, *policy.config.image_size, generator=gen)},
        goals=torch.randn(2, 4, 3, generator=gen) * 3,
    )
    with torch.no_grad():
        memory = policy.model.encode(batch.images["observation.images.front"][:, None])
        every, _ = policy.model.decode_hypotheses(memory, batch.goals)
    for h, method in enumerate(methods):
        torch.testing.assert_close(method(batch), every[:, :, h])
    assert pe.hypothesis_methods(str(save_tiny_checkpoint(tmp_path / "one")), "cpu", "p", "P") == []

    def scores(spl, collided):
        spl, collided = np.asarray(spl, dtype=float), np.asarray(collided, dtype=bool)
        ones = np.ones_like(collided)
        return GoalScores(ones, collided, spl > 0, spl > 0, spl, spl, spl)

    # Goal 0: hypothesis 1 arrives best; goal 1: none arrives, hypothesis 0 at least does not collide;
    # goal 2: not among the chosen goals.
    best = pe.best_hypothesis_scores(
        [scores([0.5, 0.0, 1.0], [False, False, False]), scores([0.9, 0.0, 0.0], [False, True, True])],
        chosen=np.array([True, True, False]),
    )
    assert best == {"collision": 0.0, "success": 50.0, "spl": 45.0, "n": 2}
