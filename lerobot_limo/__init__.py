"""LiMo (Less Is More) visual navigation for LeRobot.

Importing the package registers the "limo" policy type (LimoConfig), its "one_cycle" scheduler and its
processor steps with LeRobot, the weight-free baseline policy types "limo_straight_line" and "limo_planner"
and the closed-loop environment "limo_nav" (`--env.type=limo_nav`). The network itself (modeling_limo,
transformers) and the environment's simulator are imported only when a policy or an env is built.
"""

from lerobot_limo import baselines, configuration_limo, envs, processor_limo  # noqa: F401  (registration)
from lerobot_limo.configuration_limo import LimoConfig

__all__ = ["LimoConfig"]
