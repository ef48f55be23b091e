"""Closed-loop evaluation environments (layer 4): `--env.type=limo_nav` for lerobot-eval, and `rollout`.

Importing this package registers the env config only; the environment (renderer, world generator) is
imported when one is built.
"""

from lerobot_limo.envs.configuration import DIFFICULTIES, LimoNavConfig


# The loop lives in envs/closed_loop.py: a submodule named `rollout` would replace this function on the
# package as soon as it is first imported.
def rollout(*args, **kwargs):
    """See `lerobot_limo.envs.closed_loop.rollout` (imported lazily: it loads LeRobot's eval script)."""
    from lerobot_limo.envs.closed_loop import rollout as _rollout

    return _rollout(*args, **kwargs)


__all__ = ["DIFFICULTIES", "LimoNavConfig", "rollout"]
