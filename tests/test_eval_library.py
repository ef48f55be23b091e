"""The evaluation library on a hand-made in-memory dataset: the oracle filter, goal sets, results.json,
plug-in callables, determinism, and clear errors."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from eval_testing import FakeLimoDataset

from lerobot_limo import dataset_schema as schema
from lerobot_limo.evaluation import (
    EvalConfig,
    EvaluationSetError,
    Method,
    UnknownMethodError,
    evaluate,
    format_table,
    results_json,
    straight_line_paths,
    write_results,
)
from lerobot_limo.planning import PlannerConfig
from lerobot_limo.planning.scenes import add_box, flat_map

SMALL_PLANNER = PlannerConfig(population_size=128, num_iterations=8, num_headings=8)
RING_GOAL = (2.8, 1.8)  # inside a closed 2 x 2 m ring of 1 m walls: no path reaches it


def _ring_map() -> np.ndarray:
    z = flat_map()
    add_box(z, (1.8, 3.8), (0.8, 1.0), 1.0)
    add_box(z, (1.8, 3.8), (2.6, 2.8), 1.0)
    add_box(z, (1.8, 2.0), (0.8, 2.8), 1.0)
    add_box(z, (3.6, 3.8), (0.8, 2.8), 1.0)
    return z


def _frame(episode: int, goals: list, sources: list, elevation: np.ndarray) -> dict:
    goals = np.asarray(goals, dtype=np.float32)
    labels = straight_line_paths(torch.from_numpy(goals)).numpy()
    return {"episode": episode, "goals": goals, "sources": sources, "labels": labels, "elevation": elevation}


def _dataset(**kwargs) -> FakeLimoDataset:
    return FakeLimoDataset(
        [
            _frame(0, [[2.0, 0.0, 0.0], [*RING_GOAL, 0.0], [0.0, 0.0, 0.0]], [0, 1, -1], _ring_map()),
            _frame(0, [[1.5, 0.5, 0.0], [2.5, -0.6, 0.0], [2.5, 0.8, 0.0]], [0, 1, 1], flat_map()),
            _frame(1, [[2.5, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]], [0, -1, -1], flat_map()),
        ],
        **kwargs,
    )


def _config(**kwargs) -> EvalConfig:
    return EvalConfig(planner=SMALL_PLANNER, progress=False, gallery_frames=2, **kwargs)


@pytest.fixture(scope="module")
def results():
    return evaluate(_dataset(), ["straight_line", "recorded", "planner"], _config(batch_size=2))


def test_oracle_filter_drops_the_unreachable_goal_and_counts_it(results):
    rec = results.records
    assert len(rec.source) == 6  # every used slot, the empty ones left out
    ring = (rec.index == 0) & (rec.slot == 1)
    assert not rec.kept[ring].any() and rec.oracle_final_m[ring][0] > 1.0
    assert rec.kept[~ring].all()
    d_tel, d_aug = results.goal_sets["d_tel"], results.goal_sets["d_aug"]
    assert (d_tel.num_goals_before_filter, d_tel.num_goals, d_tel.excluded) == (3, 3, 0)
    assert (d_aug.num_goals_before_filter, d_aug.num_goals, d_aug.excluded) == (6, 5, 1)
    assert "D_AUG goals: 5 of 6 goals reached by the oracle" in format_table(results)


def test_goal_sets_methods_and_recorded_on_teleop_goals_only(results):
    d_tel, d_aug = results.goal_sets["d_tel"], results.goal_sets["d_aug"]
    assert set(d_tel.methods) == {"straight_line", "recorded", "planner"}
    assert set(d_aug.methods) == {"straight_line", "planner"}  # no recorded paths for planner goals
    # Open flat ground: the straight line (= the recorded path here) reaches every goal, SPL 100.
    for m in (d_tel.methods["straight_line"], d_tel.methods["recorded"], d_aug.methods["straight_line"]):
        assert (m.collision, m.success, m.n) == (0.0, 100.0, m.n)
        assert m.spl == pytest.approx(100.0, abs=0.5)
    assert d_aug.methods["straight_line"].n == 5
    planner = d_aug.methods["planner"]
    # Kept goals are the ones the oracle ends near, so only a collision can fail it.
    assert planner.success + planner.collision == pytest.approx(100.0)
    table = format_table(results).splitlines()
    recorded_row = next(line for line in table if line.startswith("| recorded paths"))
    assert recorded_row.rstrip().endswith("| - |")


def test_results_json_layout(results, tmp_path, monkeypatch):
    import matplotlib

    def no_backend_switch(*args, **kwargs):
        raise AssertionError("the evaluation plots chose a process-wide matplotlib backend")

    monkeypatch.setattr(matplotlib, "use", no_backend_switch)  # a library call leaves the caller's backend
    doc = results_json(results)
    for key in ("d_tel", "d_aug"):
        for method, entry in doc[key].items():
            assert method in {"straight_line", "recorded", "planner"}
            assert {"collision", "success", "spl", "n"} <= set(entry)
            assert all(0.0 <= entry[k] <= 100.0 for k in ("collision", "success", "spl"))
            assert isinstance(entry["n"], int)
    assert doc["d_tel"]["recorded"]["n"] == 3 and "recorded" not in doc["d_aug"]
    assert doc["goals"]["d_aug"]["excluded_by_oracle"] == 1
    assert set(doc["throughput"]) == {"straight_line", "recorded", "planner"}
    files = write_results(results, tmp_path / "out")
    assert json.loads(files["json"].read_text())["d_tel"] == doc["d_tel"]
    assert "| straight line (<= 5 m) |" in files["markdown"].read_text()
    for name in ("distance_plot", "gallery"):
        assert files[name].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_deterministic_for_a_seed_and_independent_of_the_batch_size(results):
    again = evaluate(_dataset(), ["straight_line", "recorded", "planner"], _config(batch_size=3))
    assert results_json(again)["d_aug"] == results_json(results)["d_aug"]
    assert np.array_equal(again.records.oracle_final_m, results.records.oracle_final_m)


def test_any_callable_plugs_in_and_sees_whole_goal_sets():
    seen = []

    def stand_still(batch):
        seen.append(tuple(batch.goals.shape))
        return torch.zeros(*batch.goals.shape[:2], schema.NUM_WAYPOINTS, 3)

    out = evaluate(
        _dataset(),
        [stand_still, Method("halfway", lambda b: straight_line_paths(b.goals * 0.5), label="half way")],
        _config(batch_size=2),
    )
    assert seen == [(2, 3, 3), (1, 3, 3)]  # one call per batch with every slot of its frames
    d_tel = out.goal_sets["d_tel"].methods
    assert d_tel["stand_still"].success == 0.0  # teleop goals are 1.5-2.5 m away
    assert d_tel["halfway"].success > 0.0
    assert "| half way |" in format_table(out)


def test_clear_errors(tmp_path):
    cases = [
        (lambda: evaluate(_dataset(with_elevation=False), ["straight_line"], _config()), "elevation"),
        (lambda: evaluate(_dataset(), ["straight_line"], _config(episodes=[0, 5])), "episodes [5]"),
        (lambda: evaluate(_dataset(), ["straight_line"], _config(split="test")), "--episodes"),
        (lambda: evaluate(_dataset(), ["teleport"], _config()), "unknown method 'teleport'"),
        (lambda: evaluate(_dataset(), ["policy"], _config()), "--policy.path"),
    ]
    for call, message in cases:
        with pytest.raises(
            (EvaluationSetError, UnknownMethodError, ValueError), match=message.replace("[", r"\[")
        ):
            call()
