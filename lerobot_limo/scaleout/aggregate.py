"""Merge LiMo shards into one LiMo dataset: the LeRobot v3 files, then the stats and the LiMo metadata.

:func:`aggregate_limo_shards` has two ways to merge the LeRobot part, with the same result frame by frame:

- ``method="files"`` (the default, `lerobot_limo.scaleout.merge_files`): the shards' video files are linked
  into the merged dataset's file numbering as they are (no video is read), data files are linked or get their
  bookkeeping columns rewritten in Arrow, and ``meta/episodes``, ``info.json`` and ``tasks.parquet`` are
  rewritten. Its cost grows with the number of shards and files; the only per-frame work is the data rewrite,
  spread over threads, and none at all for shards whose rows were placed ahead at their merged numbers
  (``placed``: the scale-out's parallel "place" stage, `lerobot_limo.scaleout.place`), whose data files are
  linked: the merge then writes metadata only.
- ``method="lerobot"``: LeRobot's own ``lerobot.datasets.aggregate.aggregate_datasets`` (videos concatenated
  with shifted timestamps, which re-muxes a growing file per shard) with one step replaced: the data files.
  LeRobot's ``aggregate_data`` round-trips every data file through pandas, which fails for any
  multi-dimensional feature once ``datasets`` is imported (pyarrow ``ArrowTypeError: Did not pass
  numpy.dtype object`` for ``observation.goal``, shape (G, 3), and ``action``, (G, 50, 3));
  :func:`aggregate_data_arrow` shifts ``index`` and ``episode_index`` and maps ``task_index`` in Arrow
  instead, one destination file per source file (LeRobot's ``concatenate_data=False``), one row group per
  episode. The step is bound for that one call (:func:`lerobot_limo.lerobot_compat.with_module_steps`);
  nothing of LeRobot is copied or changed for anyone else. Kept as the reference (tests/test_scaleout_merge.py)
  and for benchmarks/scaleout.py's side-by-side timing.

Both leave to us:

- ``meta/stats.json``: each shard's dataset stats describe shard-local bookkeeping numbers (every shard's
  ``index`` and ``episode_index`` start at 0, its tasks are numbered on their own). We aggregate them with
  each shard's stats shifted by its frame and episode offsets (and ``task_index`` stats recomputed where a
  shard's tasks are renumbered), which gives what a one-process conversion writes.
- ``meta/limo.json`` and ``meta/limo_frames.parquet`` (missions, splits, labeller parameters, per-frame source
  times): concatenated in shard order with episode indices shifted; labeller counts are summed.

The merged dataset is built in ``.<name>.aggregate`` beside the target and moved onto it only when complete
(`lerobot_limo.io_utils.replace_folder`); an interrupted merge leaves the target as it was.
"""

from __future__ import annotations

import copy
import json
import logging
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lerobot_limo.io_utils import LIMO_FRAMES_FILE, LIMO_META_FILE, replace_folder, write_json
from lerobot_limo.lerobot_compat import with_module_steps

logger = logging.getLogger(__name__)

_SHIFTED_STATS = ("min", "max", "mean", "q01", "q10", "q50", "q90", "q99")


@dataclass
class Shard:
    """One finished shard: a LiMo dataset (a mission, or a time window of one), merged in list order."""

    mission: str
    root: Path


def _shifted(stats: dict, key: str, offset: int) -> None:
    if key not in stats:
        return
    for stat, value in stats[key].items():
        if stat in _SHIFTED_STATS or (stat.startswith("q") and stat[1:].isdigit()):
            stats[key][stat] = np.asarray(value) + offset


def remapped_task_stats(stats: dict, task_indices: np.ndarray) -> dict:
    """``stats`` of ``task_index`` (LeRobot's layout) for a shard whose tasks got other indices in the merge,
    from the shard's frames' merged ``task_indices``."""
    values = np.asarray(task_indices, dtype=np.float64)
    out = {}
    for stat, old in stats.items():
        if stat == "count":
            out[stat] = np.asarray(old)
            continue
        if stat in ("min", "max", "mean", "std"):
            value = getattr(np, stat)(values)
        elif stat.startswith("q") and stat[1:].isdigit():
            value = np.quantile(values, int(stat[1:]) / 100)
        else:
            raise ValueError(f"unknown task_index stat {stat!r}")
        out[stat] = np.full_like(np.asarray(old, dtype=np.float64), value)
    return out


def merged_stats(
    shard_stats: list[dict],
    frame_offsets: list[int],
    episode_offsets: list[int],
    task_indices: list[np.ndarray | None] | None = None,
) -> dict:
    """Dataset stats of the merged dataset from the shards' stats (index columns shifted first; a shard's
    ``task_index`` stats recomputed from its frames' merged task indices where ``task_indices`` has them)."""
    from lerobot.datasets.compute_stats import aggregate_stats

    shifted = []
    task_indices = task_indices or [None] * len(shard_stats)
    for stats, frames, episodes, tasks in zip(
        shard_stats, frame_offsets, episode_offsets, task_indices, strict=True
    ):
        stats = copy.deepcopy(stats)
        _shifted(stats, "index", frames)
        _shifted(stats, "episode_index", episodes)
        if tasks is not None and "task_index" in stats:
            stats["task_index"] = remapped_task_stats(stats["task_index"], tasks)
        shifted.append(stats)
    return aggregate_stats(shifted)


