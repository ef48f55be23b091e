"""The closed-loop env's and the baselines' bad-input contract under LeRobot's own CLI (README "Bad-input
contract"): a bad ``--env.*`` or ``--eval.*`` value is one line, ``error: <flag>: <range>``, exit 1, no
traceback; a weight-free baseline runs without LeRobot's false "random weights" / "infinite values"
warnings. lerobot-eval runs in-process (its ``main``, with ``sys.argv`` set as the console script sets it)."""

from __future__ import annotations

import json
import sys

import pytest

SMALL_ENV = [
    "--env.type=limo_nav",
    "--env.image_height=32",
    "--env.image_width=48",
    "--env.episode_time_s=2",
    "--env.world_size_m=16",
    "--env.bird_view=false",
]


def _lerobot_eval(monkeypatch, capfd, *argv):
    import logging

    from lerobot.scripts import lerobot_eval

    monkeypatch.setattr(sys, "argv", ["lerobot-eval", *argv])
    root = logging.getLogger()
    handlers, level = list(root.handlers), root.level
    try:
        lerobot_eval.main()
        code = 0
    except SystemExit as exc:
        code = exc.code
    finally:
        # LeRobot's init_logging replaces the root handlers with one on this test's captured stderr; later
        # tests must not log into that closed stream.
        root.handlers[:] = handlers
        root.setLevel(level)
    io = capfd.readouterr()
    return code, io.out + io.err


@pytest.mark.parametrize(
    ("flag", "message"),
    [
        ("--env.fps=0", "error: --env.fps=0: the replanning rate must be an integer >= 1 Hz"),
        ("--env.episode_time_s=-1", "error: --env.episode_time_s=-1.0: must be at least one step"),
        (
            "--env.difficulty=nonsense",
            "error: --env.difficulty='nonsense': expected one of open, mixed, cluttered",
        ),
        ("--eval.n_episodes=0", "error: --eval.n_episodes=0: must be an integer >= 1"),
        ("--env.control_hz=2", "error: --env.control_hz=2.0: must be >= --env.fps=6"),
        ("--policy.max_length_m=-1", "PreTrainedConfig: --policy.max_length_m=-1.0: must be > 0 m"),
        ("--env.world_size_m=12", "error: --env.world_size_m=12.0: must be >= 16 m"),
    ],
    ids=["fps", "episode-time", "difficulty", "n-episodes", "control-hz", "baseline-value", "world-size"],
)
def test_bad_env_values_are_one_line_under_lerobot_eval(monkeypatch, capfd, tmp_path, flag, message):
    out = tmp_path / "eval"
    code, text = _lerobot_eval(
        monkeypatch,
        capfd,
        "--policy.type=limo_straight_line",
        *SMALL_ENV,
        "--eval.batch_size=1",
        f"--output_dir={out}",
        flag,
    )
    assert code == 1
    assert "Traceback" not in text
    lines = [line for line in text.strip().splitlines() if "Imported third-party plugin" not in line]
    assert lines[-1].strip().startswith(message), lines[-3:]  # the policy field adds a first line
    assert not out.exists()


def test_weight_free_baseline_runs_without_false_lerobot_warnings(monkeypatch, capfd, tmp_path):
    out = tmp_path / "eval"
    code, text = _lerobot_eval(
        monkeypatch,
        capfd,
        "--policy.type=limo_straight_line",
        *SMALL_ENV,
        "--eval.n_episodes=1",
        "--eval.batch_size=1",
        f"--output_dir={out}",
    )
    assert code == 0, text[-3000:]
    assert "random weights" not in text and "infinite values" not in text
    info = json.loads((out / "eval_info.json").read_text())
    assert info["overall"]["n_episodes"] == 1


def test_the_filter_keeps_the_warnings_for_a_policy_with_weights(caplog):
    import logging

    from lerobot.envs.utils import env_to_policy_features  # noqa: F401  (LeRobot's factory path below)
    from lerobot.policies.factory import make_policy
    from limo_policy_helpers import TINY_BACKBONE, TINY_DECODER

    from lerobot_limo.configuration_limo import LimoConfig
    from lerobot_limo.envs import LimoNavConfig
    from lerobot_limo.envs.configuration import ConfigFlagError  # noqa: F401

    env = LimoNavConfig(image_height=28, image_width=42)
    config = LimoConfig(**TINY_BACKBONE, **TINY_DECODER, image_size=(28, 42), device="cpu")
    with caplog.at_level(logging.WARNING):
        make_policy(config, env_cfg=env)
    assert "Normalization modules inside the policy will have infinite values" in caplog.text
