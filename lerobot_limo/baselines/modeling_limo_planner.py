"""The oracle planner baseline: batched MPPI on ``observation.elevation`` (the true map in limo_nav)."""

from __future__ import annotations

import torch

from lerobot_limo.baselines._policy import BaselinePolicy
from lerobot_limo.baselines.configuration_limo_planner import LimoPlannerConfig
from lerobot_limo.dataset_schema import ELEVATION_KEY
from lerobot_limo.planning import plan_paths, prepare_maps


class LimoPlannerPolicy(BaselinePolicy):
    """Paths ``(B, 50, 3)`` planned on robot-centric elevation maps ``(B, 200, 200)`` to goals ``(B, 3)``."""

    config_class = LimoPlannerConfig
    name = "limo_planner"

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, torch.Tensor], **kwargs) -> torch.Tensor:
        goals = self.goals(batch)
        if ELEVATION_KEY not in batch:
            raise KeyError(
                f"limo_planner plans on {ELEVATION_KEY!r} (B, 200, 200), which the batch lacks; with "
                "limo_nav keep --env.with_elevation=true"
            )
        elevation = batch[ELEVATION_KEY].float()
        if elevation.dim() == 2:
            elevation = elevation.unsqueeze(0)
        cfg = self.config.planner
        maps = prepare_maps(elevation.to(goals.device), cfg)
        seeds = torch.full((goals.shape[0],), self.config.seed, dtype=torch.long)
        result = plan_paths(maps, goals, cfg, seed=seeds, map_index=torch.arange(goals.shape[0]))
        return result.paths.float()