def _sum_counts(values: list):
    """Element-wise sum of labeller summaries (numbers added, dicts of counts merged)."""
    first = values[0]
    if isinstance(first, dict):
        keys = {k for v in values for k in v}
        return {k: _sum_counts([v[k] for v in values if k in v]) for k in sorted(keys)}
    if isinstance(first, bool) or not isinstance(first, int | float):
        return first
    return sum(values)


def merged_limo_metadata(
    shard_metas: list[dict],
    episode_offsets: list[int],
    repo_id: str,
    failed_missions: dict[str, dict] | None = None,
    scaleout: dict | None = None,
) -> dict:
    """``meta/limo.json`` of the merged dataset (shard order = dataset order)."""
    merged = copy.deepcopy(shard_metas[0])
    merged["repo_id"] = repo_id
    merged["episodes"], merged["splits"], merged["missions"] = [], {}, {}
    for meta, offset in zip(shard_metas, episode_offsets, strict=True):
        for episode in meta["episodes"]:
            merged["episodes"].append({**episode, "episode_index": episode["episode_index"] + offset})
        for split, names in meta["splits"].items():
            merged["splits"].setdefault(split, []).extend(
                n for n in names if n not in merged["splits"][split]
            )
        merged["missions"].update(meta["missions"])
    for name, failure in (failed_missions or {}).items():
        merged["missions"][name] = failure
    labelling = [m["geometric_labelling"] for m in shard_metas if "geometric_labelling" in m]
    if labelling:
        parameters = {
            k: v for k, v in labelling[0].items() if k not in ("summary", "source_dataset", "created_at")
        }
        merged["geometric_labelling"] = {
            **parameters,
            "tool": "limo-convert --executor (limo-label per shard, frame ids = merged dataset index)",
            "summary": _sum_counts([m.get("summary", {}) for m in labelling]),
        }
        if "summary" in merged["geometric_labelling"]:
            s = merged["geometric_labelling"]["summary"]
            if s.get("seconds") and "plans" in s:
                s["plans_per_s"] = s["plans"] / s["seconds"]
    if scaleout is not None:
        merged["scaleout"] = scaleout
    return merged


def _merged_frames_table(shards: list[Shard], episode_offsets: list[int]):
    import pyarrow as pa
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    tables = []
    for shard, offset in zip(shards, episode_offsets, strict=True):
        table = pq.read_table(shard.root / LIMO_FRAMES_FILE)
        column = table.schema.get_field_index("episode_index")
        table = table.set_column(
            column, "episode_index", pc.add(table.column("episode_index"), pa.scalar(offset, pa.int64()))
        )
        tables.append(table)
    return pa.concat_tables(tables)


def aggregate_data_arrow(
    src_meta,
    dst_meta,
    data_idx: dict,
    data_files_size_in_mb: float,
    chunk_size: int,
    concatenate_data: bool = True,
) -> dict:
    """LeRobot's ``aggregate_data`` step, in Arrow (see the module docstring), with its parameters.

    Each source file becomes one destination file, as LeRobot's ``concatenate_data=False`` does; the file size
    limit is not used (a shard's files are already within it).
    """
    import pyarrow as pa
    import pyarrow.compute as pc
    import pyarrow.parquet as pq
    from lerobot.datasets.io_utils import write_table_one_row_group_per_episode
    from lerobot.datasets.utils import DEFAULT_DATA_PATH, update_chunk_file_indices

    pairs = sorted(
        set(zip(src_meta.episodes["data/chunk_index"], src_meta.episodes["data/file_index"], strict=True))
    )
    task_map = {
        int(src_index): int(dst_meta.tasks.loc[name, "task_index"])
        for name, src_index in src_meta.tasks["task_index"].items()
    }
    src_to_dst = {}
    for src_chunk, src_file in pairs:
        table = pq.read_table(
            src_meta.root / DEFAULT_DATA_PATH.format(chunk_index=src_chunk, file_index=src_file)
        )
        shifts = {"episode_index": dst_meta.info.total_episodes, "index": dst_meta.info.total_frames}
        for name, offset in shifts.items():
            i = table.schema.get_field_index(name)
            column = table.column(name)
            table = table.set_column(
                i, table.schema.field(name), pc.add(column, pa.scalar(offset, column.type))
            )
        i = table.schema.get_field_index("task_index")
        tasks = table.column("task_index")
        mapped = pa.array([task_map[int(t)] for t in tasks.to_pylist()], type=tasks.type)
        table = table.set_column(i, table.schema.field("task_index"), mapped)
        dst = (data_idx["chunk"], data_idx["file"])
        path = dst_meta.root / DEFAULT_DATA_PATH.format(chunk_index=dst[0], file_index=dst[1])
        if path.exists():  # the previous shard's file: move on to a new one
            dst = update_chunk_file_indices(*dst, chunk_size)
            path = dst_meta.root / DEFAULT_DATA_PATH.format(chunk_index=dst[0], file_index=dst[1])
        path.parent.mkdir(parents=True, exist_ok=True)
        write_table_one_row_group_per_episode(table, path)
        data_idx["chunk"], data_idx["file"] = dst
        src_to_dst[(src_chunk, src_file)] = dst
    data_idx["src_to_dst"] = src_to_dst
    return data_idx


