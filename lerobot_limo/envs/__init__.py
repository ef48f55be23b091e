"""Closed-loop evaluation environments (layer 4): `--env.type=limo_nav` for lerobot-eval, and `rollout`.

Importing this package loads nothing: `lerobot_policy_limo` registers the env config with LeRobot, and the
environment (renderer, world generator) is imported when one is built. The names below are imported on
first use. The loop lives in envs/closed_loop.py (a submodule named `rollout` would shadow the function).
"""

from lerobot_limo.lazy_exports import lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(
    __name__,
    {"configuration": ("DIFFICULTIES", "LimoNavConfig"), "closed_loop": ("rollout",)},
)
