"""The env-side processor of `limo_nav`: LiMo's (B, 50, 3) paths -> the env's flat (B, 150) action."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from lerobot.configs import PipelineFeatureType, PolicyFeature
from lerobot.processor import ActionProcessorStep, ProcessorStepRegistry

from lerobot_limo.dataset_schema import NUM_WAYPOINTS


@dataclass
@ProcessorStepRegistry.register(name="limo_flatten_path_action")
class FlattenPathActionStep(ActionProcessorStep):
    """Flatten paths ``(B, N, 3)`` (or one ``(N, 3)``) to ``(B, 3 N)``: LeRobot's eval loop asserts 2-D
    actions. Flat ``(B, 3 N)`` actions pass through; anything else is a ValueError naming the shape."""

    def action(self, action: torch.Tensor) -> torch.Tensor:
        if action.dim() == 2 and action.shape[-1] == 3 * NUM_WAYPOINTS:
            return action
        if action.dim() == 2 and action.shape == (NUM_WAYPOINTS, 3):
            action = action.unsqueeze(0)
        if action.dim() != 3 or action.shape[-1] != 3:
            raise ValueError(
                f"limo_nav expects paths (B, {NUM_WAYPOINTS}, 3) from the policy, got {tuple(action.shape)}"
            )
        return action.reshape(action.shape[0], -1)

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        return features
