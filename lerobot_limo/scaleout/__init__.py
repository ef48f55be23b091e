"""Scale-out of conversion and labelling on datatrove executors, with LeRobot's dataset aggregation.

See :mod:`lerobot_limo.scaleout.pipeline` (stages, resume rules) and the README's "Scale-out" section.
"""

from lerobot_limo.scaleout.config import ExecutorConfig

__all__ = ["ExecutorConfig"]
