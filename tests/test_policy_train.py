"""End to end with LeRobot's own tools: lerobot-train --policy.type=limo (no discovery flag) on a tiny LiMo
dataset, then the checkpoint loads back with from_pretrained and make_pre_post_processors."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from limo_policy_helpers import TINY_BACKBONE, TINY_DECODER
from safetensors.torch import load_file

from lerobot_limo.dataset_schema import DEFAULT_TASK, SOURCE_EMPTY, SOURCE_GEOMETRIC, limo_features

NUM_SLOTS = 3
IMAGE_HW = (40, 60)  # resized to the policy's 28 x 42 by the preprocessor


def _build_dataset(root: Path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    features = limo_features(NUM_SLOTS, image_hw=IMAGE_HW, with_elevation=False, use_videos=False)
    dataset = LeRobotDataset.create("local/limo_tiny", fps=10, features=features, root=root, use_videos=False)
    rng = np.random.default_rng(0)
    for _episode in range(2):
        for _frame in range(4):  # more than one frame per episode: a one-frame episode breaks stats
            sources = np.array([0, SOURCE_GEOMETRIC, SOURCE_EMPTY], dtype=np.int64)
            dataset.add_frame(
                {
                    "observation.images.front": rng.integers(0, 256, (*IMAGE_HW, 3), dtype=np.uint8),
                    "observation.state": rng.normal(size=3).astype(np.float32),
                    "observation.goal": rng.normal(size=(NUM_SLOTS, 3)).astype(np.float32),
                    "observation.goal_source": sources,
                    "action": rng.normal(size=(NUM_SLOTS, 50, 3)).astype(np.float32),
                    "task": DEFAULT_TASK,
                }
            )
        dataset.save_episode()
    dataset.finalize()


def _train(tmp: Path, *extra_flags: str, steps: int = 3) -> Path:
    """lerobot-train on the tiny dataset in ``tmp / "dataset"``; returns the last checkpoint folder."""
    flags = {f"--policy.{k}": v for k, v in {**TINY_BACKBONE, **TINY_DECODER}.items()}
    command = [
        str(Path(sys.executable).with_name("lerobot-train")),
        "--policy.type=limo",
        "--dataset.repo_id=local/limo_tiny",
        f"--dataset.root={tmp / 'dataset'}",
        f"--output_dir={tmp / 'run'}",
        "--policy.image_size=[28, 42]",
        "--policy.device=cpu",
        "--policy.push_to_hub=false",
        f"--steps={steps}",
        "--batch_size=2",
        "--num_workers=0",
        f"--save_freq={steps}",
        "--log_freq=1",
        *(f"{k}={v}" for k, v in flags.items()),
        *extra_flags,
    ]
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "WANDB_MODE": "disabled"}
    result = subprocess.run(command, capture_output=True, text=True, env=env, timeout=300)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-5000:]
    log = result.stdout + result.stderr
    assert "loss_teleop" in log and "loss_geometric" in log, log[-3000:]
    assert "Traceback" not in log and "libtorchcodec" not in log, log[-5000:]  # a good run is quiet
    return tmp / "run" / "checkpoints" / f"{steps:06d}"


@pytest.fixture(scope="module")
def trained_checkpoint(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("limo_train")
    _build_dataset(tmp / "dataset")
    return _train(tmp)


# lerobot-train with --policy.use_amp=true (bf16 autocast on CPU, the flag kept in the checkpoint, bf16
# select_action returning float32) is checked on the converted dataset's run in tests/test_convert_train.py.


def test_checkpoint_records_the_limo_recipe(trained_checkpoint):
    config = json.loads((trained_checkpoint / "pretrained_model" / "config.json").read_text())
    assert config["type"] == "limo" and config["pretrained_backbone"] == ""
    train_config = json.loads((trained_checkpoint / "pretrained_model" / "train_config.json").read_text())
    assert (
        train_config["optimizer"]["type"] == "adamw" and train_config["scheduler"]["type"] == "limo_one_cycle"
    )
    assert train_config["optimizer"]["lr"] == 1e-4
    scheduler_state = json.loads((trained_checkpoint / "training_state" / "scheduler_state.json").read_text())
    assert scheduler_state["last_epoch"] == 3 and scheduler_state["total_steps"] == 3


def test_from_pretrained_gives_identical_outputs(trained_checkpoint):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_limo.configuration_limo import LimoConfig
    from lerobot_limo.modeling_limo import LimoPolicy
    from lerobot_limo.processor_limo import make_limo_pre_post_processors

    model_dir = trained_checkpoint / "pretrained_model"
    policy = LimoPolicy.from_pretrained(model_dir)
    saved = load_file(model_dir / "model.safetensors")
    assert saved.keys() == policy.state_dict().keys()
    for key, tensor in saved.items():
        assert torch.equal(policy.state_dict()[key], tensor), key
    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(model_dir))

    # An independently built copy: config.json + raw safetensors + freshly made processors.
    config = LimoConfig.from_pretrained(model_dir)
    twin = LimoPolicy(config)
    twin.load_state_dict(saved, strict=True)
    twin_pre, twin_post = make_limo_pre_post_processors(config)

    dataset = LeRobotDataset("local/limo_tiny", root=trained_checkpoint.parents[2] / "dataset")
    frame = dataset[5]
    observation = {k: v for k, v in frame.items() if k.startswith("observation.")}
    paths = post(policy.select_action(pre(dict(observation))))
    twin_paths = twin_post(twin.eval().select_action(twin_pre(dict(observation))))
    assert paths.shape == (1, NUM_SLOTS, 50, 3)
    assert torch.equal(paths, twin_paths)
    # A goal typed in by hand, single (3,) goal at inference.
    single = post(
        policy.select_action(pre({**observation, "observation.goal": torch.tensor([2.0, 0.5, 0.1])}))
    )
    assert single.shape == (1, 50, 3) and torch.isfinite(single).all()


@pytest.mark.parametrize(
    ("name", "cameras", "sources"),
    [
        ("d_aug", ("front",), ("teleop", "geometric")),
        ("d_tel", ("front",), ("teleop",)),
        ("side_cams", ("front", "left", "right"), ("teleop", "geometric")),
    ],
)
def test_shipped_train_configs_parse(name, cameras, sources):
    import draccus
    from lerobot.configs.train import TrainPipelineConfig

    path = Path(__file__).resolve().parents[1] / "configs" / f"train_limo_{name}.yaml"
    cfg = draccus.parse(TrainPipelineConfig, config_path=str(path), args=["--dataset.repo_id=user/limo"])
    assert cfg.policy.type == "limo" and cfg.batch_size == 16
    assert cfg.policy.cameras == cameras and cfg.policy.train_goal_sources == sources
    assert (
        cfg.policy.image_normalization == "none" and cfg.policy.pretrained_backbone == "facebook/dinov2-small"
    )


def test_model_card_describes_limo(trained_checkpoint):
    from lerobot.configs.train import TrainPipelineConfig

    from lerobot_limo.modeling_limo import LimoPolicy

    model_dir = trained_checkpoint / "pretrained_model"
    policy = LimoPolicy.from_pretrained(model_dir)
    train_cfg = TrainPipelineConfig.from_pretrained(model_dir)
    card = policy.generate_model_card("local/limo_tiny", "limo", None, None, cfg=train_cfg)
    text = str(card)
    assert "library_name: lerobot" in text and "- limo" in text
    for expected in (
        "observation.goal",
        "metres, radians",
        "0.1 s apart",
        "3 steps, batch size 2",
        "make_pre_post_processors",
    ):
        assert expected in text, expected