def _lerobot_aggregate(repo_id: str, roots: list[Path], aggr_root: Path) -> None:
    """LeRobot's ``aggregate_datasets(roots -> aggr_root)`` with :func:`aggregate_data_arrow` as its data step."""
    from lerobot.datasets.aggregate import aggregate_datasets

    aggregate = with_module_steps(aggregate_datasets, aggregate_data=aggregate_data_arrow)
    aggregate([repo_id] * len(roots), repo_id, roots=roots, aggr_root=aggr_root, concatenate_data=False)


MERGE_METHODS = ("files", "lerobot")


def aggregate_limo_shards(
    shards: list[Shard],
    target: str | Path,
    repo_id: str,
    failed_missions: dict[str, dict] | None = None,
    scaleout: dict | None = None,
    *,
    method: str = "files",
    workers: int | None = None,
    chunks_size: int | None = None,
    placed: list | None = None,
) -> Path:
    """Merge ``shards`` (in this order) into the LiMo dataset ``target``; returns ``target``.

    ``method="files"`` (the default) places the shards' files (`lerobot_limo.scaleout.merge_files`: videos
    linked, data rows rewritten by ``workers`` threads, default the usable cores up to 8); ``"lerobot"``
    runs LeRobot's ``aggregate_datasets`` (videos concatenated; kept as the reference and for
    benchmarks/scaleout.py). ``chunks_size`` (files per chunk folder, "files" only) defaults to the shards'.
    ``placed`` ("files" only): per shard, a `merge_files.PlacedRows` (or None) where its data rows may have
    been written ahead at their merged numbers; current ones are linked, the others rewritten here.
    The caller decides whether an existing ``target`` may be replaced (`check_overwritable`); it is replaced
    only once the merged dataset is complete.
    """
    import pyarrow.parquet as pq
    from lerobot.datasets.io_utils import load_stats, write_stats

    from lerobot_limo.scaleout.merge_files import (
        merge_shard_files,
        plan_merge,
        read_shard,
        shard_task_indices,
    )

    if not shards:
        raise ValueError("no shards to aggregate")
    if method not in MERGE_METHODS:
        raise ValueError(f"merge method {method!r} is not one of {list(MERGE_METHODS)}")
    target = Path(target)
    staging = target.parent / f".{target.name}.aggregate"
    if staging.exists():
        logger.warning("removing %s left by an interrupted aggregation", staging)
        shutil.rmtree(staging)
    target.parent.mkdir(parents=True, exist_ok=True)
    try:
        files = [read_shard(s.mission, s.root) for s in shards]
        frame_offsets = np.cumsum([0] + [f.info.total_frames for f in files])[:-1].astype(int).tolist()
        episode_offsets = np.cumsum([0] + [f.info.total_episodes for f in files])[:-1].astype(int).tolist()
        plan_merge(files, chunks_size)  # offsets, task numbering, file numbers; checks the shards agree
        if method == "files":
            for f, where in zip(files, placed or [None] * len(files), strict=True):
                f.placed = where
            workers = workers or min(8, len(os.sched_getaffinity(0)))
            counts = merge_shard_files(files, staging, workers=workers, chunks_size=chunks_size)
            logger.info(
                "data files: %d placed ahead (linked), %d linked as they are, %d rewritten by the merge",
                counts["placed"],
                counts["linked"],
                counts["rewritten"],
            )
        else:
            _lerobot_aggregate(repo_id, [s.root for s in shards], staging)
        shard_stats = [load_stats(s.root) for s in shards]
        tasks = [shard_task_indices(f) for f in files]
        write_stats(merged_stats(shard_stats, frame_offsets, episode_offsets, tasks), staging)
        limo_metas = [json.loads((s.root / LIMO_META_FILE).read_text()) for s in shards]
        if scaleout is not None:
            scaleout = {
                **scaleout,
                "shards": [
                    {
                        "mission": s.mission,
                        "frame_offset": fo,
                        "episode_offset": eo,
                        "frames": f.info.total_frames,
                    }
                    for s, fo, eo, f in zip(shards, frame_offsets, episode_offsets, files, strict=True)
                ],
            }
        write_json(
            staging / LIMO_META_FILE,
            merged_limo_metadata(limo_metas, episode_offsets, repo_id, failed_missions, scaleout),
        )
        pq.write_table(_merged_frames_table(shards, episode_offsets), staging / LIMO_FRAMES_FILE)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    replace_folder(staging, target)
    return target
