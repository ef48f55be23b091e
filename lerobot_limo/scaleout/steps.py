"""The datatrove pipeline steps of a scaled-out conversion (one per stage, plus the final aggregation).

Each step receives no documents: a datatrove task of rank r converts (or labels) the missions
``i % world_size == r`` of the work folder's plan into their shards (:mod:`lerobot_limo.scaleout.shards`),
or places the finished shards ``i % world_size == r`` (:mod:`lerobot_limo.scaleout.place`).
The steps carry the whole ``limo-convert`` config, which datatrove pickles into each worker process or
slurm job.
"""

from __future__ import annotations

from pathlib import Path

from datatrove.pipeline.base import PipelineStep

from lerobot_limo.scaleout.interrupts import worker_signals
from lerobot_limo.scaleout.shards import CONVERT, LABEL, ShardLayout, run_stage_for_rank


def library_convert():
    """The one-process conversion (``limo-convert`` without ``--executor``) that writes one shard."""
    from lerobot_limo.pipeline.convert import convert

    return convert


class _StageStep(PipelineStep):
    type = "🤖 LiMo"
    stage: str = ""

    def __init__(self, cfg, work_dir: str | Path):
        super().__init__()
        self.cfg = cfg
        self.work_dir = str(work_dir)

    def run(self, data=None, rank: int = 0, world_size: int = 1):
        convert_fn = library_convert() if self.stage == CONVERT else None
        with worker_signals(), self.track_time(unit="task"):
            counts = run_stage_for_rank(
                self.stage, self.cfg, ShardLayout(self.work_dir), rank, world_size, convert_fn
            )
        for key, value in counts.items():
            self.stat_update(f"missions_{key}", value=value)
        if data:
            yield from data


class ConvertMissions(_StageStep):
    """Convert this task's missions, one LiMo dataset (shard) each."""

    name = "convert missions"
    stage = CONVERT


class LabelMissions(_StageStep):
    """Fill this task's shards with K geometric goals per frame (the MPPI labeller; GPU where there is one)."""

    name = "label missions"
    stage = LABEL


class PlaceShards(PipelineStep):
    """Write this task's finished shards' data rows at their merged numbers (the final merge links them)."""

    type = "🤖 LiMo"
    name = "place shards"

    def __init__(self, cfg, work_dir: str | Path):
        super().__init__()
        self.cfg = cfg
        self.work_dir = str(work_dir)

    def run(self, data=None, rank: int = 0, world_size: int = 1):
        from lerobot_limo.scaleout.pipeline import place_finished_shards

        with worker_signals(), self.track_time(unit="task"):
            counts = place_finished_shards(self.cfg, ShardLayout(self.work_dir), rank, world_size)
        for key, value in counts.items():
            self.stat_update(f"shards_{key}", value=value)
        if data:
            yield from data


class AggregateShards(PipelineStep):
    """Merge the finished shards into the target dataset (the last slurm job; run in-process locally)."""

    type = "🤖 LiMo"
    name = "aggregate shards"

    def __init__(self, cfg, work_dir: str | Path):
        super().__init__()
        self.cfg = cfg
        self.work_dir = str(work_dir)

    def run(self, data=None, rank: int = 0, world_size: int = 1):
        from lerobot_limo.scaleout.pipeline import aggregate_finished_shards

        if rank == 0:
            aggregate_finished_shards(self.cfg, ShardLayout(self.work_dir))
        if data:
            yield from data
