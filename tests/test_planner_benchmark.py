"""benchmarks/planner.py runs at any number of goals per frame and reports what it planned."""

from __future__ import annotations

import json
import sys

import pytest
from benchmark_testing import benchmark_module


@pytest.mark.parametrize("goals_per_frame", [1, 2])
def test_planner_benchmark_runs_at_any_goals_per_frame(tmp_path, monkeypatch, goals_per_frame):
    # One goal per frame once failed in the warm-up (two goals of two frames against one map).
    out = tmp_path / "planner.json"
    argv = ["planner.py", "--frames", "2", "--goals-per-frame", str(goals_per_frame), "--exact-frames", "0"]
    monkeypatch.setattr(sys, "argv", [*argv, "--repeats", "1", "--threads", "1", "--json", str(out)])
    with benchmark_module("planner") as planner:
        planner.main()
    report = json.loads(out.read_text())
    assert report["goals_per_frame"] == goals_per_frame
    assert report["fast"]["num_problems"] == 2 * goals_per_frame
    assert report["fast"]["plans_per_s_median"] > 0
