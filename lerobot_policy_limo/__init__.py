"""Everything LiMo registers with LeRobot, in one place.

LeRobot's commands (lerobot-train, lerobot-eval, ...) call ``register_third_party_plugins()``, which imports
every installed distribution named ``lerobot_policy_*`` as the module of that name: this one. Importing it
registers

- the policy type ``limo`` (`lerobot_limo.configuration_limo.LimoConfig`) and its scheduler
  ``limo_one_cycle``;
- LiMo's processor steps (``limo_goal_batch_processor``, ``limo_image_processor``), which saved
  ``policy_preprocessor.json`` files name;
- the weight-free baseline policy types ``limo_straight_line`` and ``limo_planner``;
- the closed-loop environment ``limo_nav`` (`--env.type=limo_nav`) and its action step
  (``limo_flatten_path_action``).

The network itself (modeling_limo, transformers), the planner and the simulator are imported only when a
policy or an env is built. Nothing else in the project registers anything at import.

One more thing happens here, for LeRobot's commands: where torchcodec cannot load because FFmpeg's shared
libraries are not installed, LeRobot's decoder probe would print torchcodec's loading traceback several
times per run although PyAV decodes the videos; `lerobot_limo.video_backend.expect_torchcodec_failure`
shortens that one warning to a line.
"""

from lerobot_limo import configuration_limo, processor_limo  # noqa: F401  (limo, limo_one_cycle, steps)
from lerobot_limo.baselines import (  # noqa: F401  (limo_straight_line, limo_planner)
    configuration_limo_planner,
    configuration_limo_straight_line,
)
from lerobot_limo.envs import configuration as env_configuration  # noqa: F401  (limo_nav)
from lerobot_limo.envs import processors as env_processors  # noqa: F401  (limo_flatten_path_action)
from lerobot_limo.video_backend import expect_torchcodec_failure

expect_torchcodec_failure()
