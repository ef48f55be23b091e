"""``limo-plan-viz``: a PNG of one frame of a LiMo dataset: elevation, risk, geodesic field, goals, paths.

Examples::

    limo-plan-viz --root=data/limo_demo_geo --episode_index=0 --frame_index=40 --output=frame40.png
    limo-plan-viz --repo_id=me/limo_gt_geo --index=1234 --replan=true --output=frame.png

The stored goals and paths of every non-empty slot are drawn (slot 0 teleop, slots 1..K geometric).
``--replan=true`` also plans the same goals again with ``--planner.*`` (or, for a frame without goals,
``--geometric.goals_per_frame`` fresh D_GEO goals, as limo-label draws them) and stacks that picture below
the stored one.
"""

from __future__ import annotations

import io
import logging
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lerobot_limo import dataset_schema as schema
from lerobot_limo.cli.common import parse_config
from lerobot_limo.planning.config import GeometricLabelConfig, PlannerConfig
from lerobot_limo.video_backend import video_backend

logger = logging.getLogger("limo-plan-viz")


@dataclass
class PlanVizConfig:
    """``limo-plan-viz`` options.

    Args:
        root: folder of the LiMo dataset.
        repo_id: or its id (``$HF_LEROBOT_HOME/<repo_id>``, downloaded from the hub if absent).
        episode_index / frame_index: the frame, by episode and position in it...
        index: ...or by its global dataset index.
        output: PNG path to write.
        replan: also plan the frame's goals again and draw the result below the stored paths.
        geometric: the goals drawn for a frame with no stored goal when replanning, as limo-label's
            ``--geometric.*``; ``--geometric.seed`` also seeds the replanning (the labeller's per-frame stream).
        field_goal: which drawn goal's geodesic field is shown (0 = the first).
        planner: planner parameters for the risk, field and replanning (match the labelling run's).
        device: "cpu" or "cuda".
    """

    root: Path | None = None
    repo_id: str | None = None
    episode_index: int | None = None
    frame_index: int | None = None
    index: int | None = None
    output: Path = Path("plan.png")
    replan: bool = False
    geometric: GeometricLabelConfig = field(default_factory=GeometricLabelConfig)
    field_goal: int = 0
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    device: str = "cpu"

    def __post_init__(self):
        if self.root is None and self.repo_id is None:
            raise ValueError("give the dataset: --root=<folder> or --repo_id=<user/name>")
        by_episode = self.episode_index is not None or self.frame_index is not None
        if (self.index is None) == (not by_episode) or (
            by_episode and (self.episode_index is None or self.frame_index is None)
        ):
            raise ValueError("pick the frame with --index=N, or with --episode_index=E --frame_index=F")
        if Path(self.output).suffix.lower() != ".png":
            raise ValueError(f"--output must be a .png file, got {self.output}")


@dataclass
class FrameLabels:
    """One frame as stored: its elevation map and non-empty goal slots."""

    index: int
    episode_index: int
    frame_index: int
    elevation: np.ndarray
    slots: np.ndarray  # (S,) slot numbers of the non-empty slots
    sources: np.ndarray  # (S,)
    goals: np.ndarray  # (S, 3)
    paths: np.ndarray  # (S, 50, 3)


