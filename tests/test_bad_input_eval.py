"""The bad-input contract of limo-eval (README "Bad-input contract"): a teleop-only dataset (limo-convert
without --geometric) is evaluated correctly, batches whose goal slots are all empty included; a checkpoint
of another policy type is refused in one line."""

from __future__ import annotations

import json

import numpy as np
import pytest
from limo_policy_helpers import save_tiny_checkpoint

from lerobot_limo.cli import convert as convert_cli
from lerobot_limo.cli import eval as eval_cli
from lerobot_limo.sim.mission import generate_mission

PLANNER_FLAGS = ["--planner.population_size=32", "--planner.num_iterations=2", "--planner.num_headings=4"]


@pytest.fixture(scope="module")
def teleop_only(tmp_path_factory):
    out = tmp_path_factory.mktemp("teleop_only")
    mission = generate_mission(
        out / "syn",
        seed=5,
        duration_s=5.0,
        image_hw=(32, 48),
        camera_rate_hz=2.0,
        write_zarr=False,
        show_progress=False,
    )
    root = out / "dataset"
    args = [
        "--source.type=grandtour_bags",
        f"--source.path={mission.bag_dir.parent}",
        "--repo_id=test/teleop_only",
        f"--root={root}",
        "--writer.image_height=32",
        "--writer.image_width=48",
        "--writer.fps=2",
        "--progress=false",
    ]
    assert convert_cli.main(args) == 0
    checkpoint = save_tiny_checkpoint(out / "pretrained_model", num_slots=1)
    return {"root": root, "checkpoint": checkpoint, "out": out}


def test_teleop_only_dataset_with_empty_batches(teleop_only, capsys):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("test/teleop_only", root=teleop_only["root"])
    sources = np.stack([np.asarray(s).reshape(-1) for s in ds.hf_dataset["observation.goal_source"]])
    empty = int((sources.max(axis=1) < 0).sum())
    assert empty >= 1, "the fixture must hold frames with no goal (the last frames of the episode)"
    output = teleop_only["out"] / "eval"
    code = eval_cli.main(
        [
            f"--root={teleop_only['root']}",
            f"--output_dir={output}",
            "--progress=false",
            f"--policy.path={teleop_only['checkpoint']}",
            "--methods=policy,straight_line,recorded,planner",
            "--batch_size=1",  # some batches hold only a frame without goals
            *PLANNER_FLAGS,
        ]
    )
    err = capsys.readouterr().err
    assert code == 0, err
    assert "Traceback" not in err
    doc = json.loads((output / "results.json").read_text())
    n_goals = len(sources) - empty
    assert doc["goals"]["d_tel"]["num_goals_before_filter"] == n_goals
    assert doc["goals"]["d_aug"]["num_goals_before_filter"] == n_goals  # no geometric slots
    assert set(doc["d_tel"]) == {"policy", "straight_line", "recorded", "planner"}


def test_checkpoint_of_another_policy_type_is_one_line(teleop_only, capsys):
    act = teleop_only["out"] / "act_model"
    act.mkdir()
    (act / "config.json").write_text(json.dumps({"type": "act", "chunk_size": 100}))
    output = teleop_only["out"] / "eval_act"
    code = eval_cli.main(
        [
            f"--root={teleop_only['root']}",
            f"--output_dir={output}",
            f"--policy.path={act}",
            "--progress=false",
        ]
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 1 and len(err) == 1, err
    assert err[0] == (
        f"limo-eval: error: --policy.path={act} is not a LiMo checkpoint (type: act); expected a config.json "
        'with "type": "limo"'
    )
    assert not output.exists()
