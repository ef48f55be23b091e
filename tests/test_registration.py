"""Registration in one place: LeRobot's own plugin discovery finds the ``lerobot_policy_limo`` distribution
and its import registers every LiMo type; the generic scheduler name stays free."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# What lerobot-train and lerobot-eval do first (register_third_party_plugins), then what LeRobot's
# registries hold. A fresh process: the test session may have imported LiMo modules already.
SCRIPT = textwrap.dedent(
    """
    import json, sys
    from lerobot.configs import PreTrainedConfig
    from lerobot.envs.configs import EnvConfig
    from lerobot.optim import LRSchedulerConfig
    from lerobot.processor import ProcessorStepRegistry
    from lerobot.utils.import_utils import register_third_party_plugins

    before = "lerobot_policy_limo" in sys.modules
    register_third_party_plugins()
    print(json.dumps({
        "imported_before": before,
        "policies": sorted(PreTrainedConfig.get_known_choices()),
        "envs": sorted(EnvConfig.get_known_choices()),
        "schedulers": sorted(LRSchedulerConfig.get_known_choices()),
        "steps": sorted(ProcessorStepRegistry.list()),
    }))
    """
)


def test_lerobots_plugin_discovery_registers_every_limo_type():
    done = subprocess.run(
        [sys.executable, "-c", SCRIPT], capture_output=True, text=True, timeout=300, cwd=ROOT, check=False
    )
    assert done.returncode == 0, done.stderr[-3000:]
    got = json.loads(done.stdout.strip().splitlines()[-1])
    assert not got["imported_before"]  # LeRobot does not import the plugin by itself
    assert {"limo", "limo_straight_line", "limo_planner"} <= set(got["policies"])
    assert "limo_nav" in got["envs"]
    assert "limo_one_cycle" in got["schedulers"]
    assert "one_cycle" not in got["schedulers"]  # the generic name is left to LeRobot
    assert {"limo_goal_batch_processor", "limo_image_processor", "limo_flatten_path_action"} <= set(
        got["steps"]
    )
