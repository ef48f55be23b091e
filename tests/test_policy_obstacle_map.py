"""LimoConfig.obstacle_map_loss_weight: the auxiliary head that predicts the obstacles ahead of the robot from
the image tokens, its targets (lerobot_limo/obstacle_loss.py ObstacleMapTarget) and its place in
LimoPolicy.forward (a term on top of the paper's L2, no head at all by default)."""

from __future__ import annotations

import pytest
import torch
from limo_policy_helpers import fit_on_batch, random_batch, tiny_config
from test_policy_obstacle_loss import box_map

from lerobot_limo.modeling_limo import LimoPolicy
from lerobot_limo.obstacle_loss import ObstacleMapTarget


def test_targets_mark_the_coarse_cells_of_a_box_ahead_and_nothing_behind_the_robot():
    elevation = box_map(2)  # box at x 1.8..2.2 m, y -0.2..0.2 m
    elevation[1] = 0
    elevation[1, 40:50, 90:110] = 0.6  # a box at x = -2.4..-2 m: behind the robot, outside the grid
    targets = ObstacleMapTarget(block=10)(elevation)  # 0.4 m cells over x 0..4 m, y -4..4 m
    assert targets.shape == (2, 10, 20) and targets.dtype == torch.float32
    # The box's cells at 0.4 m: rows x 1.6..2.4 m (4, 5), columns y -0.4..0.4 m (9, 10), with the
    # planner's obstacle cells reaching a cell or two past its edges.
    occupied = {tuple(ij) for ij in targets[0].nonzero().tolist()}
    assert {(4, 9), (4, 10), (5, 9), (5, 10)} <= occupied
    assert all(3 <= i <= 6 and 8 <= j <= 11 for i, j in occupied)
    assert targets[1].sum() == 0


def test_policy_without_the_weight_has_no_head_and_with_it_adds_the_term():
    batch = random_batch(tiny_config(), 2, 4)
    batch["observation.elevation"] = box_map(2)
    torch.manual_seed(0)
    plain = LimoPolicy(tiny_config())
    torch.manual_seed(0)
    with_head = LimoPolicy(tiny_config(obstacle_map_loss_weight=2.0))
    assert plain.model.obstacle_head is None
    assert not any(k.startswith("model.obstacle_head") for k in plain.state_dict())
    assert any(k.startswith("model.obstacle_head") for k in with_head.state_dict())
    # The head adds parameters only: the network the paths come from is the same.
    with_head.model.obstacle_head, head = None, with_head.model.obstacle_head
    assert with_head.load_state_dict(plain.state_dict(), strict=True)
    with_head.model.obstacle_head = head
    plain.eval(), with_head.eval()
    loss_plain, logs_plain = plain.forward(batch)
    loss, logs = with_head.forward(batch)
    assert "loss_obstacle_map" not in logs_plain and logs["loss_obstacle_map"] > 0
    assert loss.item() == pytest.approx(loss_plain.item() + 2.0 * logs["loss_obstacle_map"], rel=1e-5)
    per_frame, _ = with_head.forward(batch, reduction="none")
    assert per_frame.shape == (2,)
    del batch["observation.elevation"]
    with pytest.raises(ValueError, match="obstacle_map_loss_weight=2.0 needs the elevation maps"):
        with_head.forward(batch)


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"obstacle_map_loss_weight": -1.0}, "obstacle_map_loss_weight must be >= 0"),
        ({"obstacle_map_loss_weight": float("nan")}, "obstacle_map_loss_weight must be >= 0"),
        ({"obstacle_map_cell_m": 0.3}, r"obstacle_map_cell_m=0.3 must be a whole number of .* 0.04 m cells"),
        ({"obstacle_map_cell_m": 0.0}, "obstacle_map_cell_m=0.0"),
    ],
)
def test_bad_obstacle_map_settings_are_refused(overrides, message):
    with pytest.raises(ValueError, match=message):
        tiny_config(**overrides)


def test_training_teaches_the_head_which_image_has_the_box_and_the_checkpoint_keeps_it(tmp_path):
    """Two frames, one image with a box ahead in its map and one without: a few steps teach the head to
    tell them apart from the image alone, and the head's weights survive save_pretrained."""
    torch.manual_seed(0)
    config = tiny_config(num_slots=1, obstacle_map_loss_weight=1.0)
    policy = LimoPolicy(config)
    batch = random_batch(config, 2, 1)
    batch["observation.elevation"] = box_map(2)
    batch["observation.elevation"][1] = 0
    batch["observation.goal_source"] = torch.zeros(2, 1, dtype=torch.long)
    fit_on_batch(policy, batch, 40)
    policy.eval()
    images = batch["observation.images.front"][:, None]
    with torch.no_grad():
        probability = policy.model.obstacle_head(policy.model.encode(images)).sigmoid()
    box_cells = probability[:, 4:6, 9:11].mean(dim=(1, 2))
    assert box_cells[0] > 0.5 > box_cells[1], box_cells.tolist()
    policy.save_pretrained(tmp_path)
    loaded = LimoPolicy.from_pretrained(tmp_path)
    assert loaded.config.obstacle_map_loss_weight == 1.0
    with torch.no_grad():
        again = loaded.model.obstacle_head(loaded.model.encode(images)).sigmoid()
    torch.testing.assert_close(again, probability)
