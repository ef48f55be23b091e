"""LiMo processors: goal batching, image resize/normalisation, stock step names, save/load."""

from __future__ import annotations

import pytest
import torch
from lerobot.policies.factory import make_pre_post_processors
from limo_policy_helpers import tiny_config

from lerobot_limo.modeling_limo import LimoPolicy
from lerobot_limo.processor_limo import (
    IMAGENET_MEAN,
    IMAGENET_STD,
    LimoImageProcessorStep,
    make_limo_pre_post_processors,
)


def test_stock_step_names_are_kept():
    pre, post = make_limo_pre_post_processors(tiny_config())
    names = [type(s)._registry_name for s in pre.steps]
    assert names == [
        "rename_observations_processor",
        "limo_goal_batch_processor",
        "to_batch_processor",
        "device_processor",
        "limo_image_processor",
        "normalizer_processor",
    ]
    assert [type(s)._registry_name for s in post.steps] == ["unnormalizer_processor", "device_processor"]


@pytest.mark.parametrize(
    ("image_shape", "goal_shape", "path_shape"),
    [
        # One goal per frame gives (B, 50, 3) whatever its layout; a goal set of G > 1 (B, G, 50, 3).
        ((3, 61, 90), (3,), (1, 50, 3)),
        ((3, 61, 90), (1, 3), (1, 50, 3)),
        ((3, 61, 90), (6, 3), (1, 6, 50, 3)),
        ((4, 3, 61, 90), (4, 3), (4, 50, 3)),
        ((4, 3, 61, 90), (4, 1, 3), (4, 50, 3)),
        ((4, 3, 61, 90), (4, 6, 3), (4, 6, 50, 3)),
    ],
)
def test_output_shape_depends_on_the_number_of_goals_only(image_shape, goal_shape, path_shape):
    config = tiny_config()
    policy = LimoPolicy(config).eval()
    pre, post = make_pre_post_processors(config)  # the factory finds make_limo_pre_post_processors
    observation = {
        "observation.images.front": torch.randint(0, 256, image_shape, dtype=torch.uint8),
        "observation.goal": torch.randn(goal_shape),
    }
    batch = pre(observation)
    assert batch["observation.images.front"].shape == (path_shape[0], 3, *config.image_size)
    paths = post(policy.select_action(batch))
    assert paths.shape == path_shape and paths.device.type == "cpu"
    num_goals = path_shape[1] if len(path_shape) == 4 else 1
    assert policy.predict_goal_set(batch).shape == (path_shape[0], num_goals, 50, 3)


def test_batched_single_goals_stay_single():
    config = tiny_config()
    pre, _ = make_limo_pre_post_processors(config)
    batch = pre({"observation.images.front": torch.rand(4, 3, 28, 42), "observation.goal": torch.randn(4, 3)})
    assert batch["observation.goal"].shape == (4, 3)


def test_image_step_resizes_and_normalises():
    step = LimoImageProcessorStep(["observation.images.front"], [28, 42], "imagenet")
    image = torch.full((2, 3, 56, 84), 0.5)
    out = step.observation({"observation.images.front": image})["observation.images.front"]
    assert out.shape == (2, 3, 28, 42)
    expected = (0.5 - torch.tensor(IMAGENET_MEAN)) / torch.tensor(IMAGENET_STD)
    torch.testing.assert_close(out[0, :, 3, 4], expected)
    same = LimoImageProcessorStep(["observation.images.front"], [56, 84], "none")
    assert torch.equal(
        same.observation({"observation.images.front": image})["observation.images.front"], image
    )
    with pytest.raises(KeyError, match="observation.images.left"):
        LimoImageProcessorStep(["observation.images.left"], [28, 42]).observation({})
    with pytest.raises(ValueError, match="normalization"):
        LimoImageProcessorStep(normalization="zscore")


def test_pipelines_save_and_load(tmp_path):
    config = tiny_config(image_normalization="imagenet")
    pre, post = make_limo_pre_post_processors(config)
    pre.save_pretrained(tmp_path)
    post.save_pretrained(tmp_path)
    loaded_pre, _ = make_pre_post_processors(config, pretrained_path=str(tmp_path))
    observation = {"observation.images.front": torch.rand(3, 40, 60), "observation.goal": torch.randn(2, 3)}
    a, b = pre(dict(observation)), loaded_pre(dict(observation))
    assert [type(s) for s in loaded_pre.steps] == [type(s) for s in pre.steps]
    for key in ("observation.images.front", "observation.goal"):
        torch.testing.assert_close(a[key], b[key])


def test_image_step_refuses_unscaled_float_images():
    step = LimoImageProcessorStep(["observation.images.front"], [28, 42])
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        step.observation({"observation.images.front": torch.full((1, 3, 28, 42), 200.0)})
