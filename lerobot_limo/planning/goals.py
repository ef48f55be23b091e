"""D_GEO goal sampling and frame validity (docs/DESIGN.md section 4).

Per kept frame, K goals are drawn from Normal(mean [5 m, 0 m, 0], std [2.5 m, 2.0 m, pi/4]) in the robot
frame. A frame is skipped when its elevation map is mostly unknown (more than 75 % NaN, the paper's rule)
or, as in the released code, when an unknown cell lies within 10 cells of the robot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from lerobot_limo import se2

if TYPE_CHECKING:
    import torch

SKIP_TOO_UNKNOWN = "too_unknown"
SKIP_UNKNOWN_NEAR_ROBOT = "unknown_near_robot"
SKIP_REASONS = (SKIP_TOO_UNKNOWN, SKIP_UNKNOWN_NEAR_ROBOT)


@dataclass
class GoalDistribution:
    """The D_GEO goal Gaussian: goals [x (m), y (m), yaw (rad)] in the robot frame (docs/DESIGN.md section 4).

    Declared once: the labeller's goals (`GoalSamplingConfig`) and the closed-loop environment's
    (``--env.goal.*``) are drawn from it.

    Args:
        mean / std: the Gaussian's mean and standard deviation of [x, y, yaw] (paper: [5, 0, 0] and
            [2.5, 2.0, pi/4]).
    """

    mean: list[float] = field(default_factory=lambda: [5.0, 0.0, 0.0])
    std: list[float] = field(default_factory=lambda: [2.5, 2.0, math.pi / 4])

    def __post_init__(self):
        if len(self.mean) != 3 or len(self.std) != 3 or min(self.std) < 0:
            raise ValueError(
                f"goal mean/std need 3 values [x, y, yaw] (std >= 0), got {self.mean}, {self.std}"
            )


@dataclass
class GoalSamplingConfig(GoalDistribution):
    """How D_GEO goals are drawn (the `GoalDistribution` it extends) and which frames get them.

    K, the number of goals per kept frame, is the labeller's (``--geometric.goals_per_frame``), not part of
    the distribution.

    Args:
        mean / std: the goal Gaussian of `GoalDistribution` (``--geometric.sampling.mean/std``).
        fold_forward: take |x| (released code), so no goal lies behind the robot; off by default (paper).
        max_unknown_fraction: skip frames with more unknown cells than this (paper: 0.75).
        min_unknown_distance_cells: skip frames with an unknown cell closer than this to the map centre
            (released code: 10 cells); 0 turns the rule off.
    """

    fold_forward: bool = False
    max_unknown_fraction: float = 0.75
    min_unknown_distance_cells: float = 10.0

    def __post_init__(self):
        super().__post_init__()
        if not 0 <= self.max_unknown_fraction <= 1:
            raise ValueError(f"max_unknown_fraction must be in [0, 1], got {self.max_unknown_fraction}")


def sample_goals(
    rng: torch.Generator | np.random.Generator | int,
    num_goals: int,
    num_frames: int | None = None,
    config: GoalSamplingConfig | None = None,
) -> torch.Tensor:
    """Draw goals ``(num_goals, 3)`` (or ``(num_frames, num_goals, 3)``) [x, y, yaw], yaw wrapped.

    ``rng`` is a torch Generator, a numpy Generator or an int seed (a fresh torch Generator).
    """
    import torch  # here, not at the top: GoalSamplingConfig is part of commands' configs (fast --help)

    config = config or GoalSamplingConfig()
    shape = (num_goals, 3) if num_frames is None else (num_frames, num_goals, 3)
    if isinstance(rng, int):
        rng = torch.Generator().manual_seed(rng)
    if isinstance(rng, np.random.Generator):
        z = torch.from_numpy(rng.standard_normal(shape)).float()
    elif isinstance(rng, torch.Generator):
        z = torch.randn(shape, generator=rng, device=rng.device)
    else:
        raise TypeError(f"rng must be a torch.Generator, numpy Generator or int, got {type(rng).__name__}")
    goals = torch.tensor(config.mean, device=z.device) + z * torch.tensor(config.std, device=z.device)
    if config.fold_forward:
        goals[..., 0] = goals[..., 0].abs()
    goals[..., 2] = se2.wrap_angle(goals[..., 2])
    return goals


def check_frames(
    elevation: torch.Tensor | np.ndarray, config: GoalSamplingConfig | None = None
) -> list[str | None]:
    """For each map of ``(B, H, W)`` (or one ``(H, W)``): None if it may be labelled, else the reason
    (`SKIP_TOO_UNKNOWN` or `SKIP_UNKNOWN_NEAR_ROBOT`)."""
    import torch

    config = config or GoalSamplingConfig()
    z = torch.as_tensor(elevation)
    if z.dim() == 2:
        z = z.unsqueeze(0)
    if z.dim() != 3:
        raise ValueError(f"elevation must be (B, H, W) or (H, W), got shape {tuple(z.shape)}")
    unknown = torch.isnan(z)
    _, h, w = unknown.shape
    too_unknown = unknown.float().mean(dim=(1, 2)) > config.max_unknown_fraction
    ii = torch.arange(h, device=z.device).view(h, 1) - h // 2
    jj = torch.arange(w, device=z.device).view(1, w) - w // 2
    near = (ii.float() ** 2 + jj.float() ** 2).sqrt() < config.min_unknown_distance_cells
    near_robot = (unknown & near).any(dim=(1, 2))
    reasons = []
    for too, close in zip(too_unknown.tolist(), near_robot.tolist(), strict=True):
        reasons.append(SKIP_TOO_UNKNOWN if too else SKIP_UNKNOWN_NEAR_ROBOT if close else None)
    return reasons


def check_frame(elevation: torch.Tensor | np.ndarray, config: GoalSamplingConfig | None = None) -> str | None:
    """`check_frames` for one ``(H, W)`` map."""
    import torch

    z = torch.as_tensor(elevation)
    if z.dim() != 2:
        raise ValueError(f"check_frame takes one (H, W) map, got shape {tuple(z.shape)}; use check_frames")
    return check_frames(z, config)[0]
