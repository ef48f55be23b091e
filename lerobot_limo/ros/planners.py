"""The policy behind ``limo-ros``, built as lerobot-eval builds it, behind one call: views + goal -> path.

- a LiMo checkpoint (``--policy.path``): `runtime.backends.load_policy` and `TorchPaths` (the checkpoint's
  own processors, ``use_amp`` honoured), exactly as ``limo-infer``;
- ``--policy.type=limo`` without a path: random weights (LeRobot's `make_policy` on the limo_nav features),
  for timing only;
- ``--policy.type=limo_straight_line``: the weight-free baseline (no image needed; the node still requires
  fresh images, so a silent camera stops the robot whatever the policy);
- ``--policy.type=limo_planner``: the geometric MPPI planner on the robot-centric elevation map.
"""

from __future__ import annotations

import logging

import numpy as np
import torch

from lerobot_limo.dataset_schema import ELEVATION_KEY, GOAL_KEY, NUM_WAYPOINTS

logger = logging.getLogger(__name__)
SUPPORTED_TYPES = ("limo", "limo_straight_line", "limo_planner")


class PolicyPlanner:
    """``planner(views, goal) -> (50, 3)`` path in the robot frame at the image time.

    Args:
        policy_config: the parsed ``--policy`` (its ``pretrained_path`` set for ``--policy.path``).
        device: overrides the config's device when given.
    """

    def __init__(self, policy_config, device: str | None = None):
        from lerobot.policies.factory import make_policy

        from lerobot_limo.envs.configuration import LimoNavConfig
        from lerobot_limo.runtime.backends import TorchPaths, load_policy

        kind = policy_config.type
        if kind not in SUPPORTED_TYPES:
            raise ValueError(
                f"--policy.type={kind} is not supported by limo-ros; expected a LiMo checkpoint "
                f"(--policy.path) or one of {SUPPORTED_TYPES}"
            )
        device = device or policy_config.device or "cpu"
        self.kind = kind
        self.needs_elevation = kind == "limo_planner"
        self.cameras: tuple[str, ...] = tuple(getattr(policy_config, "cameras", ("front",)))
        self.use_amp = bool(getattr(policy_config, "use_amp", False))
        pretrained = getattr(policy_config, "pretrained_path", None)
        if kind == "limo" and pretrained:
            policy = load_policy(str(pretrained), device=device, use_amp=policy_config.use_amp)
            self.cameras = tuple(policy.config.cameras)
            self._paths = TorchPaths(policy, str(pretrained))
        else:
            policy_config.device = device
            env = LimoNavConfig(cameras=list(self.cameras), with_elevation=self.needs_elevation)
            policy = make_policy(policy_config, env_cfg=env).eval()
            if kind == "limo":
                logger.warning("--policy.type=limo without --policy.path: random weights (timing only)")
                self._paths = TorchPaths(policy)
            else:
                self._paths = self._baseline(policy)
        self.policy = policy

    @staticmethod
    def _baseline(policy):
        def paths(views: list[np.ndarray], goals: np.ndarray, elevation: np.ndarray | None) -> np.ndarray:
            batch = {GOAL_KEY: torch.as_tensor(np.asarray(goals, dtype=np.float32).reshape(-1, 3))}
            if elevation is not None:
                batch[ELEVATION_KEY] = torch.as_tensor(np.asarray(elevation, dtype=np.float32))[None]
            with torch.inference_mode():
                return policy.predict_action_chunk(batch).cpu().numpy()

        return paths

    def __call__(
        self, views: list[np.ndarray], goal: np.ndarray, elevation: np.ndarray | None = None
    ) -> np.ndarray:
        """The path ``(50, 3)`` [x, y, yaw] to ``goal`` [x, y, yaw] (robot frame) from RGB ``views`` (and, for
        limo_planner, the robot-centric elevation map ``(200, 200)``)."""
        goals = np.asarray(goal, dtype=np.float32)[None]
        raw = self._paths(views, goals, elevation) if self.kind != "limo" else self._paths(views, goals)
        paths = np.asarray(raw, dtype=np.float64)
        path = paths.reshape(-1, paths.shape[-2], 3)[0]
        if path.shape != (NUM_WAYPOINTS, 3):
            raise RuntimeError(
                f"the policy returned a path of shape {path.shape}, expected ({NUM_WAYPOINTS}, 3)"
            )
        return path
