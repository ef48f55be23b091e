"""Baseline policies for the closed loop, registered as LeRobot policy types (no weights needed).

- ``--policy.type=limo_straight_line``: the straight line to the goal, capped at 5 m (paper IV-C);
- ``--policy.type=limo_planner``: the geometric MPPI planner as an oracle on the true elevation map
  (observation.elevation, `--env.with_elevation=true`, the default of limo_nav).

Each type has the three modules LeRobot's factory resolves by name: configuration_*, modeling_* (the
``<Name>Policy`` class) and processor_* (``make_<type>_pre_post_processors``). `lerobot_policy_limo` registers the two
types; the config classes below are imported on first use.
"""

from lerobot_limo.lazy_exports import lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(
    __name__,
    {
        "configuration_limo_planner": ("LimoPlannerConfig",),
        "configuration_limo_straight_line": ("LimoStraightLineConfig",),
    },
)
