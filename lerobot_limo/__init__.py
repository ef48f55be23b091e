"""LiMo (Less Is More) visual navigation for LeRobot.

Importing the package registers the "limo" policy type (LimoConfig), its "one_cycle" scheduler and its
processor steps with LeRobot. The network itself (modeling_limo, transformers) is imported only when a
policy is built.
"""

from lerobot_limo import configuration_limo, processor_limo  # noqa: F401  (registration side effects)
from lerobot_limo.configuration_limo import LimoConfig

__all__ = ["LimoConfig"]
