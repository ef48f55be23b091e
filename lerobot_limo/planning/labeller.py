"""D_GEO labelling: K planner paths per frame, written into the geometric goal slots of LiMo datasets.

Two ways in, one labeller:

- `make_label_frame` builds the ``label_frame`` hook that `converters.to_lerobot.LimoDatasetWriter` calls
  during conversion (``limo-convert ... --geometric.goals_per_frame=10``);
- `label_dataset` adds (or replaces) geometric slots in an existing LiMo dataset that stores
  ``observation.elevation``, writing a new dataset (``limo-label``) through
  `converters.lerobot_writing.replace_feature_values`: videos are linked or copied as they are, the goal,
  source and path columns get ``G' = 1 + K`` slots, and their shapes and stats are updated so that
  `LeRobotDataset` and ``lerobot-train`` read it.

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

import json
import logging
import shutil
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import torch

from lerobot_limo import dataset_schema as schema
from lerobot_limo.io_utils import LIMO_META_FILE, check_overwritable, replace_folder, write_json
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
        goal_config: `GoalSamplingConfig` (goal Gaussian, frame validity); its goals_per_frame is ignored.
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
            "goal_sampling": {k: v for k, v in asdict(self.goal_config).items() if k != "goals_per_frame"},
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


# --------------------------------------------------------------------------------------------------------
# Labelling an existing LiMo dataset (limo-label)
# --------------------------------------------------------------------------------------------------------

_SLOT_KEYS = (schema.GOAL_KEY, schema.GOAL_SOURCE_KEY, schema.ACTION_KEY)


class DatasetSchemaError(ValueError):
    """The input folder is not a LiMo dataset limo-label can label (the message says what is wrong)."""


class NothingLabelledError(ValueError):
    """Every frame was skipped: no geometric label to write (the message gives the skip reasons)."""


@dataclass
class LimoDatasetInfo:
    """What `check_labelable_dataset` learned about an input dataset."""

    root: Path
    info: dict
    limo: dict
    num_goal_slots: int
    data_files: list[Path]
    episode_files: list[Path]


def check_labelable_dataset(root: str | Path) -> LimoDatasetInfo:
    """Validate that ``root`` is a LiMo LeRobotDataset (v3) with elevation maps; raise a clear error if not."""
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"input dataset {root} does not exist (or is not a folder)")
    info_path = root / "meta" / "info.json"
    if not info_path.is_file():
        raise DatasetSchemaError(f"{root} is not a LeRobot dataset: {info_path} is missing")
    info = json.loads(info_path.read_text())
    version = str(info.get("codebase_version", ""))
    if not version.startswith("v3"):
        raise DatasetSchemaError(
            f"{info_path}: codebase_version {version!r}; limo-label reads LeRobot v3 datasets (v3.x)"
        )
    features = info.get("features", {})
    missing = [k for k in (*_SLOT_KEYS, schema.STATE_KEY) if k not in features]
    if missing:
        raise DatasetSchemaError(
            f"{root} is not a LiMo dataset: {info_path} has no feature(s) {missing} (LiMo schema: "
            f"{schema.GOAL_KEY} (G, 3), {schema.GOAL_SOURCE_KEY} (G,), {schema.ACTION_KEY} (G, 50, 3))"
        )
    if schema.ELEVATION_KEY not in features:
        raise DatasetSchemaError(
            f"{root} has no {schema.ELEVATION_KEY} feature, which limo-label plans on; convert the missions "
            "again with limo-convert --writer.with_elevation=true (the default)"
        )
    goal_shape = tuple(features[schema.GOAL_KEY]["shape"])
    g = goal_shape[0] if len(goal_shape) == 2 else -1
    expected = {
        schema.GOAL_KEY: (g, 3),
        schema.GOAL_SOURCE_KEY: (g,),
        schema.ACTION_KEY: (g, schema.NUM_WAYPOINTS, 3),
        schema.ELEVATION_KEY: schema.ELEVATION_SHAPE,
    }
    for key, shape in expected.items():
        got = tuple(features[key]["shape"])
        if got != shape or g < 1:
            raise DatasetSchemaError(
                f"{info_path}: feature {key} has shape {list(got)}, expected {list(shape)} "
                f"(LiMo schema with G = {g} goal slots)"
            )
    limo_path = root / LIMO_META_FILE
    if not limo_path.is_file():
        raise DatasetSchemaError(
            f"{root} is not a LiMo dataset: {limo_path} (written by limo-convert) is missing"
        )
    limo = json.loads(limo_path.read_text())
    data_files = sorted((root / "data").glob("*/*.parquet"))
    if not data_files:
        raise DatasetSchemaError(f"{root}/data holds no parquet files")
    episode_files = sorted((root / "meta" / "episodes").glob("*/*.parquet"))
    if not episode_files:
        raise DatasetSchemaError(f"{root}/meta/episodes holds no parquet files")
    return LimoDatasetInfo(root, info, limo, g, data_files, episode_files)


@dataclass
class LabelDatasetReport:
    """What `label_dataset` wrote."""

    root: Path
    repo_id: str
    num_goal_slots: int
    total_frames: int
    summary: LabellerSummary

    def format(self) -> str:
        return (
            f"{self.summary.format()}\n"
            f"dataset with {self.num_goal_slots} goal slots ({self.total_frames} frames) written to {self.root}"
        )


def label_dataset(
    input_root: str | Path,
    output_root: str | Path,
    labeller: GeometricLabeller,
    output_repo_id: str | None = None,
    overwrite: bool = False,
    batch_size: int = 16,
    link_videos: bool = True,
    show_progress: bool = True,
) -> LabelDatasetReport:
    """Write a copy of the LiMo dataset at ``input_root`` whose goal slots 1..K hold ``labeller``'s paths.

    Slot 0 (teleop) and every other column are kept exactly; existing geometric slots are replaced, so the
    result has ``G' = 1 + K`` slots. Videos are hard-linked (``link_videos``; copied across filesystems or
    when False), never re-encoded. The dataset itself is written by
    `converters.lerobot_writing.replace_feature_values` (new feature shapes in ``meta/info.json``; stats of
    the goal, source and path features recomputed per episode and for the dataset with LeRobot's code, over
    the filled slots only); ``meta/limo.json`` records the labelling parameters and counts.

    Everything is written to ``.<name>.partial`` beside ``output_root`` and moved into place at the end
    (`lerobot_limo.io_utils.replace_folder`); the input is only read. ``overwrite`` replaces only an empty
    folder or a dataset (`lerobot_limo.io_utils.check_overwritable`). Frames are labelled in batches of
    ``batch_size``; frame ids are the dataset's ``index``. Raises `NothingLabelledError`, writing nothing,
    when every frame is skipped.
    """
    from tqdm import tqdm

    from converters.lerobot_writing import feature_column, replace_feature_values  # imports LeRobot's writer

    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    source = check_labelable_dataset(input_root)
    input_root = source.root
    output_root = Path(output_root)
    src_resolved, out_resolved = input_root.resolve(), output_root.resolve()
    if (
        out_resolved == src_resolved
        or src_resolved in out_resolved.parents
        or out_resolved in src_resolved.parents
    ):
        raise ValueError(
            f"output {output_root} and input {input_root} overlap; limo-label writes a new dataset elsewhere"
        )
    if output_root.exists() and not overwrite:
        raise FileExistsError(
            f"{output_root} already exists; pass --overwrite=true to replace it, or pick another output folder"
        )
    check_overwritable(output_root)
    k = labeller.goals_per_frame
    slots = 1 + k
    repo_id = output_repo_id or f"{source.limo.get('repo_id', 'local/' + input_root.name)}_geo{k}"
    new_features = {
        key: {**source.info["features"][key], "shape": list(shape)}
        for key, shape in (
            (schema.GOAL_KEY, (slots, 3)),
            (schema.GOAL_SOURCE_KEY, (slots,)),
            (schema.ACTION_KEY, (slots, schema.NUM_WAYPOINTS, 3)),
        )
    }
    g = source.num_goal_slots

    total_frames = int(source.info.get("total_frames", 0))
    progress = tqdm(total=total_frames, desc="limo-label", unit="frame", disable=not show_progress)

    def labelled_slots(table, data_file: Path) -> dict[str, np.ndarray]:
        """The 1 + K slots of one data file's rows: its teleop slot, then the labeller's K paths."""
        elevation = feature_column(table, schema.ELEVATION_KEY, schema.ELEVATION_SHAPE, data_file)
        frame_ids = table.column("index").to_numpy()
        n = len(table)
        goal = np.zeros((n, slots, 3), dtype=np.float32)
        goal_source = np.full((n, slots), schema.SOURCE_EMPTY, dtype=np.int64)
        action = np.zeros((n, slots, schema.NUM_WAYPOINTS, 3), dtype=np.float32)
        t = schema.TELEOP_SLOT
        goal[:, t] = feature_column(table, schema.GOAL_KEY, (g, 3), data_file)[:, t]
        goal_source[:, t] = feature_column(table, schema.GOAL_SOURCE_KEY, (g,), data_file)[:, t]
        action[:, t] = feature_column(table, schema.ACTION_KEY, (g, schema.NUM_WAYPOINTS, 3), data_file)[:, t]
        for a in range(0, n, batch_size):
            batch = labeller.label(elevation[a : a + batch_size], frame_ids[a : a + batch_size])
            filled = batch.filled
            goal[a : a + batch_size, 1:] = np.where(filled[..., None], batch.goals, 0.0)
            action[a : a + batch_size, 1:] = np.where(filled[..., None, None], batch.paths, 0.0)
            goal_source[a : a + batch_size, 1:] = np.where(
                filled, schema.SOURCE_GEOMETRIC, schema.SOURCE_EMPTY
            )
            progress.update(len(filled))
            s = labeller.summary
            progress.set_postfix(
                plans_per_s=f"{s.plans_per_s:.1f}", skipped=sum(s.skipped.values()), refresh=False
            )
        return {schema.GOAL_KEY: goal, schema.GOAL_SOURCE_KEY: goal_source, schema.ACTION_KEY: action}

    partial = output_root.parent / f".{output_root.name}.partial"
    if partial.exists():
        logger.warning("removing %s left by an interrupted run", partial)
        shutil.rmtree(partial)
    output_root.parent.mkdir(parents=True, exist_ok=True)
    partial.mkdir()
    try:
        replace_feature_values(input_root, partial, new_features, labelled_slots, link_videos=link_videos)
        progress.close()
        summary = labeller.summary
        if summary.frames_labelled == 0:
            reasons = ", ".join(f"{n} {r}" for r, n in summary.skipped.most_common()) or "no frames"
            raise NothingLabelledError(
                f"no frame of {input_root} could be labelled ({summary.frames} frames skipped: {reasons}); "
                "nothing written. The frame-validity rules are --geometric.max_unknown_fraction and "
                "--geometric.min_unknown_distance_cells"
            )
        limo = dict(source.limo)
        limo.update(
            repo_id=repo_id,
            num_goal_slots=slots,
            geometric_goals_per_frame=k,
            geometric_labelled=True,
            geometric_labelling={
                **labeller.metadata(),
                "tool": "limo-label",
                "created_at": datetime.now(UTC).isoformat(timespec="seconds"),
                "source_dataset": {"root": str(input_root), "repo_id": source.limo.get("repo_id")},
                "replaced_geometric_slots": g - 1,
            },
        )
        write_json(partial / LIMO_META_FILE, limo)
    except BaseException:
        progress.close()
        shutil.rmtree(partial, ignore_errors=True)
        raise
    replace_folder(partial, output_root)
    return LabelDatasetReport(output_root, repo_id, slots, total_frames, labeller.summary)
