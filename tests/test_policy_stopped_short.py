"""`--policy.stopped_short_labels`: geometric labels that end short of a goal they could have reached."""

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
    """One frame, five slots: teleop stopping short, a geometric label reaching its 3 m goal, one stopping
    1.5 m short of its 3 m goal (flagged), one stopping short of a 6 m goal (out of range: kept), an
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


def test_only_in_range_geometric_labels_that_end_short_are_flagged():
    policy = _policy(stopped_short_labels="drop")
    batch = _batch(policy.config)
    flagged = policy._stopped_short(
        batch["observation.goal"],
        batch["observation.goal_source"],
        torch.nan_to_num(batch["action"]),
        torch.tensor([[True, True, True, True, False]]),
    )
    assert flagged.tolist() == [[False, False, True, False, False]]
    _, logs = policy.forward(batch)
    assert logs["stopped_short_share"] == pytest.approx(1 / 3)  # one of the three geometric labels


def test_drop_leaves_the_flagged_slot_out_of_the_loss():
    dropped = _policy(stopped_short_labels="drop")
    kept = _policy()  # the paper's training: every plan
    batch = _batch(kept.config)
    loss_drop, logs_drop = dropped.forward(batch)
    _, logs_keep = kept.forward(batch)
    assert logs_keep["supervised_slots_per_frame"] == 4
    assert logs_drop["supervised_slots_per_frame"] == 3
    assert "stopped_short_share" not in logs_keep

    # The same loss as the paper's training on the batch without that slot.
    without = {k: v.clone() for k, v in batch.items()}
    without["observation.goal_source"][0, 2] = SOURCE_EMPTY
    loss_without, _ = kept.forward(without)
    assert torch.isfinite(loss_drop)
    torch.testing.assert_close(loss_drop, loss_without)


def test_relabel_gives_the_flagged_slot_its_labels_last_pose_as_goal():
    relabelled = _policy(stopped_short_labels="relabel")
    kept = _policy()
    batch = _batch(kept.config)
    loss_relabel, logs = relabelled.forward(batch)
    assert logs["supervised_slots_per_frame"] == 4  # nothing dropped

    hindsight = {k: v.clone() for k, v in batch.items()}
    hindsight["observation.goal"][0, 2] = batch["action"][0, 2, -1]
    loss_hindsight, _ = kept.forward(hindsight)
    torch.testing.assert_close(loss_relabel, loss_hindsight)
    # and it is not the paper's loss on the original goal
    loss_keep, _ = kept.forward(batch)
    assert not torch.allclose(loss_relabel, loss_keep)


@pytest.mark.parametrize(
    "overrides, match",
    [
        ({"stopped_short_labels": "filter"}, "stopped_short_labels must be one of"),
        ({"stopped_short_radius_m": 0.0}, "stopped_short_radius_m must be > 0"),
        ({"stopped_short_goal_range_m": float("nan")}, "stopped_short_goal_range_m must be > 0"),
    ],
)
def test_bad_values_are_refused(overrides, match):
    with pytest.raises(ValueError, match=match):
        tiny_config(**overrides)
