"""Key mapping between the LiMo reference checkpoint (torch-hub DINOv2 naming) and LimoPolicy's state dict.

Reference layout (limo_trained_on_D_aug.safetensors): ``backbone.*`` in torch-hub DINOv2 names (fused
``attn.qkv`` with rows q, k, v; ``ls1.gamma`` layer scales; ``norm``), and the head modules under their
plain names (``row_embed``, ``col_embed``, ``goal_proj``, ``time_embed``, ``decoder.layers.*``,
``out_proj``, optionally ``view_embed`` for the side-camera model). LimoPolicy keeps the backbone as a
transformers Dinov2Model under ``model.backbone.dinov2`` (separate q/k/v, ``layer_scale1.lambda1``,
``layernorm``) and the head modules under ``model.`` with the reference's own names.
"""

from __future__ import annotations

import re

import torch

POLICY_PREFIX = "model."
BACKBONE_PREFIX = "model.backbone.dinov2."

# torch-hub suffix -> transformers suffix, inside backbone.blocks.{i}. / encoder.layer.{i}.
_BLOCK_RENAMES = {
    "norm1.weight": "norm1.weight",
    "norm1.bias": "norm1.bias",
    "attn.proj.weight": "attention.output.dense.weight",
    "attn.proj.bias": "attention.output.dense.bias",
    "ls1.gamma": "layer_scale1.lambda1",
    "norm2.weight": "norm2.weight",
    "norm2.bias": "norm2.bias",
    "mlp.fc1.weight": "mlp.fc1.weight",
    "mlp.fc1.bias": "mlp.fc1.bias",
    "mlp.fc2.weight": "mlp.fc2.weight",
    "mlp.fc2.bias": "mlp.fc2.bias",
    "ls2.gamma": "layer_scale2.lambda1",
}
_BACKBONE_RENAMES = {
    "cls_token": "embeddings.cls_token",
    "pos_embed": "embeddings.position_embeddings",
    "mask_token": "embeddings.mask_token",
    "patch_embed.proj.weight": "embeddings.patch_embeddings.projection.weight",
    "patch_embed.proj.bias": "embeddings.patch_embeddings.projection.bias",
    "norm.weight": "layernorm.weight",
    "norm.bias": "layernorm.bias",
}
_QKV = re.compile(r"blocks\.(\d+)\.attn\.qkv\.(weight|bias)")
_HF_QKV = re.compile(r"encoder\.layer\.(\d+)\.attention\.attention\.(query|key|value)\.(weight|bias)")
_BLOCK = re.compile(r"blocks\.(\d+)\.(.+)")
_HF_BLOCK = re.compile(r"encoder\.layer\.(\d+)\.(.+)")


class CheckpointMismatchError(ValueError):
    """The checkpoint's keys or shapes are not those of the LiMo reference network."""


def policy_key_to_reference(policy_key: str) -> str:
    """LimoPolicy state-dict key -> the reference key holding it (q, k and v all map to ``attn.qkv``)."""
    if not policy_key.startswith(POLICY_PREFIX):
        raise KeyError(
            f"{policy_key!r} is not a LimoPolicy parameter (expected the prefix {POLICY_PREFIX!r})"
        )
    if not policy_key.startswith(BACKBONE_PREFIX):
        return policy_key[len(POLICY_PREFIX) :]
    name = policy_key[len(BACKBONE_PREFIX) :]
    if match := _HF_QKV.fullmatch(name):
        return f"backbone.blocks.{match[1]}.attn.qkv.{match[3]}"
    if match := _HF_BLOCK.fullmatch(name):
        inverse = {v: k for k, v in _BLOCK_RENAMES.items()}
        if match[2] in inverse:
            return f"backbone.blocks.{match[1]}.{inverse[match[2]]}"
    inverse = {v: k for k, v in _BACKBONE_RENAMES.items()}
    if name in inverse:
        return f"backbone.{inverse[name]}"
    raise KeyError(f"no reference name for the LimoPolicy parameter {policy_key!r}")