def load_frame(cfg: PlanVizConfig) -> FrameLabels:
    """Read the frame's elevation and goal slots (no video is decoded)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    repo_id = cfg.repo_id or f"local/{Path(cfg.root).name}"
    if cfg.root is not None and not (Path(cfg.root) / "meta" / "info.json").is_file():
        raise FileNotFoundError(f"{cfg.root} is not a LeRobot dataset (no meta/info.json)")
    dataset = LeRobotDataset(repo_id, root=cfg.root, video_backend=video_backend())
    missing = [
        k
        for k in (schema.ELEVATION_KEY, schema.GOAL_KEY, schema.GOAL_SOURCE_KEY, schema.ACTION_KEY)
        if k not in dataset.features
    ]
    if missing:
        raise ValueError(
            f"{dataset.root} lacks the LiMo feature(s) {missing}; limo-plan-viz needs a LiMo dataset with "
            "observation.elevation (limo-convert --writer.with_elevation=true)"
        )
    if cfg.index is not None:
        if not 0 <= cfg.index < dataset.meta.total_frames:
            raise ValueError(
                f"--index={cfg.index} is out of range: the dataset has {dataset.meta.total_frames} frames"
            )
        index = cfg.index
    else:
        if not 0 <= cfg.episode_index < dataset.meta.total_episodes:
            raise ValueError(
                f"--episode_index={cfg.episode_index} is out of range: the dataset has "
                f"{dataset.meta.total_episodes} episodes"
            )
        episode = dataset.meta.episodes[cfg.episode_index]
        if not 0 <= cfg.frame_index < episode["length"]:
            raise ValueError(
                f"--frame_index={cfg.frame_index} is out of range: episode {cfg.episode_index} has "
                f"{episode['length']} frames"
            )
        index = int(episode["dataset_from_index"]) + cfg.frame_index
    row = dataset.hf_dataset.with_format("numpy")[int(index)]
    g = dataset.features[schema.GOAL_KEY]["shape"][0]
    sources = np.asarray(row[schema.GOAL_SOURCE_KEY]).reshape(g)
    slots = np.flatnonzero(sources != schema.SOURCE_EMPTY)
    return FrameLabels(
        index=int(index),
        episode_index=int(row["episode_index"]),
        frame_index=int(row["frame_index"]),
        elevation=np.asarray(row[schema.ELEVATION_KEY], dtype=np.float32),
        slots=slots,
        sources=sources[slots],
        goals=np.asarray(row[schema.GOAL_KEY], dtype=np.float32).reshape(g, 3)[slots],
        paths=np.asarray(row[schema.ACTION_KEY], dtype=np.float32).reshape(g, schema.NUM_WAYPOINTS, 3)[slots],
    )


def _stack_pngs(images: list[bytes]) -> bytes:
    from PIL import Image

    pictures = [Image.open(io.BytesIO(png)).convert("RGB") for png in images]
    width = max(p.width for p in pictures)
    canvas = Image.new("RGB", (width, sum(p.height for p in pictures)), "white")
    y = 0
    for p in pictures:
        canvas.paste(p, (0, y))
        y += p.height
    out = io.BytesIO()
    canvas.save(out, format="PNG")
    return out.getvalue()


def render_frame(cfg: PlanVizConfig) -> Path:
    """Write the PNG of the configured frame; returns its path."""
    import torch

    from lerobot_limo.planning import plan_paths, prepare_maps, render_plan

    if cfg.device.startswith("cuda") and not torch.cuda.is_available():
        raise RuntimeError(f"--device={cfg.device} but CUDA is not available here; use --device=cpu")
    frame = load_frame(cfg)
    names = ", ".join(
        f"{s}:{schema.SOURCE_NAMES.get(int(src), src)}"
        for s, src in zip(frame.slots, frame.sources, strict=True)
    )
    where = f"episode {frame.episode_index}, frame {frame.frame_index} (index {frame.index})"
    maps = prepare_maps(torch.from_numpy(frame.elevation), cfg.planner)
    field_goal = cfg.field_goal if len(frame.goals) else 0
    images = [
        render_plan(
            frame.elevation,
            frame.goals,
            frame.paths if len(frame.goals) else None,
            config=cfg.planner,
            maps=maps,
            field_goal=field_goal,
            title=f"{where}: stored slots [{names or 'none'}]",
        )
    ]
    if cfg.replan:
        goals = frame.goals
        if not len(goals):
            labeller = cfg.geometric.make_labeller(cfg.planner, cfg.device)
            goals = labeller.label(frame.elevation[None], [frame.index]).goals[0]
            goals = goals[np.isfinite(goals).all(-1)]
        if len(goals):
            device = torch.device(cfg.device)
            result = plan_paths(
                prepare_maps(torch.from_numpy(frame.elevation).to(device), cfg.planner),
                torch.from_numpy(np.ascontiguousarray(goals)).to(device),
                cfg.planner,
                seed=cfg.geometric.seed,
            )
            images.append(
                render_plan(
                    frame.elevation,
                    goals,
                    result.paths.cpu().numpy(),
                    config=cfg.planner,
                    maps=maps,
                    reached=result.reached_mask.cpu().numpy(),
                    field_goal=min(field_goal, len(goals) - 1),
                    title=f"{where}: re-planned ({cfg.planner.mode} mode, seed {cfg.geometric.seed}; dashed = not reached)",
                )
            )
        else:
            logger.warning("frame %d: no goals to re-plan (skipped by the map-validity rules)", frame.index)
    output = Path(cfg.output)
    output.parent.mkdir(parents=True, exist_ok=True)
    output.write_bytes(images[0] if len(images) == 1 else _stack_pngs(images))
    return output


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    cfg = parse_config(PlanVizConfig, argv, "limo-plan-viz")
    if cfg is None:
        return 1
    try:
        output = render_frame(cfg)
    except (FileNotFoundError, ValueError, RuntimeError) as err:
        print(f"limo-plan-viz: error: {err}", file=sys.stderr)
        return 1
    print(f"wrote {output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
