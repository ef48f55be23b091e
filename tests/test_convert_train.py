"""lerobot-train --policy.type=limo runs on a dataset written by the converter (bags -> writer -> train)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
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


# Zero geometric goals is the converter's default: one slot per frame, which LeRobot stores as scalars.
@pytest.mark.parametrize("geometric_goals", [0, 1], ids=["teleop_only", "with_geometric"])
def test_lerobot_train_on_converted_dataset(tmp_path, geometric_goals):
    mission = write_ros1_mission(tmp_path / "m", Recording(duration_s=8.0, map_hz=2.0))
    root = tmp_path / "ds"
    labeller = _straight_ahead_labeller if geometric_goals else None
    with LimoDatasetWriter(
        "local/limo_converted",
        root,
        WriterConfig(image_height=40, image_width=60),
        geometric_goals_per_frame=geometric_goals,
        label_frame=labeller,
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
    assert "loss_teleop" in log
    assert ("loss_geometric" in log) == bool(geometric_goals)
    assert (tmp_path / "run" / "checkpoints" / "000002" / "pretrained_model" / "model.safetensors").is_file()
