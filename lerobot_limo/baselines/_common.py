"""What the weight-free baseline configs and policies share."""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs import NormalizationMode, PreTrainedConfig
from lerobot.optim.optimizers import AdamWConfig

from lerobot_limo.baselines import _lerobot_warnings
from lerobot_limo.dataset_schema import GOAL_KEY

_lerobot_warnings.install()


@dataclass
class BaselineConfig(PreTrainedConfig):
    """Common fields of the baseline configs: nothing is normalised, nothing is trained."""

    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            "VISUAL": NormalizationMode.IDENTITY,
            "STATE": NormalizationMode.IDENTITY,
            "ENV": NormalizationMode.IDENTITY,
            "ACTION": NormalizationMode.IDENTITY,
        }
    )
    push_to_hub: bool = False

    # No weights and no normalisation statistics: LeRobot's "random weights" and "infinite values" warnings
    # are false for these policies and are filtered for them (see _lerobot_warnings).
    weight_free = True

    @property
    def observation_delta_indices(self) -> None:
        return None

    @property
    def action_delta_indices(self) -> None:
        return None

    @property
    def reward_delta_indices(self) -> None:
        return None

    def get_optimizer_preset(self) -> AdamWConfig:
        return AdamWConfig(lr=0.0)  # nothing to train

    def get_scheduler_preset(self) -> None:
        return None

    def validate_features(self) -> None:
        inputs = self.input_features or {}
        if inputs and GOAL_KEY not in inputs:
            raise ValueError(f"{self.type} needs the input feature {GOAL_KEY!r}; got {sorted(inputs)}")


def make_baseline_pre_post_processors(config: BaselineConfig, dataset_stats=None):
    """LeRobot's default pipelines (rename, batch, device, identity normalisers, cpu)."""
    from lerobot.processor.factory import make_default_pre_post_processors

    return make_default_pre_post_processors(config, dataset_stats)
