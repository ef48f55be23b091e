"""The scale-out's "place" stage: every shard's data rows written ahead at their merged numbers, in parallel.

Once the last shard stage has finished, every shard's frame and episode offsets, task numbering and
destination file numbers in the merged dataset follow from the shards' metadata alone (``meta/info.json``
totals, ``meta/episodes``' file numbers, ``meta/tasks.parquet``; `merge_files.plan_merge`). A place task
rewrites the data files of its shards (``i % world_size == rank`` of the merge's shard list) with the
merged ``index``, ``episode_index`` and ``task_index`` into the work folder::

    place/<shard>/data/chunk-XXX/file-YYY.parquet   at the merged dataset's file numbers
    place/<shard>.done.json                         what they depend on (`merge_files.placement_depends`):
                                                    the shard's completion marker (digest), offsets, task
                                                    map, file numbers, chunks_size; the files' sizes

so that the final merge links them and writes metadata only. A placed shard whose marker names other
dependencies (a shard before it redone with another frame count, say) is stale and redone on a resume; a
shard that could not be placed is rewritten by the merge itself (the fallback of
:func:`lerobot_limo.scaleout.aggregate.aggregate_limo_shards`).
"""

from __future__ import annotations

import logging

from lerobot_limo.scaleout.aggregate import Shard
from lerobot_limo.scaleout.merge_files import (
    PlacedRows,
    ShardFiles,
    placed_data_files,
    plan_merge,
    read_shard,
    write_placed_rows,
)
from lerobot_limo.scaleout.shards import ShardLayout, _digest

logger = logging.getLogger(__name__)

PLACE = "place"


def placed_rows(layout: ShardLayout, shard: Shard) -> PlacedRows:
    """Where ``shard`` (a finished ``<stage>/<key>`` folder of the work folder) has its placed rows, and
    the identity of the shard they come from (a digest of its completion marker)."""
    stage, key = shard.root.parent.name, shard.root.name
    return PlacedRows(layout.shard(PLACE, key), _digest(layout.read_marker(stage, key) or {}))


def plan_placement(layout: ShardLayout, shards: list[Shard]) -> list[ShardFiles]:
    """The merge's plan for ``shards`` (in dataset order), each with its placed-rows folder."""
    files = [read_shard(s.mission, s.root) for s in shards]
    plan_merge(files)
    for shard, f in zip(shards, files, strict=True):
        f.placed = placed_rows(layout, shard)
    return files


def unplaced(files: list[ShardFiles]) -> list[int]:
    """Positions of the planned shards whose placed rows are missing or stale."""
    return [i for i, f in enumerate(files) if placed_data_files(f) is None]


def place_for_rank(files: list[ShardFiles], rank: int, world_size: int) -> dict[str, int]:
    """One place task: the shards ``i % world_size == rank`` not placed yet. A shard that fails is logged
    and left to the merge (which rewrites its rows itself); the task goes on with the others."""
    counts = {"done": 0, "skipped": 0, "failed": 0}
    for i, f in enumerate(files):
        if i % world_size != rank:
            continue
        if placed_data_files(f) is not None:
            counts["skipped"] += 1
            continue
        try:
            write_placed_rows(f)
            counts["done"] += 1
        except Exception as err:  # the merge falls back to rewriting this shard's rows
            logger.error(
                "placing shard %s failed (%s: %s); the merge rewrites it", f.name, type(err).__name__, err
            )
            counts["failed"] += 1
    return counts
