"""`--policy.stopped_short_labels`: labels that end short of a goal they could have reached."""

from __future__ import annotations

import pytest
import torch
from limo_policy_helpers import random_batch, tiny_config

from lerobot_limo.dataset_schema import SOURCE_EMPTY, SOURCE_GEOMETRIC, SOURCE_TELEOP
from lerobot_limo.modeling_limo import LimoPolicy
from lerobot_limo.se2 import straight_line_path


def _path_to(x: float, y: float) -> torch.Tensor:
    """(50, 3) a straight path from the robot to (x, y)."""
    return straight_line_path(torch.tensor([[x, y, 0.0]]), 50, max_length_m=10.0)[0]


def _batch(config) -> dict[str, torch.Tensor]:
    """One frame, five slots: teleop stopping 2 m short of its 3 m goal, a geometric label reaching its 3 m
    goal, one stopping 1.5 m short of its 3 m goal, one stopping short of a 6 m goal (out of range), an
    empty slot holding NaN."""
    batch = random_batch(config, 1, 5)
    goals = torch.tensor(
        [[3.0, 0.0, 0.0], [3.0, 0.0, 0.0], [0.0, 3.0, 0.0], [6.0, 0.0, 0.0], [0.0, 0.0, 0.0]]
    )
    paths = torch.stack([_path_to(1.0, 0.0), _path_to(3.0, 0.2), _path_to(0.0, 1.5), _path_to(4.5, 0.0)])
    batch["observation.goal"] = goals[None]
    batch["observation.goal_source"] = torch.tensor(
        [[SOURCE_TELEOP, SOURCE_GEOMETRIC, SOURCE_GEOMETRIC, SOURCE_GEOMETRIC, SOURCE_EMPTY]]
    )
    batch["action"] = torch.cat([paths, torch.full((1, 50, 3), float("nan"))])[None]
    return batch


def _policy(**overrides) -> LimoPolicy:
    torch.manual_seed(0)
    policy = LimoPolicy(tiny_config(num_slots=5, **overrides))
    policy.eval()  # no dropout: the losses of two policies are comparable
    return policy


def _flagged(policy, batch, selected=(True, True, True, True, False)) -> list[bool]:
    return policy._stopped_short(
        batch["observation.goal"],
        batch["observation.goal_source"],
        torch.nan_to_num(batch["action"]),
        torch.tensor([selected]),
    )[0].tolist()


def test_only_in_range_labels_of_the_checked_sources_that_end_short_are_flagged():
    policy = _policy(stopped_short_labels="drop")
    batch = _batch(policy.config)
    assert _flagged(policy, batch) == [True, False, True, False, False]
    assert _flagged(policy, batch, (False, True, True, True, False)) == [False, False, True, False, False]
    _, logs = policy.forward(batch)
    assert logs["stopped_short_share"] == pytest.approx(2 / 4)  # of the four supervised labels

    geometric_only = _policy(stopped_short_labels="drop", stopped_short_sources=["geometric"])
    assert _flagged(geometric_only, batch) == [False, False, True, False, False]
    # a range below the 3 m goals flags nothing
    short_range = _policy(stopped_short_labels="drop", stopped_short_goal_range_m=2.5)
    assert _flagged(short_range, batch) == [False] * 5


def test_drop_leaves_the_flagged_slots_out_of_the_loss():
    dropped = _policy(stopped_short_labels="drop")
    kept = _policy()  # the paper's training: every label
    batch = _batch(kept.config)
    loss_drop, logs_drop = dropped.forward(batch)
    _, logs_keep = kept.forward(batch)
    assert logs_keep["supervised_slots_per_frame"] == 4
    assert logs_drop["supervised_slots_per_frame"] == 2
    assert "stopped_short_share" not in logs_keep

    # The same loss as the paper's training on the batch without those slots.
    without = {k: v.clone() for k, v in batch.items()}
    without["observation.goal_source"][0, [0, 2]] = SOURCE_EMPTY
    loss_without, _ = kept.forward(without)
    assert torch.isfinite(loss_drop)
    torch.testing.assert_close(loss_drop, loss_without)


def test_relabel_gives_the_flagged_slots_their_labels_last_pose_as_goal():
    relabelled = _policy(stopped_short_labels="relabel")
    kept = _policy()
    batch = _batch(kept.config)
    loss_relabel, logs = relabelled.forward(batch)
    assert logs["supervised_slots_per_frame"] == 4  # nothing dropped

    hindsight = {k: v.clone() for k, v in batch.items()}
    hindsight["observation.goal"][0, [0, 2]] = batch["action"][0, [0, 2], -1]
    loss_hindsight, _ = kept.forward(hindsight)
    torch.testing.assert_close(loss_relabel, loss_hindsight)
    # and it is not the paper's loss on the original goals
    loss_keep, _ = kept.forward(batch)
    assert not torch.allclose(loss_relabel, loss_keep)


@pytest.mark.parametrize(
    "overrides, match",
    [
        ({"stopped_short_labels": "filter"}, "stopped_short_labels must be one of"),
        ({"stopped_short_radius_m": 0.0}, "stopped_short_radius_m must be > 0"),
        ({"stopped_short_goal_range_m": float("nan")}, "stopped_short_goal_range_m must be > 0"),
        ({"stopped_short_sources": ["operator"]}, "stopped_short_sources=.*expected a non-empty subset"),
    ],
)
def test_bad_values_are_refused(overrides, match):
    with pytest.raises(ValueError, match=match):
        tiny_config(**overrides)
