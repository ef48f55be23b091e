"""limo-eval end to end on a small synthetic dataset (one GrandTour-format mission converted with teleop and
planner slots) with a tiny random LiMo checkpoint, and its one-line errors."""

from __future__ import annotations

import json

import pytest
from limo_policy_helpers import tiny_config

from lerobot_limo.cli import convert as convert_cli
from lerobot_limo.cli import eval as eval_cli
from lerobot_limo.sim.mission import generate_mission

PLANNER_FLAGS = ["--planner.population_size=64", "--planner.num_iterations=4", "--planner.num_headings=8"]


def _convert(bags, root, *extra):
    args = [
        "--source.type=grandtour_bags",
        f"--source.path={bags}",
        "--repo_id=test/eval_src",
        f"--root={root}",
        "--writer.image_height=32",
        "--writer.image_width=48",
        "--writer.fps=2",  # the synthetic camera rate below (limo-convert checks it against the camera)
        "--progress=false",
        "--teleop.variant=released",
        *extra,
    ]
    assert convert_cli.main(args) == 0


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    out = tmp_path_factory.mktemp("eval")
    mission = generate_mission(
        out / "syn",
        seed=3,
        duration_s=6.0,
        image_hw=(32, 48),
        camera_rate_hz=2.0,
        write_zarr=False,
        show_progress=False,
    )
    bags = mission.bag_dir.parent
    root = out / "dataset"
    _convert(bags, root, "--geometric.goals_per_frame=2", "--geometric.seed=1", *PLANNER_FLAGS)
    plain = out / "no_elevation"
    _convert(bags, plain, "--writer.with_elevation=false")

    from lerobot_limo.modeling_limo import LimoPolicy
    from lerobot_limo.processor_limo import make_limo_pre_post_processors

    config = tiny_config(num_slots=3)
    policy = LimoPolicy(config)
    checkpoint = out / "pretrained_model"
    policy.save_pretrained(checkpoint)
    pre, post = make_limo_pre_post_processors(config)
    pre.save_pretrained(checkpoint)
    post.save_pretrained(checkpoint)
    return {"root": root, "plain": plain, "checkpoint": checkpoint, "out": out}


def _args(setup, output, *extra):
    return [f"--root={setup['root']}", f"--output_dir={output}", "--progress=false", *PLANNER_FLAGS, *extra]


def test_limo_eval_end_to_end_lists_every_method(setup, capsys):
    output = setup["out"] / "eval"
    methods = "policy,straight_line,recorded,planner,labels"
    code = eval_cli.main(
        _args(setup, output, f"--policy.path={setup['checkpoint']}", f"--methods={methods}", "--batch_size=4")
    )
    assert code == 0, capsys.readouterr().err
    doc = json.loads((output / "results.json").read_text())
    assert set(doc["d_tel"]) == {"policy", "straight_line", "recorded", "planner", "labels"}
    assert set(doc["d_aug"]) == {"policy", "straight_line", "planner", "labels"}
    for goal_set in ("d_tel", "d_aug"):
        for entry in doc[goal_set].values():
            assert entry["n"] == doc["goals"][goal_set]["num_goals"] > 0
            assert all(0.0 <= entry[k] <= 100.0 for k in ("collision", "success", "spl"))
            assert entry["spl"] <= entry["success"] + 1e-6
    assert doc["goals"]["d_aug"]["num_goals_before_filter"] > doc["goals"]["d_tel"]["num_goals_before_filter"]
    assert doc["throughput"]["policy"]["frames_per_s"] > 0
    table = (output / "results.md").read_text()
    for label in doc["methods"].values():
        assert f"| {label} |" in table
    for png in ("success_spl_vs_distance.png", "gallery.png"):
        assert (output / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "Col % / Succ % / SPL %" in capsys.readouterr().out

    # An existing output is refused without --overwrite, replaced with it.
    assert eval_cli.main(_args(setup, output, "--methods=straight_line")) == 1
    assert "--overwrite=true" in capsys.readouterr().err
    assert eval_cli.main(_args(setup, output, "--methods=straight_line", "--overwrite=true")) == 0
    assert set(json.loads((output / "results.json").read_text())["d_tel"]) == {"straight_line"}


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--split=validation"], "split 'validation' has no episodes"),
        (["--episodes=[7]"], "episodes [7] do not exist"),
        (["--methods=straight_line,teleport"], "unknown method 'teleport'"),
        (["--policy.path=/nonexistent/pretrained_model"], "not a loadable LiMo checkpoint"),
        (["--methods=policy"], "--policy.path"),
    ],
)
def test_clear_one_line_errors(setup, capsys, flags, message):
    output = setup["out"] / "refused"
    assert eval_cli.main(_args(setup, output, *flags)) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("limo-eval: error:") and message in err[0], err
    assert not output.exists()


def test_dataset_without_elevation_is_refused(setup, capsys):
    output = setup["out"] / "refused_plain"
    assert (
        eval_cli.main([f"--root={setup['plain']}", f"--output_dir={output}", "--methods=straight_line"]) == 1
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "stores no elevation maps" in err[0]
    assert not output.exists()


def test_help_documents_every_flag(capsys):
    with pytest.raises(SystemExit):
        eval_cli.main(["--help"])
    text = capsys.readouterr().out
    for flag in (
        "--repo_id",
        "--root",
        "--episodes",
        "--split",
        "--methods",
        "--policy.path",
        "--output_dir",
        "--batch_size",
        "--device",
        "--seed",
    ):
        assert flag in text, flag
