"""The straight-line baseline policy (paper IV-C): no weights, no image."""

from __future__ import annotations

import torch

from lerobot_limo.baselines._policy import BaselinePolicy
from lerobot_limo.baselines.configuration_limo_straight_line import LimoStraightLineConfig
from lerobot_limo.evaluation.methods import straight_line_paths


class LimoStraightLinePolicy(BaselinePolicy):
    """Paths ``(B, N, 3)`` straight towards ``observation.goal (B, 3)``, at most ``max_length_m`` long."""

    config_class = LimoStraightLineConfig
    name = "limo_straight_line"

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, torch.Tensor], **kwargs) -> torch.Tensor:
        cfg = self.config
        return straight_line_paths(self.goals(batch), cfg.num_waypoints, cfg.max_length_m)