def _reference_key_to_policy(reference_key: str) -> list[str]:
    """Reference key -> the LimoPolicy key(s) it fills (three for a fused qkv, in q, k, v order)."""
    if not reference_key.startswith("backbone."):
        return [POLICY_PREFIX + reference_key]
    name = reference_key[len("backbone.") :]
    if match := _QKV.fullmatch(name):
        return [
            f"{BACKBONE_PREFIX}encoder.layer.{match[1]}.attention.attention.{part}.{match[2]}"
            for part in ("query", "key", "value")
        ]
    if (match := _BLOCK.fullmatch(name)) and match[2] in _BLOCK_RENAMES:
        return [f"{BACKBONE_PREFIX}encoder.layer.{match[1]}.{_BLOCK_RENAMES[match[2]]}"]
    if name in _BACKBONE_RENAMES:
        return [BACKBONE_PREFIX + _BACKBONE_RENAMES[name]]
    return []


def expected_reference_shapes(policy_state: dict[str, torch.Tensor]) -> dict[str, tuple[int, ...]]:
    """The reference keys and shapes that a LimoPolicy with this state dict is built from."""
    shapes: dict[str, list[int]] = {}
    for key, tensor in policy_state.items():
        reference_key = policy_key_to_reference(key)
        if reference_key in shapes:  # q, k, v stack along the output dimension
            shapes[reference_key][0] += tensor.shape[0]
        else:
            shapes[reference_key] = list(tensor.shape)
    return {k: tuple(v) for k, v in shapes.items()}


def check_reference_state_dict(
    reference_state: dict[str, torch.Tensor], policy_state: dict[str, torch.Tensor], source: str
) -> None:
    """Raise CheckpointMismatchError listing unknown, missing and mis-shaped keys (reference names)."""
    expected = expected_reference_shapes(policy_state)
    unknown = sorted(set(reference_state) - set(expected))
    missing = sorted(set(expected) - set(reference_state))
    misshaped = [
        f"{k}: {tuple(reference_state[k].shape)} (expected {expected[k]})"
        for k in sorted(set(expected) & set(reference_state))
        if tuple(reference_state[k].shape) != expected[k]
    ]
    problems = []
    for label, items in (
        ("unknown keys", unknown),
        ("missing keys", missing),
        ("mis-shaped keys", misshaped),
    ):
        if items:
            shown = ", ".join(items[:8]) + (f", ... ({len(items)} in all)" if len(items) > 8 else "")
            problems.append(f"{label}: {shown}")
    if problems:
        raise CheckpointMismatchError(
            f"{source} is not a LiMo reference checkpoint of the expected layout ({len(expected)} keys); "
            + "; ".join(problems)
        )


def reference_to_policy_state_dict(
    reference_state: dict[str, torch.Tensor],
    policy_state: dict[str, torch.Tensor],
    source: str = "checkpoint",
) -> dict[str, torch.Tensor]:
    """Map a reference state dict onto LimoPolicy keys (checked first against ``policy_state``'s layout)."""
    check_reference_state_dict(reference_state, policy_state, source)
    mapped: dict[str, torch.Tensor] = {}
    for reference_key, tensor in reference_state.items():
        targets = _reference_key_to_policy(reference_key)
        parts = tensor.chunk(len(targets), dim=0) if len(targets) > 1 else (tensor,)
        for target, part in zip(targets, parts, strict=True):
            mapped[target] = part.clone().contiguous()
    return mapped


def policy_to_reference_state_dict(policy_state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """The inverse mapping: a LimoPolicy state dict in the reference's key layout (q, k, v fused back)."""
    grouped: dict[str, list[tuple[str, torch.Tensor]]] = {}
    for key, tensor in policy_state.items():
        grouped.setdefault(policy_key_to_reference(key), []).append((key, tensor))
    order = {"query": 0, "key": 1, "value": 2}
    reference: dict[str, torch.Tensor] = {}
    for reference_key, items in grouped.items():
        if len(items) == 1:
            reference[reference_key] = items[0][1].clone()
        else:
            items.sort(key=lambda item: order[item[0].split(".")[-2]])
            reference[reference_key] = torch.cat([t for _, t in items], dim=0)
    return reference
