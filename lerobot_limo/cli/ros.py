"""``limo-ros``: a LiMo checkpoint (or a baseline) as a ROS 1 local planner on a robot.

Examples (ROS_MASTER_URI from the environment, as every ROS tool)::

    limo-ros --policy.path=outputs/limo_d_aug/checkpoints/last/pretrained_model      # GrandTour topics
    limo-ros --policy.path=<user>/limo --policy.use_amp=true --topics.image=/camera/image_raw/compressed \\
        --topics.odometry=/odom --topics.cmd_vel=/cmd_vel --follower.max_vx=0.6
    limo-ros --policy.type=limo_straight_line --topics.cmd_vel=       # paths only, no velocity commands

Subscribes to the camera image(s), nav_msgs/Odometry and geometry_msgs/PoseStamped goals; publishes
nav_msgs/Path (50 waypoints in the odometry frame, stamped with the image's time) at ``--rate_hz`` and
geometry_msgs/Twist at ``--control_hz`` (zeros when it must stand). Every flag: ``limo-ros --help``.
"""

from __future__ import annotations

import logging
import os
import sys
from pathlib import Path

from lerobot_limo.cli.common import parse_config, parse_group, split_group_flags
from lerobot_limo.ros.config import LimoRosConfig


def parse_ros_config(argv: list[str] | None) -> tuple[LimoRosConfig, object] | None:
    """The options and the planner's policy config, ``--policy.path`` read as lerobot-eval reads it (the
    checkpoint's config, then any other ``--policy.*`` flag as an override). The node's own flags are
    parsed first, without LeRobot, so ``--help`` and their errors answer at once."""
    argv = sys.argv[1:] if argv is None else list(argv)
    policy_flags, own_flags = split_group_flags(argv, "policy")
    config = parse_config(LimoRosConfig, own_flags, "limo-ros")
    if config is None:
        return None
    policy = parse_policy(policy_flags)
    return None if policy is None else (config, policy)


def parse_policy(policy_flags: list[str]):
    """The ``--policy.*`` flags as a LeRobot policy config (None after one error line)."""
    from lerobot.configs import PreTrainedConfig, parser

    import lerobot_policy_limo  # noqa: F401  (registers the LiMo policy types with LeRobot)

    policy_path = parser.get_path_arg("policy", policy_flags)
    if policy_path:
        if parser.get_type_arg("policy", policy_flags):
            print("limo-ros: error: give --policy.path or --policy.type, not both", file=sys.stderr)
            return None
        try:
            policy = PreTrainedConfig.from_pretrained(
                policy_path, cli_overrides=parser.get_cli_overrides("policy", policy_flags) or []
            )
        except Exception as err:
            first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
            print(
                f"limo-ros: error: --policy.path={policy_path} is not a readable policy: {first}",
                file=sys.stderr,
            )
            return None
        policy.pretrained_path = Path(policy_path)
        return policy
    if not policy_flags:
        print(
            "limo-ros: error: give the planner: --policy.path=<checkpoint> or --policy.type=limo_straight_line",
            file=sys.stderr,
        )
        return None
    return parse_group(PreTrainedConfig, "policy", policy_flags, "limo-ros")


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")
    parsed = parse_ros_config(argv)
    if parsed is None:
        return 1
    config, policy = parsed
    from lerobot_limo.ros.rospy_env import RosUnavailable, import_rospy

    try:
        import_rospy()
    except RosUnavailable as err:
        print(f"limo-ros: error: {err}", file=sys.stderr)
        return 1
    import torch

    from lerobot_limo.ros.planner_node import LocalPlannerNode
    from lerobot_limo.ros.planners import PolicyPlanner
    from lerobot_limo.runtime.backends import CheckpointError

    if config.threads:
        torch.set_num_threads(config.threads)
    try:
        planner = PolicyPlanner(policy, device=config.device)
    except (CheckpointError, ValueError) as err:
        print(f"limo-ros: error: {err}", file=sys.stderr)
        return 1
    LocalPlannerNode(config, planner, planner.cameras).run()
    if argv is None:
        leave_now()
    return 0


def leave_now() -> None:
    """End the process at once: the node has sent its zero velocity and stopped; tearing the interpreter
    down (rospy's and torch's threads and exit hooks) would take seconds more, and SIGINT should end the
    node within a second or two."""
    logging.shutdown()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)


if __name__ == "__main__":
    sys.exit(main())
