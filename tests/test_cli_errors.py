"""Every limo-* command reports a bad flag or value as one line naming it, exit code 1, no traceback."""

from __future__ import annotations

import pytest

from lerobot_limo.cli import convert, demo, import_official, label, plan_viz, synth


@pytest.mark.parametrize(
    "main, argv, expected",
    [
        (
            convert.main,
            ["--source.type=grandtour_bags", "--source.path=somewhere", "--geometric.goals_per_frame=-1"],
            "goals_per_frame must be >= 0",
        ),
        (
            convert.main,
            ["--source.type=grandtour_bags", "--source.path=somewhere", "--writer.cameras=[left]"],
            "--writer.cameras=['left'] must include the key camera --assembly.key_camera=front",
        ),
        (synth.main, ["--duration_s=not_a_number"], "duration_s"),
        (label.main, ["--root=x", "--geometric.goals_per_frame=0"], "goals_per_frame must be >= 1"),
        (plan_viz.main, [], "give the dataset: --root=<folder> or --repo_id=<user/name>"),
        (demo.main, ["--train_steps=1"], "--train_steps must be >= 2"),
        (
            import_official.main,
            ["--checkpoint=weights.txt", "--output_dir=out"],
            "weights.txt is not a readable safetensors checkpoint",
        ),
    ],
    ids=[
        "convert-value",
        "convert-writer-value",
        "synth-type",
        "label-value",
        "plan-viz-missing",
        "demo-value",
        "import",
    ],
)
def test_bad_flags_give_one_clear_line(main, argv, expected, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "weights.txt").write_text("not a checkpoint")
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert expected in err
    assert "Traceback" not in err


def test_unknown_flags_are_argparse_usage_errors(capsys):
    with pytest.raises(SystemExit) as exit_info:
        convert.main(["--source.type=grandtour_bags", "--source.path=x", "--no_such_flag=1"])
    assert exit_info.value.code == 2
    assert "unrecognized arguments: --no_such_flag=1" in capsys.readouterr().err
