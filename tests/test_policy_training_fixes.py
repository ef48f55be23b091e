"""LiMo training aids: the waypoint-step loss term, the smooth time-embedding start, the geometric-slot cap."""

from __future__ import annotations

import pytest
import torch
from limo_policy_helpers import random_batch, tiny_config

from lerobot_limo.modeling_limo import LimoNet, LimoPolicy, smooth_time_embedding_


def _loss(policy, batch):
    policy.zero_grad()
    loss, logs = policy(batch)
    loss.backward()
    return loss.detach(), logs


@pytest.mark.parametrize("weight", [0.0, 2.5])
def test_loss_is_waypoint_mse_plus_weighted_step_mse(weight):
    torch.manual_seed(0)
    policy = LimoPolicy(tiny_config(num_slots=2, dropout=0.0, path_velocity_loss_weight=weight)).train()
    batch = random_batch(policy.config, batch_size=3, num_slots=2)
    loss, logs = _loss(policy, batch)
    with torch.no_grad():
        paths = policy.model(batch["observation.images.front"][:, None], batch["observation.goal"])
    target = batch["action"]
    steps = torch.diff(paths, dim=-2) - torch.diff(target, dim=-2)
    expected = (paths - target).square().mean() + weight * steps.square().mean()
    torch.testing.assert_close(loss, expected, atol=1e-6, rtol=1e-5)
    assert ("loss_velocity" in logs) == (weight > 0)
    # The logged per-source loss stays the waypoint L2, comparable across weights.
    teleop = batch["observation.goal_source"] == 0
    per_slot = (paths - target).square().mean(dim=(-1, -2))
    assert logs["loss_teleop"] == pytest.approx(per_slot[teleop].mean().item(), rel=1e-5)


def test_step_term_penalises_jitter_more_than_an_offset_of_equal_waypoint_error():
    # Same waypoint MSE: a constant offset keeps the steps right, an alternating jitter gets them all wrong.
    torch.manual_seed(0)
    policy = LimoPolicy(tiny_config(num_slots=1, dropout=0.0, path_velocity_loss_weight=1.0))
    batch = random_batch(policy.config, batch_size=1, num_slots=1)
    with torch.no_grad():
        pred = policy.model(batch["observation.images.front"][:, None], batch["observation.goal"])
    sign = (torch.arange(50) % 2 * 2 - 1).float()[None, None, :, None]
    losses = {}
    for name, target in {"offset": pred + 0.1, "jitter": pred + 0.1 * sign}.items():
        losses[name], _ = policy({**batch, "action": target})
    assert losses["jitter"] > 2 * losses["offset"]


def test_smooth_time_embedding_neighbours_are_similar_yet_distinct():
    weight = smooth_time_embedding_(torch.empty(50, 64))
    unit = torch.nn.functional.normalize(weight, dim=-1)
    cos = unit @ unit.T
    neighbours = cos.diagonal(offset=1)
    far = cos.diagonal(offset=25)
    assert neighbours.min() > far.max()
    assert neighbours.max() < 1 - 1e-3  # every waypoint keeps its own query
    # A fresh network starts from it; a checkpoint still overwrites it (it is an ordinary parameter).
    net = LimoNet(tiny_config())
    torch.testing.assert_close(net.time_embed.weight, smooth_time_embedding_(torch.empty(50, 32)))
    assert net.time_embed.weight.requires_grad


def test_geometric_goal_cap_supervises_only_the_first_k_geometric_slots():
    torch.manual_seed(0)
    capped = LimoPolicy(tiny_config(num_slots=5, dropout=0.0, train_geometric_goals_per_frame=2)).train()
    batch = random_batch(capped.config, batch_size=3, num_slots=5)
    batch["observation.goal_source"][:] = torch.tensor([0, 1, 1, 1, 1])
    batch["observation.goal_source"][1] = torch.tensor([0, 1, -1, 1, 1])  # an empty slot does not count
    loss, logs = _loss(capped, batch)
    assert logs["supervised_slots_per_frame"] == 3.0
    # Slots beyond the cap do not matter at all.
    scrambled = {k: v.clone() for k, v in batch.items()}
    scrambled["action"][0, 3:] = float("nan")
    scrambled["action"][1, 4] = float("nan")
    scrambled["observation.goal"][2, 3:] = 1e3
    loss2, _ = _loss(capped, scrambled)
    torch.testing.assert_close(loss, loss2)
    # Without the cap all geometric slots train.
    full = LimoPolicy(tiny_config(num_slots=5, dropout=0.0))
    full.load_state_dict(capped.state_dict())
    _, logs = _loss(full.train(), batch)
    assert logs["supervised_slots_per_frame"] == pytest.approx((5 + 4 + 5) / 3)


def test_bad_training_aid_values_are_refused():
    with pytest.raises(ValueError, match="path_velocity_loss_weight"):
        tiny_config(path_velocity_loss_weight=-1.0)
    with pytest.raises(ValueError, match="train_geometric_goals_per_frame"):
        tiny_config(train_geometric_goals_per_frame=-2)


def test_detour_weight_counts_the_slots_whose_label_leaves_the_straight_line_more():
    torch.manual_seed(0)
    policy = LimoPolicy(tiny_config(num_slots=2, dropout=0.0, path_velocity_loss_weight=0.0))
    batch = random_batch(policy.config, batch_size=2, num_slots=2)
    batch["observation.goal_source"] = torch.tensor([[0, 1], [0, 1]])
    t = torch.linspace(0.02, 1, 50)
    straight = torch.stack([4 * t, 0.1 * t, torch.zeros(50)], dim=-1)  # 0.1 m off at most: no detour
    detour = torch.stack([4 * t, 0.8 * torch.sin(torch.pi * t), torch.zeros(50)], dim=-1)  # 0.8 m off
    batch["observation.goal"] = torch.tensor([[4.0, 0, 0]]).expand(2, 2, 3).clone()
    batch["action"] = torch.stack([torch.stack([straight, detour]), torch.stack([straight, straight])])
    with torch.no_grad():
        paths = policy.model(batch["observation.images.front"][:, None], batch["observation.goal"])
    per_slot = (paths - batch["action"]).square().mean(dim=(-1, -2))
    plain, _ = policy(batch)
    torch.testing.assert_close(plain, per_slot.mean())  # weight 0: the paper's mean over slots
    policy.config.detour_loss_weight = 3.0
    weighted, logs = policy(batch)
    weights = torch.tensor([[1.0, 4.0], [1.0, 1.0]])  # only frame 0's second label detours
    torch.testing.assert_close(weighted, (weights * per_slot).sum() / weights.sum())
    assert logs["detour_slot_share"] == pytest.approx(0.25)
    per_frame, _ = policy(batch, reduction="none")
    torch.testing.assert_close(per_frame, (weights * per_slot).sum(1) / weights.sum(1))
    with pytest.raises(ValueError, match="detour_loss_weight must be >= 0"):
        tiny_config(detour_loss_weight=-1.0)
    with pytest.raises(ValueError, match="detour_threshold_m must be > 0"):
        tiny_config(detour_threshold_m=0.0)
