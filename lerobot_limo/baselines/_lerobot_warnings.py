"""LeRobot's two start-up warnings that are false for the weight-free baselines, and only for them.

``lerobot-eval --policy.type=limo_straight_line`` (or ``limo_planner``) without ``--policy.path`` makes
LeRobot 0.6.1 warn twice:

- ``lerobot.configs.eval.EvalPipelineConfig.__post_init__``: "No pretrained path was provided, evaluated
  policy will be built from scratch (random weights)" (whenever ``--policy.path`` is absent);
- ``lerobot.policies.factory.make_policy``: "You are instantiating a policy from scratch ... Normalization
  modules inside the policy will have infinite values ..." (whenever ``cfg.pretrained_path`` is empty and
  the features come from an environment).

Both read only the path: LeRobot has no field a config could set to say "this policy has no weights and
normalises nothing". Setting ``pretrained_path`` would make LeRobot load weights and processors from it. So
the baselines declare themselves here instead: `BaselineConfig.weight_free` is True, and a filter on the two
loggers drops exactly these two messages while the policy config being built is weight-free (it looks at
the config LeRobot is handling in the frames that log them). Every other message, and these two for any
other policy, pass unchanged.
"""

from __future__ import annotations

import logging
import sys

FALSE_FOR_WEIGHT_FREE = (
    "No pretrained path was provided, evaluated policy will be built from scratch",
    "You are instantiating a policy from scratch and its features are parsed from an environment",
)
LOGGERS = ("lerobot.configs.eval", "")  # make_policy logs on the root logger (logging.warning)


def _config_in_frame(frame) -> object | None:
    """The policy config LeRobot is handling in ``frame``: ``cfg`` of make_policy, ``self.policy`` of
    EvalPipelineConfig.__post_init__."""
    local = frame.f_locals
    if "cfg" in local and hasattr(local["cfg"], "type"):
        return local["cfg"]
    owner = local.get("self")
    return getattr(owner, "policy", None) if owner is not None else None


def building_weight_free_policy(max_depth: int = 30) -> bool:
    frame = sys._getframe(2)
    for _ in range(max_depth):
        if frame is None:
            return False
        if frame.f_globals.get("__name__", "").startswith("lerobot."):
            config = _config_in_frame(frame)
            if config is not None:
                return bool(getattr(config, "weight_free", False))
        frame = frame.f_back
    return False


class WeightFreeWarningFilter(logging.Filter):
    """Drops LeRobot's random-weights and infinite-normalisation warnings for weight-free policies."""

    def filter(self, record: logging.LogRecord) -> bool:
        if record.levelno != logging.WARNING:
            return True
        message = record.getMessage()
        if not message.startswith(FALSE_FOR_WEIGHT_FREE):
            return True
        return not building_weight_free_policy()


_FILTER = WeightFreeWarningFilter()


def install() -> None:
    """Add the filter to the two loggers (idempotent)."""
    for name in LOGGERS:
        logger = logging.getLogger(name)
        if _FILTER not in logger.filters:
            logger.addFilter(_FILTER)
