"""LiMo network, config and loss: sizes of the paper, decoder parity with torch, goal sets, masking."""

from __future__ import annotations

import pytest
import torch
from limo_policy_helpers import random_batch, tiny_config
from torch import nn

from lerobot_limo.configuration_limo import LimoConfig
from lerobot_limo.modeling_limo import LimoNet, LimoPolicy
from lerobot_limo.nn.decoder import WaypointDecoder


def _count(module: nn.Module) -> tuple[int, int]:
    params = list(module.parameters())
    return sum(p.numel() for p in params), sum(p.numel() for p in params if p.requires_grad)


@pytest.fixture(scope="module")
def default_net() -> LimoNet:
    return LimoNet(LimoConfig(pretrained_backbone="", device="cpu"))


def test_default_size_matches_paper(default_net):
    total, trainable = _count(default_net)
    assert abs(total - 31.57e6) / 31.57e6 < 0.005, total
    assert abs(trainable - 9.53e6) / 9.53e6 < 0.005, trainable


def test_only_backbone_layer_norms_are_trainable(default_net):
    norm_params = {
        id(p) for m in default_net.backbone.modules() if isinstance(m, nn.LayerNorm) for p in m.parameters()
    }
    backbone_params = list(default_net.backbone.parameters())
    assert norm_params, "the backbone has no LayerNorm"
    for p in backbone_params:
        assert p.requires_grad == (id(p) in norm_params)
    # 12 blocks x 2 norms + the final norm, weight and bias of width 384.
    assert sum(p.numel() for p in backbone_params if p.requires_grad) == 25 * 2 * 384
    head_params = [p for n, p in default_net.named_parameters() if not n.startswith("backbone.")]
    assert all(p.requires_grad for p in head_params)


def test_side_camera_variant_adds_view_embedding():
    front = LimoNet(tiny_config())
    side = LimoNet(tiny_config(cameras=("front", "left", "right")))
    assert _count(side)[0] - _count(front)[0] == 3 * 32
    assert side.view_embed.weight.shape == (3, 32)


