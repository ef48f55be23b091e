"""`--policy.type=limo_straight_line`: the straight-line baseline of paper IV-C as a LeRobot policy."""

from __future__ import annotations

from dataclasses import dataclass

from lerobot.configs import PreTrainedConfig

from lerobot_limo.baselines._common import BaselineConfig
from lerobot_limo.dataset_schema import NUM_WAYPOINTS
from lerobot_limo.envs.configuration import ConfigFlagError


@PreTrainedConfig.register_subclass("limo_straight_line")
@dataclass
class LimoStraightLineConfig(BaselineConfig):
    """A straight path from the robot towards the goal, evenly timed, capped in length.

    Args:
        max_length_m: the path ends at the goal or this far towards it (paper: 5 m).
        num_waypoints: waypoints per path (LiMo: 50, 0.1 s apart, so a 5 m path is driven at 1 m/s).
    """

    max_length_m: float = 5.0
    num_waypoints: int = NUM_WAYPOINTS

    def __post_init__(self):
        super().__post_init__()
        if not self.max_length_m > 0:  # NaN is refused too
            raise ConfigFlagError(f"--policy.max_length_m={self.max_length_m}: must be > 0 m (paper: 5)")
        if self.num_waypoints < 1:
            raise ConfigFlagError(
                f"--policy.num_waypoints={self.num_waypoints}: must be an integer >= 1 (LiMo: 50)"
            )
