"""Control: the lookahead path follower that turns LiMo's waypoints into body velocities (layer 3).

No simulator imports: the closed-loop environment (lerobot_limo.envs) and a robot runtime share it.
"""

from lerobot_limo.control.follower import FollowerConfig, PathFollower, integrate

__all__ = ["FollowerConfig", "PathFollower", "integrate"]
