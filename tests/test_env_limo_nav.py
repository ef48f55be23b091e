"""The limo_nav closed-loop environment: observations, goal re-expression, episode ends, reproducibility,
the baselines through the `rollout` API and a real lerobot-eval run."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from lerobot_limo import se2
from lerobot_limo.envs import LimoNavConfig
from lerobot_limo.envs.configuration import ConfigFlagError
from lerobot_limo.envs.limo_nav import LimoNavEnv
from lerobot_limo.evaluation.methods import straight_line_paths

SMALL = {"image_height": 32, "image_width": 48, "world_size_m": 16.0, "episode_time_s": 12.0}


def straight(obs) -> np.ndarray:
    return straight_line_paths(torch.from_numpy(obs["goal"][None]).float())[0].numpy().ravel()


def run_episode(env: LimoNavEnv, seed: int, policy=straight) -> tuple[list, dict]:
    obs, _ = env.reset(seed=seed)
    trace = [obs]
    while True:
        obs, reward, terminated, truncated, info = env.step(policy(obs))
        trace.append(obs)
        if terminated or truncated:
            return trace, {**env.episode_record, "reward": reward, "terminated": terminated}


@pytest.fixture(scope="module")
def env():
    return LimoNavEnv(LimoNavConfig(**SMALL))


def test_observation_layout(env):
    obs, info = env.reset(seed=3)
    assert obs["pixels"]["front"].shape == (32, 48, 3) and obs["pixels"]["front"].dtype == np.uint8
    assert obs["agent_pos"].shape == (3,) and obs["goal"].shape == (3,)
    assert obs["elevation"].shape == (200, 200)
    assert env.observation_space.contains(obs)
    assert not info["is_success"] and info["geodesic_m"] > env.config.success_radius_m
    frame = env.render()
    assert frame.shape == (32, 48 + 32, 3)  # camera view + bird's-eye panel


def test_goal_is_reexpressed_in_the_robot_frame_after_motion(env):
    obs, _ = env.reset(seed=5)
    goal_world = env.episode.goal.copy()
    np.testing.assert_allclose(obs["goal"], se2.relative(obs["agent_pos"], goal_world), atol=1e-5)
    # Drive along a left arc of 1.5 m radius: the goal stays put in the world.
    theta = 0.04 * np.arange(1, 51)
    turn = np.stack([1.5 * np.sin(theta), 1.5 * (1 - np.cos(theta)), theta], axis=1)
    for _ in range(3):
        obs, *_ = env.step(turn.ravel())
    assert np.linalg.norm(obs["agent_pos"][:2] - env.episode.start[:2]) > 0.02
    assert abs(se2.wrap_angle(obs["agent_pos"][2] - env.episode.start[2])) > 0.1
    np.testing.assert_allclose(obs["goal"], se2.relative(obs["agent_pos"], goal_world), atol=1e-4)
    assert not np.allclose(obs["goal"], se2.relative(env.episode.start, goal_world), atol=1e-2)
    # The bird's-eye panel draws the way driven: one point per step, ending at the robot.
    trail = env.episode.trail
    assert len(trail) == 3
    np.testing.assert_allclose(trail[-1], obs["agent_pos"][:2], atol=1e-5)
    with_trail = env.bird_view(240)
    env.episode.trail = []
    assert (with_trail != env.bird_view(240)).any()


def test_a_collision_ends_the_episode():
    env = LimoNavEnv(LimoNavConfig(**SMALL))
    env.reset(seed=1)
    # Put an obstacle right ahead of the robot and drive into it.
    pose = env.episode.pose
    ahead = se2.transform_points(pose, np.array([[1.2, 0.0]]))[0]
    ij = env.gridmap.cell_of(ahead)
    env.world.obstacle[ij[0] - 3 : ij[0] + 4, ij[1] - 3 : ij[1] + 4] = True
    path = np.array([[0.1 * k, 0.0, 0.0] for k in range(1, 51)])
    for _ in range(40):
        _, reward, terminated, truncated, info = env.step(path.ravel())
        if terminated or truncated:
            break
    assert terminated and not truncated
    assert info["is_collision"] and not info["is_success"] and reward == 0.0
    assert env.episode_record["outcome"] == "collision"
    with pytest.raises(RuntimeError, match="ended"):
        env.step(path.ravel())


def test_success_ends_with_the_spl_term_as_reward_and_a_time_limit_truncates():
    env = LimoNavEnv(LimoNavConfig(**SMALL, world_seed=0, difficulty="mixed"))
    outcomes = {}
    for seed in range(8):
        _, record = run_episode(env, seed)
        outcomes.setdefault(record["outcome"], record)
    assert "success" in outcomes
    s = outcomes["success"]
    assert s["terminated"] and s["reward"] == pytest.approx(s["spl"]) and 0 < s["spl"] <= 1
    assert s["final_distance_m"] <= env.config.success_radius_m
    stand_still = LimoNavEnv(LimoNavConfig(**{**SMALL, "episode_time_s": 1.0}))
    _, record = run_episode(stand_still, 0, policy=lambda obs: np.zeros(150))
    assert record["outcome"] == "timeout" and not record["terminated"] and record["steps"] == 6


def test_seeds_make_episodes_reproducible():
    a, b = LimoNavEnv(LimoNavConfig(**SMALL)), LimoNavEnv(LimoNavConfig(**SMALL))
    trace_a, rec_a = run_episode(a, 11)
    trace_b, rec_b = run_episode(b, 11)
    assert rec_a == rec_b
    np.testing.assert_array_equal(trace_a[-1]["pixels"]["front"], trace_b[-1]["pixels"]["front"])
    _, rec_c = run_episode(a, 12)
    assert rec_c["start"] != rec_a["start"]


def test_bad_actions_and_configs():
    env = LimoNavEnv(LimoNavConfig(**SMALL))
    env.reset(seed=0)
    with pytest.raises(ValueError, match="50 x 3"):
        env.step(np.zeros(10))
    env.step(np.full(150, np.nan))  # a broken prediction: the robot stands still
    assert env.episode.invalid_actions == 1 and env.episode.driven_m == 0.0
    with pytest.raises(ConfigFlagError, match="difficulty"):
        LimoNavConfig(difficulty="hard")
    with pytest.raises(ConfigFlagError, match="control_hz"):
        LimoNavConfig(fps=6, control_hz=3)


def test_rollout_api_runs_the_baselines_and_reports_closed_loop_metrics():
    from lerobot_limo.baselines.configuration_limo_planner import LimoPlannerConfig
    from lerobot_limo.baselines.configuration_limo_straight_line import LimoStraightLineConfig
    from lerobot_limo.baselines.modeling_limo_planner import LimoPlannerPolicy
    from lerobot_limo.baselines.modeling_limo_straight_line import LimoStraightLinePolicy
    from lerobot_limo.envs import rollout
    from lerobot_limo.planning import PlannerConfig

    cfg = LimoNavConfig(**{**SMALL, "episode_time_s": 6.0})
    line = rollout(LimoStraightLinePolicy(LimoStraightLineConfig(device="cpu")), cfg, 3, seed=0, batch_size=2)
    metrics = line["limo_nav"]
    assert metrics["n_episodes"] == 3 and len(metrics["per_episode"]) == 3
    assert [e["seed"] for e in metrics["per_episode"]] == [0, 1, 2]
    lerobot_success = [e["success"] for e in line["lerobot"]["per_episode"]]
    assert lerobot_success == [e["success"] for e in metrics["per_episode"]]
    assert line["lerobot"]["aggregated"]["avg_sum_reward"] * 100 == pytest.approx(metrics["spl_pct"])
    light = PlannerConfig(population_size=32, num_iterations=2)
    planner = LimoPlannerPolicy(LimoPlannerConfig(device="cpu", planner=light))
    out = rollout(planner, LimoNavConfig(**{**SMALL, "episode_time_s": 1.0}), 1, seed=0)
    assert out["limo_nav"]["per_episode"][0]["distance_driven_m"] > 0.1
    with pytest.raises(KeyError, match="with_elevation"):
        rollout(planner, LimoNavConfig(**{**SMALL, "episode_time_s": 1.0, "with_elevation": False}), 1)


def test_lerobot_eval_runs_a_tiny_limo_checkpoint_and_writes_eval_info(tmp_path):
    # LeRobot's defaults: two async sub-env processes (forkserver), videos of the episodes.
    from limo_policy_helpers import save_tiny_checkpoint

    checkpoint = save_tiny_checkpoint(tmp_path / "ckpt", num_slots=1)
    out = tmp_path / "eval"
    command = [
        sys.executable,
        "-m",
        "lerobot.scripts.lerobot_eval",
        f"--policy.path={checkpoint}",
        "--policy.device=cpu",
        "--env.type=limo_nav",
        "--env.image_height=32",
        "--env.image_width=48",
        "--env.world_size_m=16",
        "--env.episode_time_s=2",
        "--eval.n_episodes=2",
        "--eval.batch_size=2",
        f"--output_dir={out}",
    ]
    result = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-3000:]
    info = json.loads((out / "eval_info.json").read_text())
    assert info["overall"]["n_episodes"] == 2 and "pc_success" in info["overall"]
    assert len(info["per_task"][0]["metrics"]["successes"]) == 2
    closed_loop = info["limo_nav"]
    assert closed_loop["n_episodes"] == 2 and len(closed_loop["per_episode"]) == 2
    for key in ("success_pct", "collision_pct", "spl_pct"):
        assert 0.0 <= closed_loop[key] <= 100.0
    assert [e["seed"] for e in closed_loop["per_episode"]] == [1000, 1001]  # lerobot-eval's --seed=1000
    videos = info["overall"]["video_paths"]
    assert videos and Path(videos[0]).exists()
    assert math.isfinite(closed_loop["mean_distance_driven_m"])
