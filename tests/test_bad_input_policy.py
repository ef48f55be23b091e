"""The policy's bad-input rules (README "Bad-input contract"): a random backbone is never trained frozen."""

from __future__ import annotations

import logging

from limo_policy_helpers import save_tiny_checkpoint, tiny_config

from lerobot_limo.modeling_limo import LimoPolicy


def _backbone_trainable(policy: LimoPolicy) -> int:
    return sum(p.numel() for p in policy.model.backbone.parameters() if p.requires_grad)


def test_random_frozen_backbone_is_unfrozen_with_a_warning(caplog):
    with caplog.at_level(logging.WARNING):
        policy = LimoPolicy(tiny_config(freeze_backbone=True))  # pretrained_backbone="": random weights
    backbone = sum(p.numel() for p in policy.model.backbone.parameters())
    params = policy.get_optim_params()
    assert "--policy.freeze_backbone=true with a random backbone" in caplog.text
    mask_token = policy.model.backbone.dinov2.embeddings.mask_token.numel()  # never used by LiMo
    assert _backbone_trainable(policy) == backbone - mask_token
    assert sum(p.numel() for p in params) == sum(p.numel() for p in policy.parameters()) - mask_token
    assert policy.config.freeze_backbone is False  # what the saved config will say


def test_loaded_checkpoint_keeps_its_frozen_backbone(tmp_path, caplog):
    folder = save_tiny_checkpoint(tmp_path / "pretrained_model")
    config_file = folder / "config.json"
    config_file.write_text(
        config_file.read_text().replace('"freeze_backbone": false', '"freeze_backbone": true')
    )
    caplog.clear()
    with caplog.at_level(logging.WARNING):
        policy = LimoPolicy.from_pretrained(folder)
    assert "random backbone" not in caplog.text
    assert policy.config.freeze_backbone
    backbone = sum(p.numel() for p in policy.model.backbone.parameters())
    assert _backbone_trainable(policy) < backbone  # trained weights: frozen as the checkpoint says
