"""benchmarks/goal_outcomes.py: each goal's outcome (reached, collided, short of the goal) by distance."""

from __future__ import annotations

import numpy as np
import pytest
from benchmark_testing import benchmark_module


@pytest.fixture(scope="module")
def go():
    with benchmark_module("goal_outcomes") as module:
        yield module


def test_outcomes_and_their_share_per_distance_bin(go):
    success = np.array([True, False, False, True, False, False])
    collided = np.array([False, True, False, False, False, True])
    outcome = go.outcomes(success, collided)
    assert outcome.tolist() == [0, 1, 2, 0, 2, 1]
    shortest = np.array([1.0, 1.5, 2.5, 4.5, 5.0, 9.0])
    chosen = np.array([True, True, True, True, True, False])  # the 9 m goal is not scored
    rows = go.outcome_table(outcome, shortest, chosen, bins=(0.0, 2.0, 4.0, 6.0))
    assert [r["goals"] for r in rows] == [2, 1, 2]
    assert rows[0]["reached_pct"] == 50 and rows[0]["collided_pct"] == 50 and rows[0]["short_pct"] == 0
    assert rows[1]["short_pct"] == 100
    assert rows[2]["reached_pct"] == 50 and rows[2]["short_pct"] == 50
    empty = go.outcome_table(outcome, shortest, np.zeros(6, bool), bins=(0.0, 2.0))
    assert empty == [
        {"bin_m": [0.0, 2.0], "goals": 0, "reached_pct": 0.0, "collided_pct": 0.0, "short_pct": 0.0}
    ]


def test_a_run_without_the_training_stage_is_one_clear_error(go, tmp_path):
    with pytest.raises(SystemExit, match="train_k3/stage.json not found; expected a finished paper_effect"):
        go.main(["--run_dir", str(tmp_path), "--seed", "0"])
