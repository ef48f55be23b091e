"""lerobot-train --policy.type=limo runs on a dataset written by the converter (bags -> writer -> train)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
from convert_testing import Recording, write_ros1_mission
from limo_policy_helpers import TINY_BACKBONE, TINY_DECODER

from converters.grandtour_bags import GrandTourBagMission
from converters.to_lerobot import LimoDatasetWriter, WriterConfig
from lerobot_limo.dataset_schema import NUM_WAYPOINTS


def _straight_ahead_labeller(elevation):
    """A stand-in for the MPPI labeller: one geometric goal 2 m ahead with its straight path."""
    n = len(elevation)
    goals = np.tile(np.array([[2.0, 0.0, 0.0]], np.float32), (n, 1, 1))
    paths = np.zeros((n, 1, NUM_WAYPOINTS, 3), np.float32)
    paths[..., 0] = np.linspace(0.0, 2.0, NUM_WAYPOINTS)
    return goals, paths


def test_lerobot_train_on_converted_dataset_with_geometric_slots_and_use_amp(tmp_path, monkeypatch):
    """One lerobot-train run checks two things: a converted dataset with geometric slots trains (both
    losses logged), and ``--policy.use_amp=true`` trains under Accelerate's bf16 autocast (CPU), the
    checkpoint keeping the flag so that select_action of the loaded policy runs in bfloat16 and returns
    float32. The converter's default (zero geometric goals: one slot per frame, stored by LeRobot as
    scalars) is trained by tests/test_scaleout_train.py's accelerate run; fp32 training with geometric
    slots by tests/test_policy_train.py."""
    monkeypatch.setenv("LIMO_CPU_BF16", "force")  # the bf16 path itself, even on a CPU that emulates it
    mission = write_ros1_mission(tmp_path / "m", Recording(duration_s=8.0, map_hz=2.0))
    root = tmp_path / "ds"
    with LimoDatasetWriter(
        "local/limo_converted",
        root,
        WriterConfig(image_height=40, image_width=60),
        geometric_goals_per_frame=1,
        label_frame=_straight_ahead_labeller,
        show_progress=False,
    ) as writer:
        writer.add_mission(GrandTourBagMission(mission))
    flags = [f"--policy.{k}={v}" for k, v in {**TINY_BACKBONE, **TINY_DECODER}.items()]
    command = [
        str(Path(sys.executable).with_name("lerobot-train")),
        "--policy.type=limo",
        "--dataset.repo_id=local/limo_converted",
        f"--dataset.root={root}",
        f"--output_dir={tmp_path / 'run'}",
        "--policy.image_size=[28, 42]",
        "--policy.device=cpu",
        "--policy.push_to_hub=false",
        "--policy.use_amp=true",
        "--steps=2",
        "--batch_size=4",
        "--num_workers=0",
        "--save_freq=2",
        "--log_freq=1",
        *flags,
    ]
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "WANDB_MODE": "disabled"}
    result = subprocess.run(command, capture_output=True, text=True, env=env, timeout=300)
    log = result.stdout + result.stderr
    assert result.returncode == 0, log[-4000:]
    assert "loss_teleop" in log and "loss_geometric" in log, log[-3000:]
    assert "Traceback" not in log and "libtorchcodec" not in log, log[-5000:]  # a good run is quiet
    model_dir = tmp_path / "run" / "checkpoints" / "000002" / "pretrained_model"
    assert (model_dir / "model.safetensors").is_file()

    import torch

    from lerobot_limo.modeling_limo import LimoPolicy

    policy = LimoPolicy.from_pretrained(model_dir)
    assert policy.config.use_amp
    batch = {
        "observation.images.front": torch.rand(1, 3, 28, 42),
        "observation.goal": torch.tensor([[2.0, 0.5, 0.1]]),
    }
    paths = policy.eval().select_action(batch)
    assert paths.dtype == torch.float32 and paths.shape == (1, 50, 3) and torch.isfinite(paths).all()
