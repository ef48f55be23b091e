"""Shared helpers for the LiMo policy tests: tiny configs and batches that build in milliseconds."""

from __future__ import annotations

import torch
from lerobot.configs import FeatureType, PolicyFeature

from lerobot_limo.configuration_limo import LimoConfig

TINY_BACKBONE = {
    "pretrained_backbone": "",
    "backbone_hidden_size": 32,
    "backbone_num_layers": 2,
    "backbone_num_heads": 2,
    "backbone_mlp_ratio": 2,
    "backbone_patch_size": 14,
    "backbone_image_size": 28,
}
TINY_DECODER = {"n_decoder_layers": 2, "n_heads": 2, "dim_feedforward": 64}
TINY_IMAGE_SIZE = (28, 42)


def features(num_slots: int, image_size=TINY_IMAGE_SIZE, cameras=("front",)):
    inputs = {
        f"observation.images.{cam}": PolicyFeature(FeatureType.VISUAL, (3, *image_size)) for cam in cameras
    }
    inputs["observation.goal"] = PolicyFeature(FeatureType.STATE, (num_slots, 3))
    inputs["observation.goal_source"] = PolicyFeature(FeatureType.STATE, (num_slots,))
    outputs = {"action": PolicyFeature(FeatureType.ACTION, (num_slots, 50, 3))}
    return inputs, outputs


def tiny_config(num_slots: int = 4, cameras=("front",), **overrides) -> LimoConfig:
    inputs, outputs = features(num_slots, cameras=cameras)
    kwargs = {
        **TINY_BACKBONE,
        **TINY_DECODER,
        "image_size": TINY_IMAGE_SIZE,
        "cameras": cameras,
        "device": "cpu",
        "input_features": inputs,
        "output_features": outputs,
        **overrides,
    }
    return LimoConfig(**kwargs)


def random_batch(
    config: LimoConfig, batch_size: int, num_slots: int, seed: int = 0
) -> dict[str, torch.Tensor]:
    gen = torch.Generator().manual_seed(seed)
    h, w = config.image_size
    batch = {key: torch.rand(batch_size, 3, h, w, generator=gen) for key in config.image_keys}
    batch["observation.goal"] = torch.randn(batch_size, num_slots, 3, generator=gen) * 3
    sources = torch.randint(0, 2, (batch_size, num_slots), generator=gen)
    sources[:, 0] = 0
    batch["observation.goal_source"] = sources
    batch["action"] = torch.randn(batch_size, num_slots, 50, 3, generator=gen)
    return batch


def fit_on_batch(policy, batch: dict[str, torch.Tensor], steps: int, lr: float = 3e-3) -> None:
    """``steps`` Adam steps of ``policy.forward``'s loss on one fixed batch (the tests' tiny trainings)."""
    optimiser = torch.optim.Adam(policy.parameters(), lr=lr)
    for _ in range(steps):
        loss, _ = policy.forward(batch)
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()


def save_tiny_checkpoint(folder, seed: int = 0, **overrides):
    """A tiny random LiMo pretrained_model folder (config, weights, processors), as lerobot-train writes it."""
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_limo.modeling_limo import LimoPolicy

    torch.manual_seed(seed)
    config = tiny_config(**overrides)
    policy = LimoPolicy(config)
    policy.save_pretrained(folder)
    pre, post = make_pre_post_processors(config)
    pre.save_pretrained(folder)
    post.save_pretrained(folder)
    return folder


def write_box_dataset(
    root, repo_id: str, episodes: int = 3, frames: int = 4, image_hw=(56, 84), slots: int = 2,
    cameras=("front",),
):  # fmt: skip
    """A small LiMo dataset with elevation maps (no videos): odd frames have a 0.8 m box 2 m ahead
    (x 1.8..2.2 m, y -0.2..0.2 m) in their map and an orange patch in their green front image; slot 0 is a
    teleop goal 1.5 m ahead, slot 1 a geometric goal 3 m ahead (``slots`` = 2) with random paths. Other
    ``cameras`` get a plain grey image."""
    import numpy as np
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_limo.dataset_schema import DEFAULT_TASK, SOURCE_GEOMETRIC, limo_features

    features_ = limo_features(
        slots, image_hw=image_hw, cameras=tuple(cameras), with_elevation=True, use_videos=False
    )
    dataset = LeRobotDataset.create(repo_id, fps=3, features=features_, root=root, use_videos=False)
    rng = np.random.default_rng(0)
    goals = np.zeros((slots, 3), np.float32)
    goals[:, 0] = np.linspace(1.5, 3.0, slots)
    sources = np.array([0] + [SOURCE_GEOMETRIC] * (slots - 1), dtype=np.int64)
    for _episode in range(episodes):
        for frame in range(frames):
            elevation = np.zeros((200, 200), np.float32)
            image = np.full((*image_hw, 3), (60, 140, 60), np.uint8)
            if frame % 2:
                elevation[145:155, 95:105] = 0.8
                image[
                    image_hw[0] // 3 : image_hw[0] * 2 // 3, image_hw[1] * 2 // 5 : image_hw[1] * 3 // 5
                ] = (
                    200,
                    90,
                    40,
                )
            dataset.add_frame(
                {
                    "observation.images.front": image,
                    **{
                        f"observation.images.{cam}": np.full((*image_hw, 3), 128, np.uint8)
                        for cam in cameras
                        if cam != "front"
                    },
                    "observation.state": rng.normal(size=3).astype(np.float32),
                    "observation.goal": goals,
                    "observation.goal_source": sources,
                    "action": rng.normal(size=(slots, 50, 3)).astype(np.float32),
                    "observation.elevation": elevation,
                    "task": DEFAULT_TASK,
                }
            )
        dataset.save_episode()
    dataset.finalize()
    return root
