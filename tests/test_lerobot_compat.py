"""lerobot_limo/lerobot_compat.py: the installed LeRobot still has what the plugin relies on, or a test says
which function changed."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

import pytest

from lerobot_limo import lerobot_compat
from lerobot_limo.lerobot_compat import Reliance, lerobot_problems, with_module_steps

ROOT = Path(__file__).resolve().parents[1]


def test_installed_lerobot_matches_what_the_plugin_relies_on():
    problems = lerobot_problems()
    assert not problems, "the installed LeRobot does not match lerobot_limo/lerobot_compat.py:\n" + "\n".join(
        problems
    )


def test_the_supported_range_is_pyprojects():
    dependencies = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    lerobot = [d for d in dependencies if re.match(r"lerobot(\[|\s|>|<|=|$)", d)]
    assert len(lerobot) == 1, dependencies
    assert lerobot[0].endswith(lerobot_compat.LEROBOT_REQUIREMENT), (
        lerobot[0],
        lerobot_compat.LEROBOT_REQUIREMENT,
    )


def test_each_mismatch_names_the_function(monkeypatch):
    """A LeRobot that renamed a step, changed a signature, lost a method or a function reports each, by name."""
    from lerobot.datasets import aggregate

    def aggregate_datasets_v2(repo_ids, aggr_repo_id, roots=None, aggr_root=None):  # calls no aggregate_data
        return None

    monkeypatch.setattr(aggregate, "aggregate_datasets", aggregate_datasets_v2)
    monkeypatch.setattr(
        lerobot_compat,
        "RELIANCES",
        (
            *lerobot_compat.RELIANCES,
            Reliance("lerobot.datasets.io_utils:no_such_function", why="a test"),
            Reliance(
                "lerobot.datasets.video_utils:StreamingVideoEncoder", attributes=("pause",), why="a test"
            ),
            Reliance("lerobot.datasets.utils:DatasetInfo", fields=("fps", "shards_per_chunk"), why="a test"),
        ),
    )
    problems = "\n".join(lerobot_problems())
    assert "lerobot.datasets.aggregate.aggregate_datasets" in problems
    assert "no longer calls ['aggregate_data']" in problems
    assert "takes ['repo_ids', 'aggr_repo_id', 'roots', 'aggr_root'], expected" in problems
    assert "lerobot.datasets.io_utils.no_such_function" in problems and "is gone" in problems
    assert "StreamingVideoEncoder" in problems and "has no ['pause']" in problems
    assert "DatasetInfo" in problems and "has no field(s) ['shards_per_chunk']" in problems
    with pytest.raises(ImportError, match="aggregate_datasets"):
        lerobot_compat.require_compatible_lerobot()


def test_another_lerobot_version_is_reported(monkeypatch):
    import importlib.metadata

    real = importlib.metadata.version
    monkeypatch.setattr(
        importlib.metadata, "version", lambda name: "0.7.0" if name == "lerobot" else real(name)
    )
    assert any("lerobot 0.7.0 is installed" in p for p in lerobot_problems())


def test_with_module_steps_runs_lerobots_code_with_the_named_steps_only():
    from lerobot.datasets.dataset_writer import DatasetWriter

    with pytest.raises(
        ImportError, match=r"DatasetWriter\.save_episode no longer refers to \['renamed_helper'\]"
    ):
        with_module_steps(DatasetWriter.save_episode, renamed_helper=len)

    def outer(values):
        return len(values) + 1

    bound = with_module_steps(outer, len=lambda values: 10)
    assert bound.__code__ is outer.__code__
    assert (bound([1, 2]), outer([1, 2])) == (11, 3)  # the original is unchanged
