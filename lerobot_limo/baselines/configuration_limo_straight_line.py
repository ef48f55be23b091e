"""`--policy.type=limo_straight_line`: the straight-line baseline of paper IV-C as a LeRobot policy."""

from __future__ import annotations

from dataclasses import dataclass

from lerobot.configs import PreTrainedConfig

from lerobot_limo.baselines._common import BaselineConfig
from lerobot_limo.dataset_schema import NUM_WAYPOINTS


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
        if self.max_length_m <= 0 or self.num_waypoints < 1:
            raise ValueError(
                f"limo_straight_line needs max_length_m > 0 and num_waypoints >= 1, got "
                f"{self.max_length_m}, {self.num_waypoints}"
            )
