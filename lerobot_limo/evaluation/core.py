"""Open-loop evaluation of navigation methods on a LiMo dataset: the paper's table II (section IV-C).

`evaluate(dataset, methods, config) -> EvalResults` streams the chosen frames through a DataLoader, and
per batch:

1. builds the ground-truth maps of the frames (`ground_truth_maps`, see below);
2. plans every goal slot with the geometric planner on those maps (the oracle; MPPI with
   ``config.planner``, one seed per goal derived from ``config.seed``, the frame's dataset index and the
   slot, so the results do not depend on the batch size);
3. runs every method once on the batch (all goal slots of a frame together) and scores its paths with
   `lerobot_limo.metrics.score_paths`: collision of the rotated footprint, geodesic success within
   ``planner.success_radius_m`` (1 m), SPL, and the open-loop closest-waypoint success.

Goal sets (docs/DESIGN.md section 5): ``d_tel`` = the teleop slots, ``d_aug`` = teleop and geometric slots.
As in the paper, a goal counts only if the oracle reaches it: its final waypoint ends within the success
radius (geodesic) of the goal. A collision of the oracle does not drop the goal, which is why the paper's
planner row has collision + success = 100 % (3.7 + 96.3 on D_TEL, 1.0 + 99.0 on D_AUG). Excluded goals
are counted in the results.

Ground-truth maps (what "obstacle" and "geodesic" mean here): the frame's elevation map (the stored
``observation.elevation``, or ``elevation_fn``'s map, e.g. a simulator's true heightfield) goes through
the labeller's own pipeline, `lerobot_limo.planning.prepare_maps` with ``config.planner``: traversability
(geometric by default: slope, step and roughness with critical values 0.8 rad, 0.2 m and 0.08 m; or the
elevation_mapping_cupy CNN), risk = 1 - traversability, the outermost ``unknown_border_cells`` (3) marked
unknown, and an obstacle wherever the risk reaches ``fatal_risk`` (0.9). Collisions are measured on those
obstacle cells, undilated; the geodesic field's walls are the obstacles dilated by ``gdf_obstacle_buffer``
(1 cell). Unknown cells (NaN) are free for both. Waypoints leaving the 8 x 8 m map: footprint points off
the map never collide (nothing is known there) and their geodesic distance is max(Euclidean, the field at
the nearest border cell); goals off the map are clipped onto its border for the field (the planner's
rule), the Euclidean term still measures to the true goal.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field

import numpy as np
import torch
from tqdm import tqdm

from lerobot_limo import dataset_schema as schema
from lerobot_limo import metrics
from lerobot_limo.evaluation.dataset import (
    ElevationFn,
    EvaluationFrames,
    FrameBatch,
    check_evaluable,
    frame_rows,
    goal_sources_of,
    make_loader,
    resolve_episodes,
)
from lerobot_limo.evaluation.methods import Method, resolve_methods
from lerobot_limo.planning import PlannerConfig, goal_distance_field, plan_paths, prepare_maps


@dataclass(frozen=True)
class GoalSetSpec:
    """A goal set: the slot sources it holds and its display name."""

    key: str
    label: str
    sources: tuple[int, ...]


GOAL_SETS = (
    GoalSetSpec("d_tel", "D_TEL goals", (schema.SOURCE_TELEOP,)),
    GoalSetSpec("d_aug", "D_AUG goals", (schema.SOURCE_TELEOP, schema.SOURCE_GEOMETRIC)),
)


@dataclass
class EvalConfig:
    """What to evaluate and how.

    Args:
        episodes: episode indices to evaluate (None with ``split`` None: every episode).
        split: evaluate the episodes of this split (recorded in the dataset's meta/limo.json).
        frame_stride: evaluate every n-th frame of each episode.
        batch_size: frames per batch (methods see all goal slots of these frames at once).
        num_workers: DataLoader worker processes reading and decoding frames (0: in this process).
        device: where maps, the oracle planner, the policy and the metrics run ("cpu", "cuda").
        seed: seed of the oracle planner; results are deterministic for a seed.
        planner: the oracle planner and ground-truth map parameters (`PlannerConfig`; its
            ``success_radius_m``, 1 m, is the success radius of every method).
        straight_line_max_m: cap of the straight-line baseline.
        gallery_frames: frames kept for the gallery plot (chosen evenly, preferring frames with geometric
            goals).
        progress: show a progress bar.
    """

    episodes: list[int] | None = None
    split: str | None = None
    frame_stride: int = 1
    batch_size: int = 8
    num_workers: int = 0
    device: str = "cpu"
    seed: int = 0
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    straight_line_max_m: float = 5.0
    gallery_frames: int = 4
    progress: bool = True


@dataclass
class MethodScores:
    """One method on one goal set; percentages 0-100.

    Attributes:
        collision / success / spl: the paper's table II columns.
        n: goals scored.
        success_closest: open-loop success (closest waypoint within the radius, no collision).
        mean_final_distance_m: mean distance of the final waypoint to the goal.
    """

    collision: float
    success: float
    spl: float
    n: int
    success_closest: float
    mean_final_distance_m: float


@dataclass
class GoalSetResult:
    """The scores of every method on one goal set (after the oracle filter)."""

    key: str
    label: str
    num_goals: int
    num_goals_before_filter: int
    methods: dict[str, MethodScores]

    @property
    def excluded(self) -> int:
        return self.num_goals_before_filter - self.num_goals


@dataclass
class GoalScores:
    """Per-goal scores ``(P,)`` of one method (arrays over all used goal slots, see `GoalRecords`)."""

    scored: np.ndarray
    collided: np.ndarray
    success: np.ndarray
    success_closest: np.ndarray
    spl: np.ndarray
    final_distance_m: np.ndarray
    length_m: np.ndarray


@dataclass
class GoalRecords:
    """Every used goal slot of the evaluation, ``(P,)`` arrays, with each method's per-goal scores."""

    index: np.ndarray
    slot: np.ndarray
    source: np.ndarray
    goal: np.ndarray  # (P, 3)
    shortest_m: np.ndarray
    oracle_final_m: np.ndarray
    kept: np.ndarray
    scores: dict[str, GoalScores]


@dataclass
class GalleryFrame:
    """A frame kept for the gallery: first camera image, maps, goals, and every method's paths."""

    index: int
    episode: int
    state: np.ndarray
    camera_key: str
    image: np.ndarray  # (3, H, W) float in [0, 1]
    risk: np.ndarray  # (200, 200), NaN unknown
    obstacle: np.ndarray  # (200, 200) bool
    elevation: np.ndarray
    goals: np.ndarray  # (G, 3)
    sources: np.ndarray  # (G,)
    labels: np.ndarray  # (G, 50, 3)
    oracle_paths: np.ndarray  # (G, 50, 3)
    paths: dict[str, np.ndarray]  # method -> (G, 50, 3)


@dataclass
class MethodTiming:
    """Wall time a method spent producing paths (the oracle's time is the planner's)."""

    seconds: float
    frames: int
    goals: int

    @property
    def frames_per_s(self) -> float:
        return self.frames / self.seconds if self.seconds > 0 else float("nan")

    @property
    def goals_per_s(self) -> float:
        return self.goals / self.seconds if self.seconds > 0 else float("nan")


@dataclass
class EvalResults:
    """Everything `evaluate` measured (see `lerobot_limo.evaluation.report` to write it out)."""

    goal_sets: dict[str, GoalSetResult]
    method_labels: dict[str, str]
    records: GoalRecords
    gallery: list[GalleryFrame]
    timing: dict[str, MethodTiming]
    num_frames: int
    episodes: list[int]
    seed: int
    wall_seconds: float
    config: dict

    def scores(self, goal_set: str, method: str) -> MethodScores | None:
        return self.goal_sets[goal_set].methods.get(method)


def ground_truth_maps(elevation: torch.Tensor, config: PlannerConfig):
    """`PlanningMaps` (risk, cost, obstacles) of ground-truth elevation maps (see the module docstring)."""
    return prepare_maps(elevation, config)


def goal_scorer(maps, goals: torch.Tensor, map_index: torch.Tensor, config: PlannerConfig, footprint):
    """``score(paths (P, N, 3)) -> PathScores`` for P problems: goal ``goals[i]`` on map ``map_index[i]``
    of ``maps`` (`ground_truth_maps`), the robot at the origin; geodesic distances to each goal, footprint
    collisions and success within the config's radius (docs/DESIGN.md section 5). With no goals (a batch
    of teleop-only frames whose slots are all empty) every score is an empty tensor."""
    if len(goals) == 0:
        return _empty_scores
    origin = torch.zeros(len(goals), 2, device=goals.device)
    field = goal_distance_field(maps.gdf_obstacle[map_index], goals[:, :2], origin, config).field
    return functools.partial(
        metrics.score_paths,
        goal_xy=goals[:, :2],
        distance_field=field,
        obstacle=maps.obstacle[map_index],
        resolution=config.map_resolution_m,
        footprint=footprint,
        radius_m=config.success_radius_m,
    )


def _empty_scores(paths: torch.Tensor) -> metrics.PathScores:
    empty = torch.zeros(0, device=paths.device)
    flags = torch.zeros(0, dtype=torch.bool, device=paths.device)
    return metrics.PathScores(
        length=empty,
        shortest=empty,
        final_distance=empty,
        closest_distance=empty,
        collided=flags,
        success=flags,
        success_closest=flags,
        spl=empty,
    )


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _pick_gallery(sources: np.ndarray, n: int) -> set[int]:
    """Evenly spread frame positions, a frame without geometric goals swapped for one with the most."""
    f = len(sources)
    if n <= 0 or f == 0:
        return set()
    n_geo = (sources == schema.SOURCE_GEOMETRIC).sum(axis=1)
    richest = np.argsort(-n_geo, kind="stable")
    rows = np.linspace(0, f - 1, min(n, f)).round().astype(int).tolist()
    picked = [r if n_geo[r] > 0 else int(richest[i % f]) for i, r in enumerate(rows)]
    return set(picked)


def evaluate(
    dataset,
    methods: Sequence[str | Method | Callable],
    config: EvalConfig | None = None,
    elevation_fn: ElevationFn | None = None,
    policy_path: str | None = None,
) -> EvalResults:
    """Score ``methods`` on the D_TEL and D_AUG goals of a LiMo ``LeRobotDataset`` (module docstring).

    Args:
        dataset: a ``LeRobotDataset`` in the LiMo schema.
        methods: names among `lerobot_limo.evaluation.methods.BUILTIN_METHODS`, `Method` objects, or
            callables ``fn(batch: FrameBatch) -> (F, G, 50, 3)``.
        config: `EvalConfig`.
        elevation_fn: ground-truth elevation map of a frame (default: the stored one).
        policy_path: checkpoint of the ``policy`` method (folder or hub repo id).
    """
    config = config or EvalConfig()
    start_wall = time.perf_counter()
    check_evaluable(dataset, elevation_fn)
    episodes = resolve_episodes(dataset, config.episodes, config.split)
    resolved = resolve_methods(methods, policy_path, config.device, config.straight_line_max_m)
    rows = frame_rows(dataset, episodes, config.frame_stride)
    gallery_positions = _pick_gallery(goal_sources_of(dataset, rows), config.gallery_frames)
    frames = EvaluationFrames(dataset, rows, elevation_fn)
    loader = make_loader(frames, config.batch_size, config.num_workers)
    device = torch.device(config.device)
    pc = config.planner
    res = pc.map_resolution_m
    footprint = metrics.footprint_points(pc.footprint_x, pc.footprint_y, res, device)

    columns: dict[str, list] = {
        k: [] for k in ("index", "slot", "source", "goal", "shortest", "oracle_final")
    }
    method_columns: dict[str, dict[str, list]] = {m.name: {} for m in resolved}
    seconds = dict.fromkeys([m.name for m in resolved], 0.0)
    oracle_seconds = 0.0
    gallery: list[GalleryFrame] = []
    total_goals = 0
    position = 0
    bar = tqdm(total=len(frames), desc="limo-eval", unit="frame", disable=not config.progress)
    for raw in loader:
        images = {k: raw[k] for k in frames.camera_keys}
        goals = raw[schema.GOAL_KEY].to(device)
        sources = raw[schema.GOAL_SOURCE_KEY].to(device)
        f, g = sources.shape
        used = (sources >= 0) & torch.isfinite(goals).all(dim=-1)
        frame_of = torch.arange(f, device=device)[:, None].expand(f, g)[used]
        slot_of = torch.arange(g, device=device)[None, :].expand(f, g)[used]
        index = raw["index"].to(device)
        used_goals = goals[used]
        p = int(used.sum())

        maps = ground_truth_maps(raw[schema.ELEVATION_KEY].to(device), pc)
        oracle_paths = torch.full((f, g, schema.NUM_WAYPOINTS, 3), float("nan"), device=device)
        _sync(device)
        t0 = time.perf_counter()
        if p:
            seeds = (config.seed + index[frame_of] * g + slot_of).tolist()
            oracle_paths[used] = plan_paths(
                maps, used_goals, pc, seed=seeds, map_index=frame_of
            ).paths.float()
        _sync(device)
        oracle_seconds += time.perf_counter() - t0

        batch = FrameBatch(
            images=images,
            goals=raw[schema.GOAL_KEY],
            sources=raw[schema.GOAL_SOURCE_KEY],
            labels=raw[schema.ACTION_KEY],
            states=raw[schema.STATE_KEY],
            elevation=raw[schema.ELEVATION_KEY],
            maps=maps,
            oracle_paths=oracle_paths.cpu(),
            indices=raw["index"],
            episodes=raw["episode_index"],
        )
        score = goal_scorer(maps, used_goals, frame_of, pc, footprint)
        oracle = score(oracle_paths[used])
        columns["index"].append(index[frame_of].cpu())
        columns["slot"].append(slot_of.cpu())
        columns["source"].append(sources[used].cpu())
        columns["goal"].append(used_goals.cpu())
        columns["shortest"].append(oracle.shortest.cpu())
        columns["oracle_final"].append(oracle.final_distance.cpu())

        batch_paths = {}
        for method in resolved:
            _sync(device)
            t0 = time.perf_counter()
            paths = method(batch)
            _sync(device)
            seconds[method.name] += time.perf_counter() - t0
            paths = torch.as_tensor(paths).to(device).float()
            if paths.shape[:2] != (f, g) or paths.shape[-1] < 3:
                raise ValueError(
                    f"method {method.name!r} returned paths of shape {tuple(paths.shape)}, expected "
                    f"({f}, {g}, N, 3)"
                )
            batch_paths[method.name] = paths
            scored = torch.ones(p, dtype=torch.bool, device=device)
            if method.goal_sources is not None:
                scored = torch.isin(sources[used], torch.tensor(method.goal_sources, device=device))
            s = score(torch.nan_to_num(paths[used][..., :3]))
            cols = method_columns[method.name]
            for key, value in (
                ("scored", scored),
                ("collided", s.collided),
                ("success", s.success),
                ("success_closest", s.success_closest),
                ("spl", s.spl),
                ("final_distance_m", s.final_distance),
                ("length_m", s.length),
            ):
                cols.setdefault(key, []).append(value.cpu())

        for local in range(f):
            if position + local in gallery_positions:
                first = frames.camera_keys[0]
                gallery.append(
                    GalleryFrame(
                        index=int(raw["index"][local]),
                        episode=int(raw["episode_index"][local]),
                        state=raw[schema.STATE_KEY][local].numpy(),
                        camera_key=first,
                        image=images[first][local].numpy(),
                        risk=maps.risk[local].cpu().numpy(),
                        obstacle=maps.obstacle[local].cpu().numpy(),
                        elevation=raw[schema.ELEVATION_KEY][local].numpy(),
                        goals=raw[schema.GOAL_KEY][local].numpy(),
                        sources=raw[schema.GOAL_SOURCE_KEY][local].numpy(),
                        labels=raw[schema.ACTION_KEY][local].numpy(),
                        oracle_paths=oracle_paths[local].cpu().numpy(),
                        paths={k: v[local].cpu().numpy() for k, v in batch_paths.items()},
                    )
                )
        position += f
        total_goals += p
        bar.update(f)
    bar.close()

    def cat(values: list, dtype=None) -> np.ndarray:
        return torch.cat(values).numpy() if values else np.zeros(0, dtype=dtype)

    shortest = cat(columns["shortest"], np.float32)
    oracle_final = cat(columns["oracle_final"], np.float32)
    records = GoalRecords(
        index=cat(columns["index"], np.int64),
        slot=cat(columns["slot"], np.int64),
        source=cat(columns["source"], np.int64),
        goal=torch.cat(columns["goal"]).numpy() if columns["goal"] else np.zeros((0, 3), np.float32),
        shortest_m=shortest,
        oracle_final_m=oracle_final,
        kept=oracle_final <= pc.success_radius_m,
        scores={
            name: GoalScores(**{k: cat(cols.get(k, [])) for k in GoalScores.__dataclass_fields__})
            for name, cols in method_columns.items()
        },
    )
    if "planner" in seconds:  # the oracle's paths are planned for the filter; the planner's time is theirs
        seconds["planner"] += oracle_seconds
    timing = {name: MethodTiming(round(s, 4), len(frames), total_goals) for name, s in seconds.items()}
    return EvalResults(
        goal_sets={spec.key: _aggregate(spec, records, resolved) for spec in GOAL_SETS},
        method_labels={m.name: m.label for m in resolved},
        records=records,
        gallery=gallery,
        timing=timing,
        num_frames=len(frames),
        episodes=episodes,
        seed=config.seed,
        wall_seconds=round(time.perf_counter() - start_wall, 3),
        config={**_config_dict(config), "policy_path": None if policy_path is None else str(policy_path)},
    )


def _config_dict(config: EvalConfig) -> dict:
    out = asdict(config)
    out["planner"] = asdict(config.planner)
    return out


def _aggregate(spec: GoalSetSpec, records: GoalRecords, methods: Sequence[Method]) -> GoalSetResult:
    in_set = np.isin(records.source, spec.sources)
    keep = in_set & records.kept
    out: dict[str, MethodScores] = {}
    for method in methods:
        if method.goal_sources is not None and not set(spec.sources) <= set(method.goal_sources):
            continue  # e.g. recorded paths exist for teleop goals only: no D_AUG entry
        s = records.scores[method.name]
        chosen = keep & s.scored
        n = int(chosen.sum())
        if n == 0:
            continue

        def pct(values: np.ndarray, chosen=chosen, n=n) -> float:
            return round(100.0 * float(np.asarray(values, dtype=np.float64)[chosen].sum()) / n, 4)

        out[method.name] = MethodScores(
            collision=pct(s.collided),
            success=pct(s.success),
            spl=pct(s.spl),
            n=n,
            success_closest=pct(s.success_closest),
            mean_final_distance_m=round(float(s.final_distance_m[chosen].mean()), 4),
        )
    return GoalSetResult(spec.key, spec.label, int(keep.sum()), int(in_set.sum()), out)
