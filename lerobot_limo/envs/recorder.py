"""The vector env lerobot-eval gets for `limo_nav`, and the closed-loop metrics it records.

LeRobot's eval loop only reads rewards and ``is_success``. The recorder wraps the vector env and keeps, for
every episode LeRobot counts (the first episode of each sub-env after each rollout's reset), the env's
record: outcome, SPL term, geodesic and driven distances. `summarize` turns them into the closed-loop
metrics (docs/DESIGN.md 5):

- success %: the episode reached the goal (within the success radius) before any collision or the limit;
- collision %: the footprint touched an obstacle of the true map;
- SPL %: mean of S_i l_i / max(p_i, l_i), l_i the geodesic start-to-goal distance, p_i the distance driven.

Under lerobot-eval with ``--output_dir=OUT`` the recorder writes ``OUT/limo_nav_episodes.json`` when the env
is closed, and, once lerobot-eval has written ``OUT/eval_info.json`` (just after closing the envs), adds a
``"limo_nav"`` entry beside LeRobot's keys: the metrics above over the same ``n_episodes`` and one record per
episode. Sub-envs freeze after their episode (LeRobot's `FreezeAfterEpisodeEnd`), so a batch costs only
its episodes' own steps.

Why an exit hook: lerobot-eval builds eval_info.json from its own aggregates and writes it after closing
the envs, as the last thing it does; an env has no say in its content (LeRobot's own keys already hold the
closed-loop success and, through the reward, the SPL). Adding the ``"limo_nav"`` entry to that file is only
possible once it exists, so `LimoNavRecorder.close` registers `merge_at_exit`. The hook is the only
process-wide effect of the environment, and it is careful: it does nothing when the command ends with an
uncaught exception (a failed eval), when eval_info.json predates the run, or when that file is not valid
JSON (a warning says so); the file is replaced atomically, never half-written. The same records are always
in ``limo_nav_episodes.json``.
"""

from __future__ import annotations

import atexit
import functools
import json
import logging
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

from lerobot_limo.io_utils import json_default, write_json

EPISODES_FILE = "limo_nav_episodes.json"
EVAL_INFO_KEY = "limo_nav"
logger = logging.getLogger(__name__)


def _make_env(config):
    from lerobot.envs.utils import FreezeAfterEpisodeEnd

    from lerobot_limo.envs.limo_nav import LimoNavEnv

    return FreezeAfterEpisodeEnd(LimoNavEnv(config))


def summarize(records: list[dict]) -> dict:
    """Closed-loop metrics in percent (and counts) over episode records."""
    n = len(records)
    if n == 0:
        return {
            "n_episodes": 0,
            "success_pct": float("nan"),
            "collision_pct": float("nan"),
            "spl_pct": float("nan"),
        }

    def pct(key):
        return 100.0 * float(np.mean([float(r[key]) for r in records]))

    return {
        "n_episodes": n,
        "success_pct": pct("success"),
        "collision_pct": pct("collision"),
        "timeout_pct": 100.0 * float(np.mean([r["outcome"] == "timeout" for r in records])),
        "spl_pct": pct("spl"),
        "mean_geodesic_m": float(np.mean([r["geodesic_m"] for r in records])),
        "mean_distance_driven_m": float(np.mean([r["distance_driven_m"] for r in records])),
        "mean_time_s": float(np.mean([r["time_s"] for r in records])),
    }