def test_decoder_matches_torch_transformer_decoder():
    torch.manual_seed(0)
    ours = WaypointDecoder(num_layers=2, dim=32, num_heads=4, dim_feedforward=64, dropout=0.1).eval()
    layer = nn.TransformerDecoderLayer(32, 4, 64, dropout=0.1, batch_first=True)
    reference = nn.TransformerDecoder(layer, num_layers=2).eval()
    # Same parameter names and shapes: the state dict loads strictly both ways.
    reference.load_state_dict(ours.state_dict(), strict=True)
    ours.load_state_dict(reference.state_dict(), strict=True)
    queries, memory = torch.randn(3, 5, 7, 32), torch.randn(3, 11, 32)
    out = ours(queries, ours.project_memory(memory))
    for g in range(5):
        expected = reference(tgt=queries[:, g], memory=memory)
        torch.testing.assert_close(out[:, g], expected, atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("cameras", [("front",), ("front", "left", "right")])
def test_goal_set_equals_goals_one_by_one(cameras):
    torch.manual_seed(0)
    policy = LimoPolicy(tiny_config(num_slots=5, cameras=cameras)).eval()
    batch = random_batch(policy.config, batch_size=2, num_slots=5)
    together = policy.predict_action_chunk(batch)
    assert together.shape == (2, 5, 50, 3)
    for g in range(5):
        single = policy.predict_action_chunk({**batch, "observation.goal": batch["observation.goal"][:, g]})
        assert single.shape == (2, 50, 3)
        torch.testing.assert_close(together[:, g], single, atol=1e-5, rtol=1e-5)
    # select_action replans: same observation, same answer, no queue.
    torch.testing.assert_close(policy.select_action(batch), together)


def _loss_and_grads(policy, batch):
    policy.zero_grad()
    loss, logs = policy(batch)
    loss.backward()
    return (
        loss.detach(),
        {n: p.grad.clone() for n, p in policy.named_parameters() if p.grad is not None},
        logs,
    )


def test_empty_slots_do_not_contribute():
    torch.manual_seed(0)
    policy = LimoPolicy(tiny_config(num_slots=4, dropout=0.0, path_velocity_loss_weight=0.0)).train()
    batch = random_batch(policy.config, batch_size=3, num_slots=4)
    batch["observation.goal_source"][:, 2:] = -1
    loss, grads, _ = _loss_and_grads(policy, batch)
    scrambled = {k: v.clone() for k, v in batch.items()}
    scrambled["observation.goal"][:, 2:] = 1e3
    scrambled["action"][:, 2:] = float("nan")
    loss2, grads2, _ = _loss_and_grads(policy, scrambled)
    torch.testing.assert_close(loss, loss2)
    for name, grad in grads.items():
        torch.testing.assert_close(grad, grads2[name], msg=name)
    # Without the step term the loss is the paper's plain MSE of the two valid slots.
    with torch.no_grad():
        paths = policy.model(batch["observation.images.front"][:, None], batch["observation.goal"][:, :2])
    torch.testing.assert_close(loss, (paths - batch["action"][:, :2]).square().mean(), atol=1e-6, rtol=1e-5)


def test_unselected_sources_do_not_contribute():
    torch.manual_seed(0)
    teleop_only = LimoPolicy(
        tiny_config(num_slots=4, dropout=0.0, train_goal_sources=("teleop",), path_velocity_loss_weight=0.0)
    ).train()
    batch = random_batch(teleop_only.config, batch_size=3, num_slots=4)
    batch["observation.goal_source"][:] = 1
    batch["observation.goal_source"][:, 0] = 0
    loss, _, logs = _loss_and_grads(teleop_only, batch)
    assert "loss_geometric" not in logs and logs["supervised_slots_per_frame"] == 1.0
    with torch.no_grad():
        paths = teleop_only.model(
            batch["observation.images.front"][:, None], batch["observation.goal"][:, :1]
        )
    torch.testing.assert_close(loss, (paths - batch["action"][:, :1]).square().mean(), atol=1e-6, rtol=1e-5)
    # D_AUG on the same frames supervises all four slots and logs both sources.
    both = LimoPolicy(tiny_config(num_slots=4, dropout=0.0))
    both.load_state_dict(teleop_only.state_dict())
    _, _, logs = _loss_and_grads(both.train(), batch)
    assert logs["supervised_slots_per_frame"] == 4.0 and {"loss_teleop", "loss_geometric"} <= logs.keys()
    assert logs["final_waypoint_error_m"] > 0


def test_one_slot_dataset_with_scalar_goal_source():
    # LeRobot returns a (1,)-shaped feature as a scalar per frame: a teleop-only dataset batches
    # observation.goal_source as (B,) while observation.goal is (B, 1, 3).
    policy = LimoPolicy(tiny_config(num_slots=1, dropout=0.0)).train()
    batch = random_batch(policy.config, batch_size=3, num_slots=1)
    loss, _, logs = _loss_and_grads(policy, batch)
    squeezed = {**batch, "observation.goal_source": batch["observation.goal_source"].reshape(3)}
    loss_squeezed, _, logs_squeezed = _loss_and_grads(policy, squeezed)
    torch.testing.assert_close(loss, loss_squeezed)
    assert logs_squeezed["supervised_slots_per_frame"] == logs["supervised_slots_per_frame"] == 1.0


def test_per_frame_reduction_and_no_supervised_slot():
    policy = LimoPolicy(tiny_config(num_slots=3, dropout=0.0)).train()
    batch = random_batch(policy.config, batch_size=2, num_slots=3)
    per_frame, _ = policy(batch, reduction="none")
    assert per_frame.shape == (2,)
    batch["observation.goal_source"][:] = -1
    loss, logs = policy(batch)
    loss.backward()  # a batch without supervision is a zero loss, not an error
    assert loss.item() == 0.0 and logs["supervised_slots_per_frame"] == 0.0


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"cameras": ("front", "left")}, "cameras"),
        ({"image_size": (300, 476)}, "multiples"),
        ({"image_normalization": "zscore"}, "image_normalization"),
        ({"train_goal_sources": ("teleop", "planner")}, "train_goal_sources"),
        ({"train_goal_sources": ()}, "train_goal_sources"),
        ({"n_heads": 5}, "n_heads"),
        ({"dropout": 1.5}, "dropout"),
        ({"normalization_mapping": {"ACTION": "MEAN_STD"}}, "raw units"),
        ({"path_prior": "spline"}, "path_prior"),
        ({"path_prior_max_length_m": float("nan")}, "path_prior_max_length_m"),
    ],
)
def test_config_rejects_bad_values(overrides, message):
    with pytest.raises(ValueError, match=message):
        tiny_config(**overrides)


