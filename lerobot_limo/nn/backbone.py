"""DINOv2 patch-token encoder over transformers' Dinov2Model, with the reference's position interpolation.

LiMo uses the final-norm patch tokens (no CLS token) of DINOv2. Position embeddings are interpolated from
the pretraining grid the way torch-hub DINOv2 does it (bicubic, antialias off, ``scale_factor`` with a
+0.1 offset), not the way transformers does it (``size=``): the two give slightly different numbers, and
the released LiMo weights were trained with the former.
"""

from __future__ import annotations

import math

import torch
from torch import nn

# torch-hub DINOv2's interpolation offset, added to the target grid before dividing by the source grid.
INTERPOLATE_OFFSET = 0.1

ARCHITECTURE_FIELDS = {
    # LimoConfig field -> transformers Dinov2Config attribute
    "backbone_hidden_size": "hidden_size",
    "backbone_num_layers": "num_hidden_layers",
    "backbone_num_heads": "num_attention_heads",
    "backbone_mlp_ratio": "mlp_ratio",
    "backbone_patch_size": "patch_size",
    "backbone_image_size": "image_size",
}


def interpolate_position_embeddings(
    position_embeddings: torch.Tensor, grid_hw: tuple[int, int]
) -> torch.Tensor:
    """(1, 1 + M*M, D) pretraining embeddings (CLS first) -> (1, 1 + h*w, D) for an h x w patch grid."""
    num_patches = position_embeddings.shape[1] - 1
    side = math.isqrt(num_patches)
    if side * side != num_patches:
        raise ValueError(f"position embeddings must cover a square grid, got {num_patches} patch positions")
    grid_h, grid_w = grid_hw
    if grid_h == side and grid_w == side:
        return position_embeddings  # torch-hub returns them untouched on the pretraining grid
    dtype = position_embeddings.dtype
    cls_embedding = position_embeddings[:, :1]
    grid = position_embeddings[:, 1:].float().reshape(1, side, side, -1).permute(0, 3, 1, 2)
    grid = nn.functional.interpolate(
        grid,
        scale_factor=((grid_h + INTERPOLATE_OFFSET) / side, (grid_w + INTERPOLATE_OFFSET) / side),
        mode="bicubic",
        antialias=False,
    )
    if tuple(grid.shape[-2:]) != (grid_h, grid_w):
        raise RuntimeError(f"position interpolation gave a {tuple(grid.shape[-2:])} grid, wanted {grid_hw}")
    grid = grid.permute(0, 2, 3, 1).reshape(1, grid_h * grid_w, -1).to(dtype)
    return torch.cat([cls_embedding, grid], dim=1)


def dinov2_config_from_limo(config):
    """transformers Dinov2Config with the architecture fields of a LimoConfig."""
    from transformers import Dinov2Config

    return Dinov2Config(
        hidden_size=config.backbone_hidden_size,
        num_hidden_layers=config.backbone_num_layers,
        num_attention_heads=config.backbone_num_heads,
        mlp_ratio=config.backbone_mlp_ratio,
        patch_size=config.backbone_patch_size,
        image_size=config.backbone_image_size,
        layer_norm_eps=1e-6,
        layerscale_value=1.0,
        hidden_act="gelu",
    )


class Dinov2PatchEncoder(nn.Module):
    """Images (B, 3, H, W) -> final-norm DINOv2 patch tokens (B, H/p * W/p, D), row-major."""

    def __init__(self, config):
        super().__init__()
        from transformers import Dinov2Model

        if config.pretrained_backbone:
            self.dinov2 = Dinov2Model.from_pretrained(config.pretrained_backbone)
            check_architecture(config, self.dinov2.config, source=config.pretrained_backbone)
        else:
            self.dinov2 = Dinov2Model(dinov2_config_from_limo(config))
        self.patch_size = config.backbone_patch_size

    def position_embeddings(self, image_hw: tuple[int, int]) -> torch.Tensor:
        """The (1, 1 + h*w, D) position embeddings (CLS first) of an image of ``image_hw`` pixels."""
        height, width = image_hw
        if height % self.patch_size or width % self.patch_size:
            raise ValueError(
                f"image size {height}x{width} is not a multiple of the patch size {self.patch_size}"
            )
        grid = (height // self.patch_size, width // self.patch_size)
        table = self.dinov2.embeddings.position_embeddings
        if torch.is_grad_enabled() or table.is_inference():  # training (part of the graph), or no version
            return interpolate_position_embeddings(table, grid)
        # At inference the bicubic resize is the same on every call: keep it until the table changes.
        key = (grid, table.data_ptr(), table._version, table.dtype, table.device)
        cached = self.__dict__.get("_position_cache")
        if cached is None or cached[0] != key:
            self.__dict__["_position_cache"] = cached = (key, interpolate_position_embeddings(table, grid))
        return cached[1]

    def forward(self, images: torch.Tensor, position_embeddings: torch.Tensor | None = None) -> torch.Tensor:
        """``position_embeddings``: precomputed ``position_embeddings(image_hw)`` (the ONNX export bakes
        them in, since the bicubic resize with a scale factor has no static-shape ONNX form)."""
        if position_embeddings is None:
            position_embeddings = self.position_embeddings(tuple(images.shape[-2:]))
        embeddings = self.dinov2.embeddings
        tokens = embeddings.patch_embeddings(images.to(embeddings.patch_embeddings.projection.weight.dtype))
        cls_token = embeddings.cls_token.expand(tokens.shape[0], -1, -1)
        tokens = torch.cat([cls_token, tokens], dim=1)
        tokens = tokens + position_embeddings
        for layer in self.dinov2.encoder.layer:
            tokens = layer(tokens)
        return self.dinov2.layernorm(tokens)[:, 1:]


def check_architecture(config, dinov2_config, source: str) -> None:
    """Raise if the loaded DINOv2 does not have the architecture the LimoConfig describes."""
    mismatches = []
    for field_name, attribute in ARCHITECTURE_FIELDS.items():
        expected, found = getattr(config, field_name), getattr(dinov2_config, attribute)
        if isinstance(found, (list, tuple)):
            found = found[0]
        if expected != found:
            mismatches.append(f"--policy.{field_name}={found} (config has {expected})")
    if getattr(dinov2_config, "use_swiglu_ffn", False):
        mismatches.append("use_swiglu_ffn=True (LiMo's backbone uses a GELU MLP)")
    if mismatches:
        raise ValueError(
            f"the DINOv2 weights in {source!r} do not match the LiMo backbone architecture; set "
            + ", ".join(mismatches)
        )
