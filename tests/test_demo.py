"""limo-demo: flag validation and (slow-ish, about a minute here) the whole demo end to end at a tiny scale:
synthetic missions -> conversion with planner labels -> two lerobot-train runs -> held-out report and figure
made by the evaluation library (its own pieces are tested in tests/test_eval_*.py)."""

from __future__ import annotations

import json
import os
from dataclasses import fields

import pytest

from lerobot_limo.cli.demo import main
from lerobot_limo.pipeline.demo import DemoConfig, DemoGeometricConfig, DemoPlannerConfig, run_demo


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--missions=1"], "--test_missions"),
        (["--missions=3", "--test_missions=3"], "--test_missions"),
        (["--geometric.goals_per_frame=0"], "--geometric.goals_per_frame"),
        (["--train_steps=1"], "--train_steps"),
        (["--device=tpu"], "--device"),
    ],
)
def test_bad_flags_are_clear_errors(tmp_path, capsys, flags, message):
    assert main([f"--output_dir={tmp_path / 'demo'}", *flags]) == 1
    assert message in capsys.readouterr().err
    assert not (tmp_path / "demo").exists()


def test_policy_flags_are_limo_config_fields_under_their_own_names():
    from lerobot_limo.configuration_limo import LimoConfig
    from lerobot_limo.pipeline.demo import DemoPolicyConfig

    limo_fields = {f.name for f in fields(LimoConfig)}
    flags = DemoPolicyConfig(image_size=(28, 42), freeze_backbone=True).policy_flags()
    names = [flag.removeprefix("--policy.").split("=")[0] for flag in flags]
    assert set(names) <= limo_fields
    assert "--policy.image_size=[28, 42]" in flags and "--policy.freeze_backbone=true" in flags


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
# Two 8 s missions (16 frames each) and one planner goal per frame: the held-out mission still gives D_TEL
# and D_AUG goals the oracle reaches; the evaluation's oracle runs on every goal, so goals cost the most.
TINY = dict(
    missions=2,
    duration_s=8.0,
    image_height=60,
    image_width=90,
    camera_rate_hz=2,
    elevation_rate_hz=2.0,
    geometric=DemoGeometricConfig(goals_per_frame=1),
    planner=DemoPlannerConfig(population_size=64, num_iterations=4),
    train_steps=4,
    batch_size=4,
    eval_frame_stride=1,
    figure_frames=2,
)


def test_demo_end_to_end_tiny(tmp_path):
    from lerobot_limo.pipeline.demo import DemoPolicyConfig

    cfg = DemoConfig(
        output_dir=tmp_path / "demo",
        policy=DemoPolicyConfig(
            backbone_hidden_size=32,
            backbone_num_layers=1,
            backbone_num_heads=2,
            backbone_image_size=28,
            image_size=(28, 42),
            n_decoder_layers=1,
            n_heads=2,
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
    # Both trainings read the copy without the elevation maps; the evaluation reads the full dataset.
    view = out / "dataset_without_maps"
    assert "observation.elevation" not in json.loads((view / "meta" / "info.json").read_text())["features"]
    # On a CPU the two trainings run at the same time, each on its share of the threads.
    (tel_start, tel_end), (aug_start, aug_end) = (run["window_s"] for run in report["training"].values())
    assert tel_start < aug_end and aug_start < tel_end, report["training"]
    assert {run["torch_threads"] for run in report["training"].values()} == {
        max(1, (os.cpu_count() or 1) // 2)
    }
    for name, run in report["training"].items():
        checkpoint = out / run["checkpoint"].split(str(out) + "/")[-1]
        assert (checkpoint / "model.safetensors").is_file(), name
        assert json.loads((checkpoint / "train_config.json").read_text())["dataset"]["root"] == str(view), (
            name
        )
    evaluation = report["evaluation"]
    policies = {"policy_d_tel": "LiMo trained on D_TEL", "policy_d_aug": "LiMo trained on D_AUG"}
    expected = {*policies, "straight_line", "labels", "planner"}
    assert {k: evaluation["methods"][k] for k in policies} == policies
    for name in ("d_tel", "d_aug"):
        goals = evaluation["goals"][name]
        assert 0 < goals["num_goals"] <= goals["num_goals_before_filter"], name
        assert set(evaluation[name]) == expected, name
        for method, scores in evaluation[name].items():
            assert scores["n"] == goals["num_goals"]
            for key in ("collision", "success", "spl"):
                assert 0.0 <= scores[key] <= 100.0, (name, method, key, scores[key])
            assert scores["spl"] <= scores["success"] + 1e-9
        # Goals are kept because the oracle ends near them: only a collision can fail it.
        planner = evaluation[name]["planner"]
        assert planner["success"] + planner["collision"] == pytest.approx(100.0)
    # The report's layout: setup, the table (a row per method, a column per goal set), stage times.
    for heading in ("## Setup", "## Results (collision % / success % / SPL %)", "## Stage times (s)"):
        assert heading in markdown
    for label in evaluation["methods"].values():
        assert f"| {label} |" in markdown
    assert "not the paper's" in markdown and "D_TEL goals: Col % / Succ % / SPL %" in markdown
    assert json.loads((out / "evaluation" / "results.json").read_text())["d_tel"] == evaluation["d_tel"]
    png = (out / "demo_frames.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
