"""Discovery shim: LeRobot imports every installed ``lerobot_policy_*`` distribution's module of that name,
so importing this registers ``--policy.type=limo`` with no extra flag."""

import lerobot_limo  # noqa: F401  (importing registers the "limo" config, policy and processors)
