"""The converters' bad-input contract (README "Bad-input contract"), on ROS 1, ROS 2 sqlite3 and mcap bags.

Each item: bad input is an error naming what is wrong, or is dropped and counted in the summary; nothing is
silently wrong or lost, and no command deletes anything it did not write.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from bad_input_testing import FORMATS, convert_args, mapping, write_bag, write_yaml

from lerobot_limo.cli import convert as cli

REPO_ROOT = Path(__file__).resolve().parents[1]


def _convert(capsys, source, topics, root, *more):
    code = cli.main(convert_args(source, topics, root, *more))
    out = capsys.readouterr()
    return code, out.out, out.err


def _no_partial(root: Path) -> None:
    assert not (root.parent / f".{root.name}.partial").exists()
    assert not (root.parent / f".{root.name}.old").exists()


# ---- --overwrite=true replaces only what limo-convert writes


@pytest.mark.parametrize("fmt", FORMATS)
def test_overwrite_refuses_a_folder_that_is_not_a_dataset(tmp_path, capsys, fmt):
    bag = write_bag(tmp_path / "bags", fmt)
    topics = write_yaml(tmp_path / "topics.yaml", mapping())
    thesis = tmp_path / "thesis"
    thesis.mkdir()
    (thesis / "chapter1.tex").write_text("precious")
    code, _, err = _convert(capsys, bag, topics, thesis, "--overwrite=true")
    assert code == 1
    assert str(thesis) in err and "refusing to delete" in err
    assert (thesis / "chapter1.tex").read_text() == "precious"
    _no_partial(thesis)
    # An empty folder and an existing dataset are replaced.
    empty = tmp_path / "empty"
    empty.mkdir()
    assert _convert(capsys, bag, topics, empty, "--overwrite=true")[0] == 0
    assert (empty / "meta/info.json").is_file() and (empty / "meta/limo.json").is_file()
    assert _convert(capsys, bag, topics, empty, "--overwrite=true")[0] == 0
    _no_partial(empty)
    # A plain file is refused too.
    paper = tmp_path / "paper.pdf"
    paper.write_bytes(b"%PDF")
    code, _, err = _convert(capsys, bag, topics, paper, "--overwrite=true")
    assert code == 1 and "paper.pdf" in err and paper.read_bytes() == b"%PDF"


# ---- termination signals leave no partial folder and the old dataset intact

_SIGNAL_SCRIPT = textwrap.dedent(
    """
    import sys, time
    import numpy as np
    from lerobot_limo.cli import convert as cli

    def blocking_labeller(cfg):
        def label_frame(elevation, rng):
            print("LABELLING", flush=True)  # the partial dataset exists now
            time.sleep(120)
            n = len(elevation)
            return np.zeros((n, 1, 3), np.float32), np.zeros((n, 1, 50, 3), np.float32)
        return label_frame

    cli.make_labeller = blocking_labeller
    sys.exit(cli.main(sys.argv[1:]))
    """
)


@pytest.mark.parametrize(("fmt", "signame"), [("ros1", "SIGTERM"), ("sqlite3", "SIGHUP"), ("mcap", "SIGINT")])
def test_termination_signal_leaves_no_partial_folder(tmp_path, capsys, fmt, signame):
    bag = write_bag(tmp_path / "bags", fmt)
    topics = write_yaml(tmp_path / "topics.yaml", mapping())
    root = tmp_path / "ds"
    assert _convert(capsys, bag, topics, root)[0] == 0
    info_before = (root / "meta/info.json").read_text()
    files_before = sorted(str(p.relative_to(root)) for p in root.rglob("*"))
    args = convert_args(bag, topics, root, "--overwrite=true", "--geometric.goals_per_frame=1")
    env = {**os.environ, "PYTHONPATH": str(REPO_ROOT), "HF_HUB_OFFLINE": "1"}
    proc = subprocess.Popen(
        [sys.executable, "-c", _SIGNAL_SCRIPT, *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        cwd=tmp_path,
    )
    try:
        deadline = time.monotonic() + 120
        line = ""
        while "LABELLING" not in line and time.monotonic() < deadline and proc.poll() is None:
            line = proc.stdout.readline()
        assert "LABELLING" in line, proc.stderr.read()
        assert (tmp_path / ".ds.partial").is_dir()
        proc.send_signal(getattr(signal, signame))
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    signum = getattr(signal, signame)
    if signame == "SIGINT":
        assert proc.returncode != 0
    else:
        assert proc.returncode == 128 + signum, err
        assert f"interrupted by {signame}" in err
    _no_partial(root)
    assert (root / "meta/info.json").read_text() == info_before
    assert sorted(str(p.relative_to(root)) for p in root.rglob("*")) == files_before
    assert json.loads(info_before)["total_frames"] > 0
