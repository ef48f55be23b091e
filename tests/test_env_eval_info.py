"""lerobot-eval's eval_info.json and the limo_nav exit hook (lerobot_limo/envs/recorder.py): the hook adds
the closed-loop metrics after a good run and leaves the file intact after a failed one."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import pytest

# A process shaped like lerobot-eval's end: the recorder is closed (it registers the hook), then the
# command writes eval_info.json (or fails, or writes half a file) and exits. A real vector env
# (gymnasium's CartPole) stands in for limo_nav: the hook depends only on the recorder's records.
SCRIPT = textwrap.dedent(
    """
    import sys
    from pathlib import Path

    import gymnasium as gym

    from lerobot_limo.envs.recorder import LimoNavRecorder

    out, mode = Path(sys.argv[1]), sys.argv[2]
    recorder = LimoNavRecorder(gym.vector.SyncVectorEnv([lambda: gym.make("CartPole-v1")]), out)
    recorder.records = [
        {"rollout": 0, "env_index": 0, "success": True, "collision": False, "outcome": "success",
         "spl": 0.8, "geodesic_m": 3.0, "distance_driven_m": 3.75, "time_s": 4.0},
    ]
    recorder.close()
    if mode == "half_written":
        (out / "eval_info.json").write_text('{"overall": {"n_episodes": ')
        sys.exit(0)
    (out / "eval_info.json").write_text('{"overall": {"n_episodes": 1, "pc_success": 100.0}}')
    if mode == "fails":
        raise RuntimeError("the eval failed after writing eval_info.json")
    """
)


def _run(tmp_path, mode):
    return subprocess.run(
        [sys.executable, "-c", SCRIPT, str(tmp_path), mode], capture_output=True, text=True, timeout=300
    )


def test_a_good_eval_gets_the_limo_nav_metrics(tmp_path):
    result = _run(tmp_path, "good")
    assert result.returncode == 0, result.stderr[-2000:]
    info = json.loads((tmp_path / "eval_info.json").read_text())
    assert info["overall"] == {"n_episodes": 1, "pc_success": 100.0}  # LeRobot's keys are kept
    assert info["limo_nav"]["success_pct"] == 100.0 and info["limo_nav"]["spl_pct"] == pytest.approx(80.0)
    assert [e["outcome"] for e in info["limo_nav"]["per_episode"]] == ["success"]


@pytest.mark.parametrize("mode", ["fails", "half_written"])
def test_a_failed_eval_leaves_eval_info_intact(tmp_path, mode):
    result = _run(tmp_path, mode)
    written = (tmp_path / "eval_info.json").read_text()
    if mode == "fails":
        assert result.returncode == 1 and "the eval failed" in result.stderr
        assert written == '{"overall": {"n_episodes": 1, "pc_success": 100.0}}'
    else:
        assert result.returncode == 0, result.stderr[-2000:]
        assert written == '{"overall": {"n_episodes": '
        assert "eval_info.json left unchanged" in result.stderr
    assert (tmp_path / "limo_nav_episodes.json").is_file()  # the records are kept beside it
