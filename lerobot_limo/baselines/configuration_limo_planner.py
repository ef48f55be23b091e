"""`--policy.type=limo_planner`: the geometric MPPI planner as an oracle policy (paper IV-C)."""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs import PreTrainedConfig

from lerobot_limo.baselines._common import BaselineConfig
from lerobot_limo.planning.config import PlannerConfig


@PreTrainedConfig.register_subclass("limo_planner")
@dataclass
class LimoPlannerConfig(BaselineConfig):
    """The planner that labels D_GEO (docs/DESIGN.md 4), run on the observation's true elevation map.

    Args:
        planner: every planner knob (`--policy.planner.mode=exact`, `--policy.planner.population_size=...`).
        seed: MPPI seed; every problem uses it, so a path depends only on its own map and goal.
    """

    planner: PlannerConfig = field(default_factory=PlannerConfig)
    seed: int = 0
