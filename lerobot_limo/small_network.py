"""The small, randomly initialised LiMo network of the demo, the benchmarks and the tests.

`SmallNetworkConfig` holds overrides of `lerobot_limo.configuration_limo.LimoConfig` fields under LimoConfig's
own names, passed to lerobot-train as ``--policy.<field>=<value>`` one for one (`policy_flags`) or to
``LimoConfig(**asdict(...))`` in a process. Its defaults are the preset ``limo-demo`` and
``benchmarks/paper_effect.py`` train (a DINOv2 of 4 layers, width 96, random weights, nothing downloaded:
minutes of CPU training, not the paper's network); tests pass smaller values.
"""

from __future__ import annotations

from dataclasses import dataclass, fields


@dataclass
class SmallNetworkConfig:
    """A small, randomly initialised LiMo network (see `LimoConfig` for each field).

    Args:
        pretrained_backbone: empty: DINOv2's architecture with random weights, nothing downloaded.
        backbone_hidden_size / backbone_num_layers / backbone_num_heads / backbone_mlp_ratio /
            backbone_patch_size / backbone_image_size: the DINOv2 architecture.
        freeze_backbone: freeze the backbone as the paper does; a random backbone is better trained.
        image_size: policy input (height, width), multiples of the patch size; also the dataset's image size.
        n_decoder_layers / n_heads / dim_feedforward / dropout: the waypoint decoder.
    """

    pretrained_backbone: str = ""
    backbone_hidden_size: int = 96
    backbone_num_layers: int = 4
    backbone_num_heads: int = 4
    backbone_mlp_ratio: int = 2
    backbone_patch_size: int = 14
    backbone_image_size: int = 112
    freeze_backbone: bool = False
    image_size: tuple[int, int] = (112, 168)
    n_decoder_layers: int = 2
    n_heads: int = 4
    dim_feedforward: int = 384
    dropout: float = 0.0

    def policy_flags(self) -> list[str]:
        """``--policy.<field>=<value>`` for lerobot-train, one per field."""
        return [f"--policy.{f.name}={flag_value(getattr(self, f.name))}" for f in fields(self)]


def flag_value(value) -> str:
    """A value as draccus reads it on the command line."""
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, list | tuple):
        return "[" + ", ".join(flag_value(v) for v in value) + "]"
    return str(value)
