"""The base of the weight-free baseline policies."""

from __future__ import annotations

import torch
from lerobot.policies.pretrained import PreTrainedPolicy

from lerobot_limo.baselines._common import BaselineConfig
from lerobot_limo.dataset_schema import GOAL_KEY


class BaselinePolicy(PreTrainedPolicy):
    """A policy without parameters: `select_action` computes paths from the batch."""

    config_class = BaselineConfig
    name = "limo_baseline"

    def __init__(self, config: BaselineConfig, dataset_stats=None, dataset_meta=None, **kwargs):
        super().__init__(config)
        config.validate_features()
        self.config = config

    def get_optim_params(self) -> dict:
        return {}

    def reset(self) -> None:
        """Stateless: every call plans from the current observation."""

    def forward(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict]:
        raise NotImplementedError(f"{self.name} is a fixed baseline: there is nothing to train")

    @torch.no_grad()
    def select_action(self, batch: dict[str, torch.Tensor], **kwargs) -> torch.Tensor:
        return self.predict_action_chunk(batch)

    @staticmethod
    def goals(batch: dict[str, torch.Tensor]) -> torch.Tensor:
        if GOAL_KEY not in batch:
            raise KeyError(f"the baseline needs {GOAL_KEY!r} (B, 3) in the batch; got {sorted(batch)}")
        goals = batch[GOAL_KEY].float()
        if goals.dim() == 1:
            goals = goals.unsqueeze(0)
        if goals.dim() != 2 or goals.shape[-1] != 3:
            raise ValueError(f"{GOAL_KEY} must be (B, 3), got {tuple(goals.shape)}")
        return goals
