"""D_GEO labelling: K planner paths per frame, for the geometric goal slots of LiMo datasets.

Two ways in, one labeller (this module plans; it reads and writes no dataset):

- `make_label_frame` builds the ``label_frame`` hook that `converters.to_lerobot.LimoDatasetWriter` calls
  during conversion (``limo-convert ... --geometric.goals_per_frame=10``);
- `lerobot_limo.pipeline.label.label_dataset` adds (or replaces) geometric slots in an existing LiMo
  dataset that stores ``observation.elevation`` (``limo-label``), calling `GeometricLabeller.label` per
  batch of its frames.

Per frame (docs/DESIGN.md section 4): skip it by the map-validity rules (`check_frames`), draw K goals from the D_GEO
Gaussian, prepare its maps once, and plan all goals of a batch of frames in one batched `plan_paths` call.

Randomness. Frame ``f`` draws its goals and its K planner seeds from ``numpy.random.default_rng([seed, f])``,
where ``f`` is the frame's position in the stream the hook sees (limo-convert) or its global ``index``
(limo-label). Labels therefore depend only on the seed, the frame and its map, never on the batch size,
the device's batch chunking or on which frames are skipped around it. For a dataset converted in one pass
without dropped frames both numbers coincide, so converting with K goals equals converting with none and
labelling afterwards.

Planner failures. The reference builder (less-is-more, dataset_builder/src/build_paths.py) keeps the
planner's path for every sampled goal of a valid frame: a goal that is unreachable (behind a wall, off the
traversable area) gets the planner's best-effort path, which stops short of the goal and is still a valid
example of what to do. We do the same by default; ``drop_collided`` leaves slots empty whose returned plan
touches an obstacle cell (rare, since collisions cost 1e5 per waypoint), for users who prefer no such labels.
"""

from __future__ import annotations

import logging
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field

import numpy as np
import torch

from lerobot_limo import dataset_schema as schema
from lerobot_limo.planning.config import GeometricLabelConfig, PlannerConfig  # noqa: F401  (GeometricLabelConfig: also importable from here)
from lerobot_limo.planning.costs import prepare_maps
from lerobot_limo.planning.goals import SKIP_REASONS, GoalSamplingConfig, check_frames, sample_goals
from lerobot_limo.planning.mppi import plan_paths
from lerobot_limo.planning.traversability import make_traversability

logger = logging.getLogger(__name__)

_SEED_BOUND = 2**62  # planner seeds are drawn below this (torch.Generator.manual_seed takes 64-bit ints)


# --------------------------------------------------------------------------------------------------------
# Frame labeller
# --------------------------------------------------------------------------------------------------------


@dataclass
class LabellerSummary:
    """Counts of a labelling run.

    Attributes:
        frames: frames seen.
        frames_labelled: frames whose K goals were planned.
        skipped: frames skipped, by reason (`SKIP_TOO_UNKNOWN`, `SKIP_UNKNOWN_NEAR_ROBOT`).
        plans: paths planned (K per labelled frame).
        plans_reached: plans whose last waypoint is within the success radius of the goal, no collision.
        plans_collided: plans with a waypoint centre on an obstacle cell.
        plans_unreachable_goal: goals not reachable from the robot in the obstacle grid (best-effort plans).
        slots_dropped: slots left empty by ``drop_collided``.
        seconds: wall time spent in the labeller (map preparation and planning).
    """

    frames: int = 0
    frames_labelled: int = 0
    skipped: Counter = field(default_factory=Counter)
    plans: int = 0
    plans_reached: int = 0
    plans_collided: int = 0
    plans_unreachable_goal: int = 0
    slots_dropped: int = 0
    seconds: float = 0.0

    @property
    def plans_per_s(self) -> float:
        return self.plans / self.seconds if self.seconds > 0 else 0.0

    def to_dict(self) -> dict:
        return {
            "frames": self.frames,
            "frames_labelled": self.frames_labelled,
            "frames_skipped": {r: int(self.skipped.get(r, 0)) for r in SKIP_REASONS},
            "plans": self.plans,
            "plans_reached": self.plans_reached,
            "plans_collided": self.plans_collided,
            "plans_unreachable_goal": self.plans_unreachable_goal,
            "slots_dropped": self.slots_dropped,
            "seconds": round(self.seconds, 3),
            "plans_per_s": round(self.plans_per_s, 3),
        }

    def format(self) -> str:
        lines = [
            f"frames: {self.frames}, labelled {self.frames_labelled}, skipped {sum(self.skipped.values())}",
        ]
        for reason in SKIP_REASONS:
            if self.skipped.get(reason):
                lines.append(f"    skipped {self.skipped[reason]:6d}: {reason}")
        lines.append(
            f"plans: {self.plans} ({self.plans_per_s:.2f} plans/s), reached {self.plans_reached}, "
            f"collided {self.plans_collided}, unreachable goal {self.plans_unreachable_goal}, "
            f"slots dropped {self.slots_dropped}"
        )
        return "\n".join(lines)


