"""limo-demo: the evaluation pieces on hand-made maps, flag validation, and (marked slow-ish, about a minute
here) the whole demo end to end at a tiny scale: synthetic missions -> conversion with planner labels ->
two lerobot-train runs -> held-out report and figure."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from lerobot_limo.cli.demo import DemoConfig, main, run_demo
from lerobot_limo.evaluation.demo_report import (
    GOAL_SETS,
    LABELS,
    METRIC_KEYS,
    ORACLE,
    STRAIGHT_LINE,
    format_table,
    score_paths,
    straight_line_paths,
)
from lerobot_limo.planning import PlannerConfig, prepare_maps
from lerobot_limo.planning.scenes import add_box, flat_map


def test_straight_line_reaches_near_goals_and_stops_at_5_m():
    goals = torch.tensor([[3.0, 0.0, 0.0], [0.0, 8.0, 0.0]])
    paths = straight_line_paths(goals)
    assert paths.shape == (2, 50, 3)
    assert torch.allclose(paths[0, -1, :2], torch.tensor([3.0, 0.0]))
    assert torch.allclose(paths[1, -1, :2], torch.tensor([0.0, 5.0]), atol=1e-5)
    assert torch.allclose(paths[1, :, 2], torch.full((50,), math.pi / 2))
    steps = torch.linalg.vector_norm(paths[0, 1:, :2] - paths[0, :-1, :2], dim=-1)
    assert torch.allclose(steps, steps[0].expand_as(steps), atol=1e-5)  # evenly spaced


def test_score_paths_success_collision_and_spl():
    config = PlannerConfig()
    walled = add_box(flat_map(), x=(1.5, 1.7), y=(-0.4, 0.4), height=1.0)  # a short wall 1.5 m ahead
    maps = prepare_maps(torch.from_numpy(np.stack([flat_map(), walled])).float(), config)
    goals = torch.tensor([[3.0, 0.0, 0.0], [3.0, 0.0, 0.0], [3.0, 1.5, 0.0]])
    paths = straight_line_paths(goals)
    scores = score_paths(paths, goals, torch.tensor([0, 1, 1]), maps, config)
    assert scores["num_problems"] == 3
    # flat map: success with SPL 1; wall: collision; beside the wall: a straight line is free and optimal.
    assert scores["collision_pct"] == pytest.approx(100 / 3)
    assert scores["success_pct"] == pytest.approx(200 / 3)
    assert scores["spl_pct"] == pytest.approx(200 / 3, abs=1.0)
    # A detour twice as long as needed halves SPL.
    detour = torch.cat(
        [
            straight_line_paths(torch.tensor([[0.0, 3.0, 0.0]]))[:, :25],
            straight_line_paths(goals[:1])[:, 25:],
        ],
        dim=1,
    )
    one = score_paths(detour, goals[:1], torch.tensor([0]), maps, config)
    assert one["success_pct"] == 100.0 and 0.0 < one["spl_pct"] < 100.0


def test_format_table_lists_every_method_and_goal_set():
    metric = {"num_problems": 4, "collision_pct": 25.0, "success_pct": 75.0, "spl_pct": 70.0}
    goal_sets = {
        name: {
            "num_goals": 4,
            "num_goals_before_filter": 5,
            "methods": {STRAIGHT_LINE: metric, ORACLE: metric},
        }
        for name in GOAL_SETS
    }
    table = format_table(goal_sets)
    assert table.count("25.0 /  75.0 /  70.0") == 4
    assert "4 of 5 goals" in table


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--missions=1"], "--test_missions"),
        (["--missions=3", "--test_missions=3"], "--test_missions"),
        (["--goals_per_frame=0"], "--goals_per_frame"),
        (["--train_steps=1"], "--train_steps"),
        (["--device=tpu"], "--device"),
    ],
)
def test_bad_flags_are_clear_errors(tmp_path, capsys, flags, message):
    assert main([f"--output_dir={tmp_path / 'demo'}", *flags]) == 1
    assert message in capsys.readouterr().err
    assert not (tmp_path / "demo").exists()


def test_existing_output_dir_is_refused(tmp_path, capsys):
    (tmp_path / "demo").mkdir()
    (tmp_path / "demo" / "keep.txt").write_text("mine")
    assert main([f"--output_dir={tmp_path / 'demo'}"]) == 1
    assert "--overwrite=true" in capsys.readouterr().err
    assert (tmp_path / "demo" / "keep.txt").read_text() == "mine"
    # --overwrite=true only replaces a folder limo-demo wrote: this one is not.
    assert main([f"--output_dir={tmp_path / 'demo'}", "--overwrite=true"]) == 1
    assert "refusing to delete" in capsys.readouterr().err
    assert (tmp_path / "demo" / "keep.txt").read_text() == "mine"


# ---- END TO END (the slow one in this file: about a minute on the shared 2-core CPU; two lerobot-train
# subprocesses dominate). Select it alone with -k end_to_end, leave it out with -k "not end_to_end".
TINY = dict(
    missions=2,
    duration_s=12.0,
    image_height=60,
    image_width=90,
    camera_rate_hz=2,
    elevation_rate_hz=2.0,
    goals_per_frame=2,
    planner_population=64,
    planner_iterations=4,
    train_steps=4,
    batch_size=4,
    eval_frame_stride=1,
    figure_frames=2,
)


def test_demo_end_to_end_tiny(tmp_path):
    from lerobot_limo.cli.demo import DemoBackboneConfig

    cfg = DemoConfig(
        output_dir=tmp_path / "demo",
        backbone=DemoBackboneConfig(
            hidden_size=32,
            num_layers=1,
            num_heads=2,
            image_height=28,
            image_width=42,
            decoder_layers=1,
            decoder_heads=2,
            dim_feedforward=64,
        ),
        **TINY,
    )
    run_demo(cfg)
    out = tmp_path / "demo"
    report = json.loads((out / "report.json").read_text())
    markdown = (out / "report.md").read_text()

    assert [m["split"] for m in report["missions"]] == ["train", "test"]
    assert set(report["stage_seconds"]) and len(report["stage_seconds"]) == 5
    assert (
        report["dataset"]["geometric_slots"]["train"] > 0 and report["dataset"]["teleop_slots"]["train"] > 0
    )
    for name, run in report["training"].items():
        assert (out / run["checkpoint"].split(str(out) + "/")[-1] / "model.safetensors").is_file(), name
    policies = ["LiMo trained on D_TEL", "LiMo trained on D_AUG"]
    expected = {*policies, STRAIGHT_LINE, LABELS, ORACLE}
    goal_sets = report["evaluation"]["goal_sets"]
    assert set(goal_sets) == set(GOAL_SETS)
    for name, entry in goal_sets.items():
        assert 0 < entry["num_goals"] <= entry["num_goals_before_filter"], name
        assert set(entry["methods"]) == expected, name
        for method, scores in entry["methods"].items():
            assert scores["num_problems"] == entry["num_goals"]
            for key in METRIC_KEYS:
                assert 0.0 <= scores[key] <= 100.0, (name, method, key, scores[key])
            assert scores["spl_pct"] <= scores["success_pct"] + 1e-9
        # Goals were kept because the oracle reaches them; scoring the oracle again must agree.
        assert entry["methods"][ORACLE]["success_pct"] >= 90.0
    for method in expected:
        assert method in markdown
    assert "not the paper's" in markdown and "Col %" in markdown
    png = (out / "demo_frames.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
