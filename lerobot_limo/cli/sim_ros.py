"""``limo-sim-ros``: the closed-loop world (limo_nav) as a ROS 1 robot, to drive with ``limo-ros``.

Examples (ROS_MASTER_URI from the environment)::

    limo-sim-ros --env.difficulty=open --seed=3            # then, in another shell: limo-ros --policy.path=...
    limo-sim-ros --env.cameras=[front,left,right] --env.world_seed=7 --episodes=5 --output_json=runs.json

Publishes the rendered camera(s) (CompressedImage + CameraInfo), odometry and /tf in real time, the
episode's goal (latched PoseStamped) and events (start, arrived, collision, timeout); integrates the Twist
commands it receives. Defaults match limo-ros's, so both started with no flags drive together.
"""

from __future__ import annotations

import json
import logging
import os
import sys
from dataclasses import dataclass

from lerobot_limo.cli.common import parse_config, parse_group, split_group_flags
from lerobot_limo.ros.config import SimRosConfig


@dataclass
class SimRosCommand(SimRosConfig):
    """``limo-sim-ros`` options (see `lerobot_limo.ros.config.SimRosConfig`) and where the results go.

    Args:
        output_json: write the finished episodes' records (outcome, SPL, distances, time) to this JSON file.
    """

    output_json: str = ""


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")
    env_flags, own_flags = split_group_flags(sys.argv[1:] if argv is None else list(argv), "env")
    config = parse_config(SimRosCommand, own_flags, "limo-sim-ros")  # without LeRobot: --help answers at once
    if config is None:
        return 1
    import lerobot_policy_limo  # noqa: F401  (registers limo_nav with LeRobot)
    from lerobot_limo.envs.configuration import LimoNavConfig

    env_flags = [flag for flag in env_flags if not flag.startswith("--env.type=")]  # limo_nav is the only one
    env_config = parse_group(LimoNavConfig, "env", env_flags, "limo-sim-ros", default_factory=LimoNavConfig)
    if env_config is None:
        return 1
    from lerobot_limo.ros.rospy_env import RosUnavailable, import_rospy

    try:
        import_rospy()
    except RosUnavailable as err:
        print(f"limo-sim-ros: error: {err}", file=sys.stderr)
        return 1
    from lerobot_limo.io_utils import json_default
    from lerobot_limo.ros.sim_node import SimRobotNode

    try:
        records = SimRobotNode(config, env_config).run()
    except RuntimeError as err:  # no reachable start/goal in the world
        print(f"limo-sim-ros: error: {err}", file=sys.stderr)
        return 1
    if config.output_json:
        with open(config.output_json, "w") as f:
            json.dump(records, f, indent=1, default=json_default)
    outcomes = [r["outcome"] for r in records]
    print(f"limo-sim-ros: {len(records)} episode(s): {', '.join(outcomes) or 'none finished'}", flush=True)
    if argv is None:  # leave at once, as limo-ros (rospy's threads make the interpreter's exit slow)
        logging.shutdown()
        sys.stderr.flush()
        os._exit(0)
    return 0


if __name__ == "__main__":
    sys.exit(main())