@dataclass
class LabelBatch:
    """Labels of B frames.

    Attributes:
        goals: ``(B, K, 3)`` float32 goals [x, y, yaw] in the robot frame; NaN rows for empty slots.
        paths: ``(B, K, 50, 3)`` float32 planned paths; NaN for empty slots.
        filled: ``(B, K)`` bool, which slots hold a label.
        skip_reasons: per frame, None if labelled, else why it was skipped.
    """

    goals: np.ndarray
    paths: np.ndarray
    filled: np.ndarray
    skip_reasons: list[str | None]


def frame_rng(seed: int, frame_id: int) -> np.random.Generator:
    """The random stream of one frame: its goals, then its K planner seeds."""
    return np.random.default_rng([int(seed), int(frame_id)])


def frame_goals_and_seeds(
    seed: int, frame_id: int, goals_per_frame: int, config: GoalSamplingConfig | None = None
) -> tuple[torch.Tensor, list[int]]:
    """One frame's K D_GEO goals ``(K, 3)`` and K planner seeds, drawn from its stream (`frame_rng`)."""
    rng = frame_rng(seed, frame_id)
    goals = sample_goals(rng, goals_per_frame, config=config)
    return goals, rng.integers(0, _SEED_BOUND, size=goals_per_frame).tolist()


