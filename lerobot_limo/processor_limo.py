"""LiMo's pre/post-processing pipelines and its two own processor steps.

Preprocessor: rename_observations_processor -> limo_goal_batch_processor -> to_batch_processor ->
device_processor -> limo_image_processor -> normalizer_processor. Postprocessor: unnormalizer_processor
-> device_processor (cpu). The stock step names are kept so lerobot-train's and lerobot-eval's overrides
(device, stats, rename map) apply; the normalizer steps are identities under LiMo's normalization_mapping
(see LimoConfig) and stay for that contract.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from lerobot.configs import FeatureType, PipelineFeatureType, PolicyFeature
from lerobot.processor import (
    ObservationProcessorStep,
    PolicyAction,
    PolicyProcessorPipeline,
    ProcessorStepRegistry,
)
from lerobot.processor.factory import make_default_policy_processor_steps, make_policy_processor_pipelines
from torch.nn import functional as F

from lerobot_limo.configuration_limo import IMAGE_NORMALIZATIONS, LimoConfig
from lerobot_limo.dataset_schema import DEFAULT_IMAGE_HW, GOAL_KEY, GOAL_SOURCE_KEY, IMAGE_KEY_PREFIX

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


@dataclass
@ProcessorStepRegistry.register(name="limo_goal_batch_processor")
class LimoGoalBatchProcessorStep(ObservationProcessorStep):
    """Give the goal keys a batch dimension (LeRobot's to_batch_processor only batches images and state).

    Runs before to_batch_processor so it can tell a goal set from a batch: with unbatched (3, H, W)
    images, a (3,) goal becomes (1, 3) and a (G, 3) goal set becomes (1, G, 3); with batched images a (3,)
    goal becomes (1, 3) and anything else is left as is. Arrays and lists become float32 / int64 tensors.
    """

    def observation(self, observation: dict[str, Any]) -> dict[str, Any]:
        images = [v for k, v in observation.items() if k.startswith(IMAGE_KEY_PREFIX)]
        unbatched = bool(images) and isinstance(images[0], torch.Tensor | np.ndarray) and images[0].ndim == 3
        if GOAL_KEY in observation:
            goal = torch.as_tensor(observation[GOAL_KEY], dtype=torch.float32)
            if goal.shape[-1] != 3 or goal.dim() not in (1, 2, 3):
                raise ValueError(f"{GOAL_KEY} must be (3,), (G, 3) or (B, G, 3), got {tuple(goal.shape)}")
            if goal.dim() == 1 or (unbatched and goal.dim() == 2):
                goal = goal.unsqueeze(0)
            observation[GOAL_KEY] = goal
        if GOAL_SOURCE_KEY in observation:
            source = torch.as_tensor(observation[GOAL_SOURCE_KEY], dtype=torch.int64)
            if source.dim() == 0 or (unbatched and source.dim() == 1):
                source = source.unsqueeze(0)
            observation[GOAL_SOURCE_KEY] = source
        return observation

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        return features


@dataclass
@ProcessorStepRegistry.register(name="limo_image_processor")
class LimoImageProcessorStep(ObservationProcessorStep):
    """Bring camera images to LiMo's input: float RGB (B, 3, H, W) at ``image_size``, normalised.

    uint8 images are divided by 255; float images must already be in [0, 1] (LeRobot datasets and
    lerobot-train deliver that). Resizing is bilinear with antialiasing (as torchvision's Resize, which the
    reference uses); images already at ``image_size`` are not touched. ``normalization`` is "none" or
    "imagenet" (LimoConfig.image_normalization).
    """

    image_keys: list[str] = field(default_factory=lambda: [IMAGE_KEY_PREFIX + "front"])
    image_size: list[int] = field(default_factory=lambda: list(DEFAULT_IMAGE_HW))
    normalization: str = "none"

    def __post_init__(self):
        self.image_keys = list(self.image_keys)
        self.image_size = [int(s) for s in self.image_size]
        if self.normalization not in IMAGE_NORMALIZATIONS:
            raise ValueError(f"normalization={self.normalization!r}; expected one of {IMAGE_NORMALIZATIONS}")

    def _prepare(self, key: str, image: torch.Tensor) -> torch.Tensor:
        if not isinstance(image, torch.Tensor) or image.dim() != 4 or image.shape[1] != 3:
            shape = tuple(image.shape) if hasattr(image, "shape") else type(image).__name__
            raise ValueError(f"{key} must be a (B, 3, H, W) RGB tensor at this point, got {shape}")
        if image.dtype == torch.uint8:
            image = image.float() / 255.0
        elif not image.is_floating_point():
            raise ValueError(f"{key} has dtype {image.dtype}; expected uint8 or float in [0, 1]")
        elif image.numel() and image.max().item() > 1.0 + 1e-3:
            raise ValueError(
                f"{key} is a float image with values up to {image.max().item():.1f}; expected RGB in [0, 1] "
                "(pass uint8 images to have them divided by 255)"
            )
        if list(image.shape[-2:]) != self.image_size:
            image = F.interpolate(
                image, size=self.image_size, mode="bilinear", antialias=True, align_corners=False
            )
        if self.normalization == "imagenet":
            mean = torch.tensor(IMAGENET_MEAN, device=image.device, dtype=image.dtype)[:, None, None]
            std = torch.tensor(IMAGENET_STD, device=image.device, dtype=image.dtype)[:, None, None]
            image = (image - mean) / std
        return image

    def observation(self, observation: dict[str, Any]) -> dict[str, Any]:
        for key in self.image_keys:
            if key not in observation:
                raise KeyError(
                    f"LiMo needs the camera image {key!r}; the observation has {sorted(observation)}"
                )
            observation[key] = self._prepare(key, observation[key])
        return observation

    def get_config(self) -> dict[str, Any]:
        return {
            "image_keys": self.image_keys,
            "image_size": self.image_size,
            "normalization": self.normalization,
        }

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        observation = dict(features.get(PipelineFeatureType.OBSERVATION, {}))
        for key in self.image_keys:
            if key in observation:
                observation[key] = PolicyFeature(type=FeatureType.VISUAL, shape=(3, *self.image_size))
        return {**features, PipelineFeatureType.OBSERVATION: observation}


def make_limo_pre_post_processors(
    config: LimoConfig,
    dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    """The LiMo pre/post-processors (see the module docstring for the step order)."""
    steps = make_default_policy_processor_steps(config, dataset_stats)
    image_step = LimoImageProcessorStep(
        image_keys=list(config.image_keys),
        image_size=list(config.image_size),
        normalization=config.image_normalization,
    )
    return make_policy_processor_pipelines(
        input_steps=[
            steps.rename_observations,
            LimoGoalBatchProcessorStep(),
            steps.add_batch_dim,
            steps.to_device,
            image_step,
            steps.normalize,
        ],
        output_steps=[steps.unnormalize, steps.to_cpu],
    )