def test_validate_features_names_missing_inputs():
    config = tiny_config(cameras=("front", "left", "right"))
    config.input_features.pop("observation.images.left")
    with pytest.raises(ValueError, match="observation.images.left"):
        LimoPolicy(config)
    config = tiny_config()
    config.output_features["action"].shape = (4, 20, 3)
    with pytest.raises(ValueError, match="num_waypoints"):
        LimoPolicy(config)


def test_presets_are_adamw_one_cycle():
    config = tiny_config()
    optimizer = config.get_optimizer_preset().build(LimoPolicy(config).get_optim_params())
    scheduler = config.get_scheduler_preset().build(optimizer, num_training_steps=100)
    assert isinstance(optimizer, torch.optim.AdamW)
    assert optimizer.param_groups[0]["lr"] == pytest.approx(1e-4 / 100)
    lrs = []
    for _ in range(99):
        optimizer.step()
        scheduler.step()
        lrs.append(optimizer.param_groups[0]["lr"])
    assert max(lrs) == pytest.approx(1e-4, rel=1e-3) and lrs[-1] < 1e-8


def test_pretrained_backbone_is_loaded_and_checked(tmp_path):
    from transformers import Dinov2Model

    from lerobot_limo.nn.backbone import dinov2_config_from_limo

    config = tiny_config()
    saved = Dinov2Model(dinov2_config_from_limo(config))
    saved.save_pretrained(tmp_path / "dino")
    net = LimoNet(tiny_config(pretrained_backbone=str(tmp_path / "dino")))
    for name, tensor in saved.state_dict().items():
        torch.testing.assert_close(net.backbone.dinov2.state_dict()[name], tensor, msg=name)
    with pytest.raises(ValueError, match="backbone_hidden_size=32"):
        LimoNet(tiny_config(pretrained_backbone=str(tmp_path / "dino"), backbone_hidden_size=64))


def test_help_text_of_every_field_is_printable():
    # draccus builds `lerobot-train --help` from the docstrings around each field; a stray "%" in what it
    # picks up crashes argparse's help formatting.
    import dataclasses

    from draccus.wrappers.docstring import get_attribute_docstring

    from lerobot_limo.configuration_limo import OneCycleSchedulerConfig

    for cls in (LimoConfig, OneCycleSchedulerConfig):
        for f in dataclasses.fields(cls):
            doc = get_attribute_docstring(cls, f.name)
            assert "%" not in doc.comment_above + doc.comment_inline + doc.docstring_below, f.name


def test_one_cycle_resume_needs_the_same_run_length():
    config = tiny_config()
    params = [nn.Parameter(torch.zeros(2))]
    first = config.get_scheduler_preset().build(config.get_optimizer_preset().build(params), 10)
    same = config.get_scheduler_preset().build(config.get_optimizer_preset().build(params), 10)
    same.load_state_dict(first.state_dict())
    longer = config.get_scheduler_preset().build(config.get_optimizer_preset().build(params), 20)
    with pytest.raises(ValueError, match="spans 10 steps but this run asks for --steps=20"):
        longer.load_state_dict(first.state_dict())


def test_straight_line_prior_is_the_baseline_plus_the_head():
    """path_prior="straight_line": with the head zeroed the network is the straight-line baseline; otherwise
    the head's output is the offset from it. No weights are added (the released checkpoint still loads)."""
    from lerobot_limo.evaluation.methods import straight_line_paths

    torch.manual_seed(0)
    plain = LimoNet(tiny_config())
    torch.manual_seed(0)
    prior = LimoNet(tiny_config(path_prior="straight_line", path_prior_max_length_m=4.0))
    plain.eval(), prior.eval()  # no dropout: the two must see the same features
    assert plain.state_dict().keys() == prior.state_dict().keys()
    batch = random_batch(tiny_config(), 2, 3)
    images, goals = batch["observation.images.front"][:, None], batch["observation.goal"]
    line = straight_line_paths(goals, 50, 4.0)
    with torch.no_grad():
        torch.testing.assert_close(prior(images, goals), plain(images, goals) + line)
        for module in (plain, prior):
            module.out_proj.weight.zero_()
            module.out_proj.bias.zero_()
        torch.testing.assert_close(prior(images, goals), line)
        assert plain(images, goals).abs().max() == 0
    assert line[..., -1, :2].norm(dim=-1).max() <= 4.0 + 1e-5
