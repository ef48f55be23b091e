"""Image + goal set -> paths, through PyTorch (LimoPolicy and its LeRobot processors) or ONNX Runtime.

Both take camera images as RGB uint8 (H, W, 3), any size, and goals (G, 3) [x, y, yaw] in the robot frame,
and return paths (G, T, 3) float32 in the same frame: the image is encoded once for all goals. Resizing
is the preprocessor's (bilinear with antialiasing, torch), so both backends see the same pixels.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch.nn import functional as F

from lerobot_limo.dataset_schema import GOAL_KEY
from lerobot_limo.modeling_limo import LimoPolicy
from lerobot_limo.runtime.checkpoints import CheckpointError, resolve_checkpoint

BACKENDS = ("torch", "onnx")
__all__ = ["BACKENDS", "CheckpointError", "OnnxPaths", "TorchPaths", "load_policy", "resize_views"]


def load_policy(path: str, device: str = "cpu", use_amp: bool | None = None) -> LimoPolicy:
    """A LiMo policy from a pretrained_model folder or a hub repo id; CheckpointError naming what is wrong."""
    path = resolve_checkpoint(path)
    try:
        policy = LimoPolicy.from_pretrained(path)
    except Exception as err:  # hub, safetensors and strict-loading errors all mean "not loadable"
        first_line = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise CheckpointError(
            f"--policy.path={path} could not be loaded as a LiMo checkpoint: {first_line}"
        ) from None
    if use_amp is not None:
        policy.config.use_amp = use_amp
    policy.config.device = device
    return policy.to(device).eval()


def resize_views(views: list[np.ndarray], image_size: tuple[int, int]) -> torch.Tensor:
    """RGB uint8 views (H, W, 3) -> (1, V, 3, h, w) float in [0, 1] at ``image_size``, as the preprocessor."""
    tensors = []
    for view in views:
        image = torch.from_numpy(np.ascontiguousarray(view)).permute(2, 0, 1)[None].float() / 255.0
        if tuple(image.shape[-2:]) != tuple(image_size):
            image = F.interpolate(
                image, size=tuple(image_size), mode="bilinear", antialias=True, align_corners=False
            )
        tensors.append(image)
    return torch.stack(tensors, dim=1)


class TorchPaths:
    """LimoPolicy through its LeRobot pre/post-processors (``--policy.use_amp`` honoured)."""

    name = "torch"

    def __init__(self, policy: LimoPolicy, pretrained_path: str | None = None):
        from lerobot.policies.factory import make_pre_post_processors

        self.policy = policy
        self.image_size = tuple(policy.config.image_size)
        self.image_keys = policy.config.image_keys
        kwargs = {}
        if pretrained_path:  # the checkpoint's own processors, on the policy's device
            device = {"device_processor": {"device": str(policy.config.device or "cpu")}}
            kwargs = {"pretrained_path": pretrained_path, "preprocessor_overrides": device}
        try:
            self.preprocess, self.postprocess = make_pre_post_processors(policy.config, **kwargs)
        except Exception as err:  # missing, unreadable or damaged processor files: the checkpoint's fault
            first_line = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
            raise CheckpointError(
                f"--policy.path={pretrained_path}: the processor files (policy_preprocessor.json, "
                f"policy_postprocessor.json and their state) could not be loaded: {type(err).__name__}: "
                f"{first_line[:300]}"
            ) from None

    def __call__(self, views: list[np.ndarray], goals: np.ndarray) -> np.ndarray:
        observation = {
            key: torch.from_numpy(np.ascontiguousarray(v)).permute(2, 0, 1)
            for key, v in zip(self.image_keys, views, strict=True)
        }
        observation[GOAL_KEY] = torch.as_tensor(np.asarray(goals, dtype=np.float32).reshape(-1, 3))
        with torch.inference_mode():
            paths = self.postprocess(self.policy.predict_goal_set(self.preprocess(observation)))
        return paths[0].numpy()


class OnnxPaths:
    """The exported graph (lerobot_limo.runtime.export) in ONNX Runtime; resizing as the preprocessor."""

    name = "onnx"

    def __init__(self, onnx_path: str | Path, image_size: tuple[int, int], threads: int | None = None):
        from lerobot_limo.runtime.export import onnx_session

        self.session = onnx_session(onnx_path, threads=threads)
        shape = self.session.get_inputs()[0].shape
        if tuple(shape[-2:]) != tuple(image_size):
            raise CheckpointError(
                f"the ONNX model {onnx_path} takes {shape[-2]}x{shape[-1]} images but the policy's image_size is "
                f"{image_size[0]}x{image_size[1]}: export it again from this checkpoint"
            )
        self.image_size = tuple(image_size)

    def __call__(self, views: list[np.ndarray], goals: np.ndarray) -> np.ndarray:
        images = resize_views(views, self.image_size).numpy()
        goals = np.asarray(goals, dtype=np.float32).reshape(1, -1, 3)
        return self.session.run(None, {"images": images, "goals": goals})[0][0]
