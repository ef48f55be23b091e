"""Training at scale: lerobot-train --policy.type=limo under ``accelerate launch`` (2 CPU processes, DDP).

LeRobot 0.6.1's lerobot-train creates its own ``Accelerator`` (``cpu=True`` when ``--policy.device=cpu``)
and records the world size in each checkpoint. ``accelerate launch --multi_gpu --num_processes=N`` starts N
processes through torchrun; on CPU they join a gloo process group (on N GPUs the same command gives DDP on
NCCL). ``accelerate launch --cpu --num_processes=2`` is not a multi-process launch: without an MPI hostfile
accelerate 1.16 starts a single process, which this test would catch (world size 1).
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
from convert_testing import Recording, write_ros1_mission
from lerobot.common.train_utils import load_training_num_processes
from limo_policy_helpers import TINY_BACKBONE, TINY_DECODER

from converters.grandtour_bags import GrandTourBagMission
from converters.to_lerobot import LimoDatasetWriter, WriterConfig


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# PyTorch's known teardown race (pytorch/pytorch#56297, benchmarks/RESULTS.md "Test suite"): now and then a
# rank hangs at interpreter exit in ~ProcessGroupGloo, after training and the checkpoint are done.
EXIT_HANG = "a rank hung at exit in PyTorch's gloo process-group teardown (pytorch/pytorch#56297)"


def _run_in_own_session(
    command, env, timeout_s: float, checkpoint: Path, exit_grace_s: float = 60.0
) -> tuple[int | None, str]:
    """Run the launcher in its own session; returns its exit code and output.

    Past ``timeout_s`` without a finished training, kill it with its rank processes (killing only the
    launcher would leave the ranks running) and fail. A run whose training ended and wrote its checkpoint
    but that has not exited ``exit_grace_s`` later is the teardown race: killed, returned with ``None``.
    """
    with tempfile.TemporaryFile("w+") as out:
        proc = subprocess.Popen(
            command, stdout=out, stderr=subprocess.STDOUT, text=True, env=env, start_new_session=True
        )
        trained, deadline = False, time.monotonic() + timeout_s
        try:
            while proc.poll() is None and time.monotonic() < deadline:
                if not trained and (checkpoint / "pretrained_model" / "model.safetensors").is_file():
                    out.seek(0)
                    if "End of training" in out.read():
                        trained, deadline = True, time.monotonic() + exit_grace_s
                time.sleep(0.5)
        except BaseException:
            os.killpg(proc.pid, signal.SIGKILL)
            raise
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
            out.seek(0)
            if not trained:
                pytest.fail(
                    f"accelerate launch ran past {timeout_s} s before training ended:\n{out.read()[-3000:]}"
                )
            return None, out.read()
        out.seek(0)
        return proc.returncode, out.read()


def test_accelerate_two_cpu_processes_train_limo(tmp_path):
    root = tmp_path / "ds"
    small = WriterConfig(image_height=40, image_width=60)
    with LimoDatasetWriter("local/limo_accel", root, small, show_progress=False) as writer:
        writer.add_mission(GrandTourBagMission(write_ros1_mission(tmp_path / "m", Recording(duration_s=6.0))))
    flags = [f"--policy.{k}={v}" for k, v in {**TINY_BACKBONE, **TINY_DECODER}.items()]
    command = [
        sys.executable,
        "-m",
        "accelerate.commands.launch",
        "--multi_gpu",  # the torchrun launcher; no GPU needed, lerobot-train picks gloo on CPU
        "--num_processes=2",
        "--num_machines=1",
        "--mixed_precision=no",
        "--dynamo_backend=no",
        f"--main_process_port={_free_port()}",
        str(Path(sys.executable).with_name("lerobot-train")),
        "--policy.type=limo",
        "--dataset.repo_id=local/limo_accel",
        f"--dataset.root={root}",
        f"--output_dir={tmp_path / 'run'}",
        "--policy.image_size=[28, 42]",
        "--policy.device=cpu",
        "--policy.push_to_hub=false",
        "--steps=3",
        "--batch_size=2",
        "--num_workers=0",
        "--save_freq=3",
        "--log_freq=1",
        *flags,
    ]
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "WANDB_MODE": "disabled", "OMP_NUM_THREADS": "1"}
    checkpoint = tmp_path / "run" / "checkpoints" / "000003"
    returncode, log = _run_in_own_session(command, env, timeout_s=400, checkpoint=checkpoint)
    assert returncode in (0, None), log[-4000:]
    # The converter's default dataset (zero geometric goals: one slot per frame, which LeRobot stores as
    # scalars) trains on the teleop loss alone.
    assert "loss_teleop" in log and "loss_geometric" not in log, log[-4000:]
    assert (checkpoint / "pretrained_model" / "model.safetensors").is_file()
    assert load_training_num_processes(checkpoint) == 2  # the world size LeRobot recorded: 2 DDP processes
    if returncode is None:  # everything above held; only the exit hung (upstream, not this project's code)
        pytest.xfail(EXIT_HANG)


def test_logged_keys_do_not_depend_on_the_batch():
    """Under accelerate every rank must log the same keys (lerobot-train reduces each across processes)."""
    import torch
    from limo_policy_helpers import random_batch, tiny_config

    from lerobot_limo.modeling_limo import LimoPolicy

    policy = LimoPolicy(tiny_config(num_slots=3, dropout=0.0)).train()
    batch = random_batch(policy.config, batch_size=2, num_slots=3)
    with_both = batch["observation.goal_source"].clone()
    with_both[:, 0], with_both[:, 1:] = 0, 1
    teleop_only = torch.full_like(with_both, -1)
    teleop_only[:, 0] = 0
    keys = []
    for sources in (with_both, teleop_only, torch.full_like(with_both, -1)):
        _, logs = policy.forward({**batch, "observation.goal_source": sources})
        keys.append(sorted(logs))
    assert keys[0] == keys[1] == keys[2]
    assert {"loss_teleop", "loss_geometric", "final_waypoint_error_m"} <= set(keys[0])


_HANGS_AFTER = """
import pathlib, sys, time
if sys.argv[1] == "trains":
    model = pathlib.Path(sys.argv[2]) / "pretrained_model" / "model.safetensors"
    model.parent.mkdir(parents=True)
    model.write_bytes(b"weights")
    print("End of training", flush=True)
time.sleep(600)
"""


def test_a_launch_hanging_after_training_is_killed_and_told_apart(tmp_path):
    checkpoint = tmp_path / "checkpoints" / "000003"
    hangs = [sys.executable, "-c", _HANGS_AFTER]
    started = time.monotonic()
    returncode, log = _run_in_own_session(
        [*hangs, "trains", str(checkpoint)], {}, 30, checkpoint, exit_grace_s=1
    )
    assert returncode is None and "End of training" in log  # the teardown race: training itself is checked
    with pytest.raises(pytest.fail.Exception, match="before training ended"):
        _run_in_own_session([*hangs, "stalls", str(checkpoint.parent / "x")], {}, 2, checkpoint.parent / "x")
    assert time.monotonic() - started < 30  # both were killed, not waited for
