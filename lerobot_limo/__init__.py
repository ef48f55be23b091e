"""LiMo (Less Is More) visual navigation for LeRobot.

Importing this package, or any module in it, registers nothing and loads nothing heavy: ``from
lerobot_limo import se2`` costs numpy, not torch or LeRobot. What LeRobot needs to know about LiMo is
registered in one place, the discovery module :mod:`lerobot_policy_limo`, which LeRobot's commands import on
their own (``--policy.type=limo``, ``--env.type=limo_nav``, ...). Code that builds policies or envs by type
name outside those commands imports it too: ``import lerobot_policy_limo``.
"""