class LimoNavRecorder(gym.vector.VectorWrapper):
    """Forwards everything to the vector env and records the episodes LeRobot's eval loop counts."""

    def __init__(self, env: gym.vector.VectorEnv, output_dir: str | Path | None = None):
        super().__init__(env)
        self.records: list[dict] = []
        self._rollout = -1
        self._pending = np.zeros(env.num_envs, dtype=bool)
        self.output_dir = Path(output_dir) if output_dir else None
        self.created = time.time()
        self._closed_once = False

    # LeRobot's rollout calls these on the vector env; VectorWrapper does not forward them.
    def call(self, name, *args, **kwargs):
        return self.env.call(name, *args, **kwargs)

    def get_attr(self, name):
        return self.env.get_attr(name)

    def set_attr(self, name, values):
        return self.env.set_attr(name, values)

    def reset(self, *, seed=None, options=None):
        # LeRobot is imported where it is used: the module itself stays light (it is loaded by lerobot-eval's
        # exit hook and by scripts that only read or write the records).
        from lerobot.envs.utils import NEW_ROLLOUT_OPTION

        out = self.env.reset(seed=seed, options=options)
        if options is None or options.get(NEW_ROLLOUT_OPTION, True):
            self._rollout += 1
            self._pending[:] = True
        return out

    def step(self, actions):
        obs, reward, terminated, truncated, info = self.env.step(actions)
        finished = (np.asarray(terminated) | np.asarray(truncated)) & self._pending
        if finished.any():
            records = self.env.call("episode_record")
            for i in np.flatnonzero(finished):
                self.records.append({"rollout": self._rollout, "env_index": int(i), **records[i]})
            self._pending &= ~finished
        return obs, reward, terminated, truncated, info

    def episodes(self) -> list[dict]:
        """Records in LeRobot's episode order (rollout by rollout, sub-env by sub-env)."""
        return sorted(self.records, key=lambda r: (r["rollout"], r["env_index"]))

    def close(self, **kwargs):
        if not self._closed_once and self.output_dir is not None and self.records:
            self._closed_once = True
            episodes = self.episodes()
            self.output_dir.mkdir(parents=True, exist_ok=True)
            write_json(
                self.output_dir / EPISODES_FILE, {"summary": summarize(episodes), "episodes": episodes}
            )
            atexit.register(merge_at_exit, self.output_dir, self.created)
        return self.env.close(**kwargs)


def merge_at_exit(output_dir: str | Path, not_before: float) -> bool:
    """The exit hook of `LimoNavRecorder.close`: `merge_into_eval_info` after a command that succeeded.

    Python sets ``sys.last_exc`` when the program ends with an uncaught exception, before exit hooks run;
    then the eval failed and eval_info.json (whatever it holds) is left as it is. An unreadable
    eval_info.json is left as it is too, with a warning.
    """
    if getattr(sys, "last_exc", None) is not None:
        return False
    try:
        return merge_into_eval_info(output_dir, not_before)
    except (OSError, ValueError) as err:  # ValueError: json.JSONDecodeError
        print(
            f"limo_nav: eval_info.json left unchanged, could not add the limo_nav metrics: {err}",
            file=sys.stderr,
        )
        return False


def merge_into_eval_info(output_dir: str | Path, not_before: float = 0.0) -> bool:
    """Add the ``"limo_nav"`` metrics to ``output_dir/eval_info.json`` (LeRobot's first ``n_episodes``).

    Returns False (and changes nothing) when either file is missing or eval_info.json predates the run.
    """
    output_dir = Path(output_dir)
    info_path, episodes_path = output_dir / "eval_info.json", output_dir / EPISODES_FILE
    if not info_path.exists() or not episodes_path.exists() or info_path.stat().st_mtime < not_before:
        return False
    info = json.loads(info_path.read_text())
    episodes = json.loads(episodes_path.read_text())["episodes"]
    n = int(info.get("overall", {}).get("n_episodes", len(episodes)))
    counted = episodes[:n]
    info[EVAL_INFO_KEY] = {**summarize(counted), "per_episode": counted}
    write_json(info_path, json.loads(json.dumps(info, default=json_default)))
    return True


def _output_dir_from_command_line() -> str | None:
    """``--output_dir`` of the running lerobot command (lerobot-eval), if one was given."""
    from lerobot.configs.parser import parse_arg

    return parse_arg("output_dir", sys.argv[1:])


def make_vector_env(
    config,
    n_envs: int,
    use_async_envs: bool = False,
    output_dir: str | Path | None = None,
    output_dir_from_command_line: bool = True,
):
    """`n_envs` frozen-after-episode `LimoNavEnv` in a Sync or Async vector env, wrapped in the recorder.

    Without ``output_dir`` the recorder writes where the command line's ``--output_dir`` (lerobot-eval's)
    points, unless ``output_dir_from_command_line`` is False (then it writes nothing)."""
    if n_envs < 1:
        raise ValueError(f"n_envs must be >= 1, got {n_envs}")
    fns = [functools.partial(_make_env, config) for _ in range(n_envs)]
    mode = gym.vector.AutoresetMode.SAME_STEP
    if use_async_envs and n_envs > 1:
        vec = gym.vector.AsyncVectorEnv(fns, context="forkserver", autoreset_mode=mode)
    else:
        vec = gym.vector.SyncVectorEnv(fns, autoreset_mode=mode)
    if output_dir is None and output_dir_from_command_line:
        output_dir = _output_dir_from_command_line()
    return LimoNavRecorder(vec, output_dir)