class GeometricLabeller:
    """Labels frames with K MPPI paths to goals drawn from the D_GEO Gaussian (docs/DESIGN.md section 4).

    Calling it is the `converters.to_lerobot.LabelFrameFn` hook: ``labeller(elevation (B, 200, 200))
    -> (goals (B, K, 3), paths (B, K, 50, 3))`` with NaN goal rows for empty slots. Frames are numbered in
    the order the hook sees them, and each draws from its own seeded stream (see the module docstring).
    `label` takes explicit frame ids instead (limo-label passes the dataset's global ``index``).

    Args:
        goals_per_frame: K, goal slots filled per valid frame.
        seed: seed of every frame's random stream.
        planner_config: `PlannerConfig` (defaults: released LiMo values, fast mode, geometric traversability).
        goal_config: `GoalSamplingConfig` (goal Gaussian, frame validity).
        device: where maps are prepared and MPPI runs ("cpu", "cuda", ...); default CPU.
        drop_collided: leave a slot empty when its plan touches an obstacle (default: keep all plans, as
            the reference does).
    """

    def __init__(
        self,
        goals_per_frame: int,
        seed: int = 0,
        planner_config: PlannerConfig | None = None,
        goal_config: GoalSamplingConfig | None = None,
        device: str | torch.device | None = None,
        drop_collided: bool = False,
    ):
        if goals_per_frame < 1:
            raise ValueError(f"goals_per_frame must be >= 1, got {goals_per_frame}")
        self.goals_per_frame = int(goals_per_frame)
        self.seed = int(seed)
        self.planner_config = planner_config or PlannerConfig()
        if self.planner_config.horizon != schema.NUM_WAYPOINTS:
            raise ValueError(
                f"PlannerConfig.horizon must be {schema.NUM_WAYPOINTS} (the dataset stores "
                f"{schema.NUM_WAYPOINTS} waypoints per path), got {self.planner_config.horizon}"
            )
        self.goal_config = goal_config or GoalSamplingConfig()
        self.device = torch.device(device) if device is not None else torch.device("cpu")
        self.drop_collided = bool(drop_collided)
        self.summary = LabellerSummary()
        self._traversability = make_traversability(self.planner_config)  # CNN weights are read once
        self._next_frame = 0

    def __call__(self, elevation: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        frame_ids = range(self._next_frame, self._next_frame + len(elevation))
        self._next_frame += len(elevation)
        batch = self.label(elevation, frame_ids)
        return batch.goals, batch.paths

    @torch.no_grad()
    def label(self, elevation: np.ndarray | torch.Tensor, frame_ids: Sequence[int]) -> LabelBatch:
        """Label B frames: ``elevation (B, 200, 200)`` (NaN unknown), one id per frame."""
        t_start = time.perf_counter()
        z = torch.from_numpy(np.array(elevation, dtype=np.float32))  # a copy: inputs may be read-only
        if z.dim() != 3 or tuple(z.shape[1:]) != schema.ELEVATION_SHAPE:
            raise ValueError(
                f"elevation must be (B, {schema.ELEVATION_SHAPE[0]}, {schema.ELEVATION_SHAPE[1]}), "
                f"got {tuple(z.shape)}"
            )
        b, k = z.shape[0], self.goals_per_frame
        frame_ids = [int(f) for f in frame_ids]
        if len(frame_ids) != b:
            raise ValueError(f"got {len(frame_ids)} frame ids for {b} maps")
        goals = np.full((b, k, 3), np.nan, dtype=np.float32)
        paths = np.full((b, k, schema.NUM_WAYPOINTS, 3), np.nan, dtype=np.float32)
        filled = np.zeros((b, k), dtype=bool)
        reasons = check_frames(z, self.goal_config) if b else []
        valid = [i for i, r in enumerate(reasons) if r is None]
        self.summary.frames += b
        self.summary.skipped.update(r for r in reasons if r is not None)
        if valid:
            frame_goals, frame_seeds = [], []
            for i in valid:
                goals_i, seeds_i = frame_goals_and_seeds(self.seed, frame_ids[i], k, self.goal_config)
                frame_goals.append(goals_i)
                frame_seeds.extend(seeds_i)
            goal_tensor = torch.stack(frame_goals).to(self.device)  # (V, K, 3)
            maps = prepare_maps(z[valid].to(self.device), self.planner_config, self._traversability)
            map_index = torch.arange(len(valid), device=self.device).repeat_interleave(k)
            result = plan_paths(
                maps, goal_tensor.view(-1, 3), self.planner_config, seed=frame_seeds, map_index=map_index
            )
            keep = torch.ones_like(result.collided_mask)
            if self.drop_collided:
                keep = ~result.collided_mask
            goals[valid] = goal_tensor.cpu().numpy().astype(np.float32)
            paths[valid] = result.paths.view(len(valid), k, schema.NUM_WAYPOINTS, 3).cpu().numpy()
            filled[valid] = keep.view(len(valid), k).cpu().numpy()
            goals[~filled] = np.nan
            paths[~filled] = np.nan
            s = self.summary
            s.frames_labelled += len(valid)
            s.plans += len(valid) * k
            s.plans_reached += int(result.reached_mask.sum())
            s.plans_collided += int(result.collided_mask.sum())
            s.plans_unreachable_goal += int((~result.robot_reachable).sum())
            s.slots_dropped += int((~keep).sum())
        self.summary.seconds += time.perf_counter() - t_start
        return LabelBatch(goals=goals, paths=paths, filled=filled, skip_reasons=reasons)

    def metadata(self) -> dict:
        """Parameters and counts, for the dataset's meta/limo.json."""
        return {
            "goals_per_frame": self.goals_per_frame,
            "seed": self.seed,
            "drop_collided": self.drop_collided,
            "device": str(self.device),
            "frame_randomness": "numpy default_rng([seed, frame_id]): K goals, then K planner seeds",
            "planner": asdict(self.planner_config),
            "goal_sampling": asdict(self.goal_config),
            "summary": self.summary.to_dict(),
        }


def make_label_frame(
    goals_per_frame: int,
    seed: int = 0,
    planner_config: PlannerConfig | None = None,
    goal_config: GoalSamplingConfig | None = None,
    device: str | torch.device | None = None,
    drop_collided: bool = False,
) -> GeometricLabeller:
    """The ``label_frame`` hook of `LimoDatasetWriter` (see `GeometricLabeller`; ``.summary`` keeps counts)."""
    return GeometricLabeller(goals_per_frame, seed, planner_config, goal_config, device, drop_collided)


def check_device(device: str) -> str:
    """``device`` if torch can plan there; a clear error for CUDA on a machine without it."""
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise RuntimeError(f"--device={device} but CUDA is not available here; use --device=cpu")
    torch.device(device)  # raises on a malformed name
    return device
