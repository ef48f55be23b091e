"""A merge of LeRobot v3 shards that places their files instead of concatenating them.

LeRobot v3 lets a dataset hold any number of data and video files (``data/chunk-XXX/file-YYY.parquet``,
``videos/<key>/chunk-XXX/file-YYY.mp4``, at most ``chunks_size`` files per chunk folder); each episode's row
of ``meta/episodes`` names its files and, for a video, where in the file it starts
(``videos/<key>/from_timestamp``). :func:`merge_shard_files` therefore merges shards without touching a
video frame:

- every video file of every shard is hard-linked (copied across file systems) to the next free file number
  of the merged dataset, in dataset order; an episode keeps its own ``from/to_timestamp`` within its file;
- data files get the next free numbers too; the file of a shard whose bookkeeping columns need no change
  (the first shard, with the same tasks) is linked, every other one is rewritten in Arrow with ``index``
  and ``episode_index`` shifted and ``task_index`` mapped, one row group per episode as LeRobot writes them.
  This is the only step whose cost grows with frames (about 1 ms per frame and core with 200 x 200 maps,
  benchmarks/RESULTS.md "Scale-out"); files are rewritten by ``workers`` threads (Arrow's Parquet reader and
  writer release the GIL);
- ``meta/episodes`` is rewritten in Arrow: episode indices, ``dataset_from/to_index``, the new file numbers,
  and the per-episode stats of the bookkeeping columns (shifted, as LeRobot's own aggregation does);
- ``meta/info.json`` (totals, the one ``train`` split LeRobot's aggregation writes), ``meta/tasks.parquet``
  (the shards' tasks in order of first appearance) through LeRobot's own readers and writers.

The data rewrite is per frame because a shard must stay a valid LeRobot dataset of its own (0-based
``index`` and ``episode_index``, which its own metadata and LeRobotDataset rely on). It can be done ahead,
in parallel, shard by shard (:func:`write_placed_rows`; the scale-out's "place" stage,
`lerobot_limo.scaleout.place`): a shard's rows are written at their merged numbers into a folder of their
own, with a marker naming what they depend on (:func:`placement_depends`: the shard's identity, its frame
and episode offsets, its task map, its destination file numbers, ``chunks_size``). A shard whose
:attr:`ShardFiles.placed` folder is current has its data files linked by the merge, which then writes
metadata only; any other shard (none placed, a stale or missing placed file) is rewritten by the merge
itself as before. :func:`merge_shard_files` returns how many data files it took from each source.

Everything else of a LiMo dataset (``meta/stats.json``, ``meta/limo.json``, ``meta/limo_frames.parquet``) is
the caller's (`lerobot_limo.scaleout.aggregate`). The files are written into ``staging``, which the caller
moves in place when complete. Hard links share the shards' bytes: shards are only ever replaced by renaming
a new folder in place, so a redone shard never changes a merged dataset (and deleting the work folder
leaves the merged dataset whole).
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

logger = logging.getLogger(__name__)

#: per-episode stats that move with a constant shift of the column (count and std do not)
_SHIFTED = ("min", "max", "mean")
_TASK_QUANTILES = {"q01": 0.01, "q10": 0.10, "q50": 0.50, "q90": 0.90, "q99": 0.99}
_EPISODES_FILE = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"


def _is_shifted_stat(stat: str) -> bool:
    return stat in _SHIFTED or (stat.startswith("q") and stat[1:].isdigit())


@dataclass(frozen=True)
class PlacedRows:
    """Where a shard's data files are (or are to be) written at their merged numbers.

    Args:
        folder: the shard's placed files, in the dataset's ``data_path`` layout; its marker is
            ``<folder>.done.json`` beside it.
        source: identity of the shard version the rows are made from (the scale-out uses a digest of the
            shard's completion marker): a redone shard makes its placed rows stale.
    """

    folder: Path
    source: str

    @property
    def marker(self) -> Path:
        return self.folder.with_name(f"{self.folder.name}.done.json")


@dataclass
class ShardFiles:
    """One shard as the merge sees it: its LeRobot metadata and where its files go."""

    name: str
    root: Path
    info: object  # lerobot's DatasetInfo
    episodes: object  # pyarrow.Table of meta/episodes, in episode order
    tasks: list[str]  # by the shard's task_index
    frame_offset: int = 0
    episode_offset: int = 0
    task_map: dict[int, int] = field(default_factory=dict)  # shard task_index -> merged task_index
    data_files: dict[tuple[int, int], tuple[int, int]] = field(default_factory=dict)
    video_files: dict[str, dict[tuple[int, int], tuple[int, int]]] = field(default_factory=dict)
    chunks_size: int = 0  # files per chunk folder of the merged dataset (set by plan_merge)
    placed: PlacedRows | None = None  # data rows written ahead at the merged numbers, if any

    @property
    def video_keys(self) -> list[str]:
        return [k for k, f in self.info.features.items() if f.get("dtype") == "video"]

    def unchanged_rows(self) -> bool:
        """Whether the shard's data rows need no change in the merged dataset."""
        return (
            self.frame_offset == 0
            and self.episode_offset == 0
            and all(k == v for k, v in self.task_map.items())
        )


def read_shard(name: str, root: Path) -> ShardFiles:
    """A shard's info, episodes table and tasks (LeRobot's readers for info and tasks)."""
    import pyarrow as pa
    import pyarrow.parquet as pq
    from lerobot.datasets.io_utils import load_info, load_tasks

    root = Path(root)
    files = sorted((root / "meta" / "episodes").glob("*/*.parquet"))
    if not files:
        raise FileNotFoundError(f"shard {name}: no meta/episodes/*/*.parquet under {root}")
    episodes = pa.concat_tables([pq.read_table(f) for f in files]).combine_chunks()
    tasks_df = load_tasks(root)
    tasks = [str(t) for t in tasks_df.sort_values("task_index").index]
    if list(tasks_df.sort_values("task_index")["task_index"]) != list(range(len(tasks))):
        raise ValueError(f"shard {name}: meta/tasks.parquet task indices are not 0..{len(tasks) - 1}")
    return ShardFiles(name, root, load_info(root), episodes, tasks)


def _check_compatible(shards: list[ShardFiles]) -> None:
    first = shards[0]
    for shard in shards[1:]:
        for what in ("codebase_version", "fps", "robot_type", "features", "data_path", "video_path"):
            mine, theirs = getattr(shard.info, what), getattr(first.info, what)
            if mine == theirs:
                continue
            if isinstance(mine, dict) and isinstance(theirs, dict):
                detail = f"differing in {sorted(k for k in mine.keys() | theirs.keys() if mine.get(k) != theirs.get(k))}"
            else:
                detail = f"{mine!r} vs {theirs!r}"
            raise ValueError(
                f"shard {shard.name} has another {what} than shard {first.name} ({detail}); shards of one "
                "merge must come from one conversion's settings"
            )


def _numbering(chunks_size: int):
    """File numbers (chunk, file) in order, ``chunks_size`` files per chunk (LeRobot's rule)."""
    from lerobot.datasets.utils import update_chunk_file_indices

    chunk, file = 0, 0
    while True:
        yield chunk, file
        chunk, file = update_chunk_file_indices(chunk, file, chunks_size)


def _pairs(episodes, prefix: str) -> list[tuple[int, int]]:
    chunks = episodes.column(f"{prefix}/chunk_index").to_pylist()
    files = episodes.column(f"{prefix}/file_index").to_pylist()
    return sorted(set(zip(chunks, files, strict=True)))


def plan_merge(shards: list[ShardFiles], chunks_size: int | None = None) -> list[str]:
    """Fill in every shard's offsets, task map and file numbers (in shard order); returns the merged tasks.

    ``chunks_size`` (files per chunk folder) defaults to the first shard's.
    """
    if not shards:
        raise ValueError("no shards to merge")
    _check_compatible(shards)
    chunks_size = chunks_size or shards[0].info.chunks_size
    tasks: list[str] = []
    for shard in shards:
        for task in shard.tasks:
            if task not in tasks:
                tasks.append(task)
    data_numbers = _numbering(chunks_size)
    video_numbers = {key: _numbering(chunks_size) for key in shards[0].video_keys}
    frames = episodes = 0
    for shard in shards:
        shard.frame_offset, shard.episode_offset = frames, episodes
        shard.chunks_size = chunks_size
        shard.task_map = {i: tasks.index(t) for i, t in enumerate(shard.tasks)}
        shard.data_files = {pair: next(data_numbers) for pair in _pairs(shard.episodes, "data")}
        shard.video_files = {
            key: {pair: next(video_numbers[key]) for pair in _pairs(shard.episodes, f"videos/{key}")}
            for key in shard.video_keys
        }
        frames += shard.info.total_frames
        episodes += shard.info.total_episodes
        if shard.episodes.num_rows != shard.info.total_episodes:
            raise ValueError(
                f"shard {shard.name}: meta/episodes holds {shard.episodes.num_rows} episode(s), "
                f"meta/info.json says {shard.info.total_episodes}"
            )
    return tasks


def link_or_copy(src: Path, dst: Path) -> None:
    """``dst`` as a hard link to ``src``, or a copy where the two are on different file systems."""
    dst.parent.mkdir(parents=True, exist_ok=True)
    try:
        os.link(src, dst)
    except OSError:
        shutil.copy2(src, dst)


def _replaced(table, name: str, values):
    import pyarrow as pa

    i = table.schema.get_field_index(name)
    return table.set_column(i, table.schema.field(name), pa.array(values, type=table.schema.field(name).type))


def _shifted_rows(table, shard: ShardFiles):
    """A shard's data rows with ``index``/``episode_index`` shifted and ``task_index`` mapped (Arrow)."""
    import pyarrow as pa
    import pyarrow.compute as pc

    for name, offset in (("index", shard.frame_offset), ("episode_index", shard.episode_offset)):
        column = table.column(name)
        table = table.set_column(
            table.schema.get_field_index(name),
            table.schema.field(name),
            pc.add(column, pa.scalar(offset, column.type)),
        )
    lookup = np.array([shard.task_map[i] for i in range(len(shard.tasks))], dtype=np.int64)
    tasks = table.column("task_index").to_numpy()
    return _replaced(table, "task_index", lookup[tasks])


def shard_task_indices(shard: ShardFiles) -> np.ndarray | None:
    """The merged ``task_index`` of every frame of a shard whose tasks are renumbered (planned first);
    None when the numbering is unchanged. Reads only that column."""
    import pyarrow.parquet as pq

    if all(k == v for k, v in shard.task_map.items()):
        return None
    lookup = np.array([shard.task_map[i] for i in range(len(shard.tasks))], dtype=np.int64)
    columns = [
        pq.read_table(
            shard.root / shard.info.data_path.format(chunk_index=c, file_index=f), columns=["task_index"]
        )
        for c, f in shard.data_files
    ]
    return lookup[np.concatenate([t.column("task_index").to_numpy() for t in columns])]


def write_rows(table, path: Path) -> None:
    """Data rows as LeRobot lays them out (snappy, one row group per episode), without dictionary pages
    for the nested list columns: images of maps and trajectories are not worth a dictionary, and trying one
    doubled the time of writing them."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    episodes = table.column("episode_index").to_numpy()
    starts = np.concatenate(([0], np.flatnonzero(np.diff(episodes)) + 1, [len(episodes)]))
    flat = [f.name for f in table.schema if not pa.types.is_nested(f.type)]
    with pq.ParquetWriter(path, table.schema, compression="snappy", use_dictionary=flat) as writer:
        for start, stop in zip(starts[:-1], starts[1:], strict=True):
            writer.write_table(table.slice(start, stop - start))


def _place_data_file(shard: ShardFiles, src: Path, dst: Path) -> None:
    import pyarrow.parquet as pq

    if shard.unchanged_rows():
        link_or_copy(src, dst)
        return
    dst.parent.mkdir(parents=True, exist_ok=True)
    write_rows(_shifted_rows(pq.read_table(src), shard), dst)


# ---------------------------------------------------------------- data rows placed ahead, shard by shard


def placement_depends(shard: ShardFiles) -> dict:
    """What a shard's placed rows depend on (planned first; ``shard.placed`` set): JSON-ready."""
    return {
        "source": shard.placed.source,
        "frame_offset": shard.frame_offset,
        "episode_offset": shard.episode_offset,
        "task_map": [[k, v] for k, v in sorted(shard.task_map.items())],
        "data_files": [[*src, *dst] for src, dst in sorted(shard.data_files.items())],
        "chunks_size": shard.chunks_size,
        "data_path": shard.info.data_path,
    }


def _depends_digest(shard: ShardFiles) -> str:
    return hashlib.sha256(json.dumps(placement_depends(shard), sort_keys=True).encode()).hexdigest()[:16]


def _merged_data_path(shard: ShardFiles, dst: tuple[int, int]) -> str:
    return shard.info.data_path.format(chunk_index=dst[0], file_index=dst[1])


def placed_data_files(shard: ShardFiles) -> dict[tuple[int, int], Path] | None:
    """The shard's placed data files by merged file number, when its placed folder is current (marker of
    the same dependencies, every file there with its recorded size); None otherwise."""
    if shard.placed is None:
        return None
    try:
        marker = json.loads(shard.placed.marker.read_text())
    except (OSError, ValueError):
        return None
    if marker.get("depends_digest") != _depends_digest(shard):
        return None
    files = {dst: shard.placed.folder / _merged_data_path(shard, dst) for dst in shard.data_files.values()}
    sizes = marker.get("sizes", {})
    for dst, path in files.items():
        try:
            if path.stat().st_size != sizes.get(_merged_data_path(shard, dst)):
                return None
        except OSError:
            return None
    return files


def write_placed_rows(shard: ShardFiles) -> dict:
    """Write a shard's data files at their merged numbers into ``shard.placed.folder`` (planned first),
    then its marker; returns the marker. Built in a folder beside it and renamed when complete, so an
    interruption leaves no placed folder behind a current marker."""
    from lerobot_limo.io_utils import replace_folder, write_json

    placed = shard.placed
    placed.marker.unlink(missing_ok=True)
    building = placed.folder.with_name(f".{placed.folder.name}.placing")
    if building.exists():
        shutil.rmtree(building)
    sizes = {}
    try:
        for (sc, sf), dst in shard.data_files.items():
            src = shard.root / shard.info.data_path.format(chunk_index=sc, file_index=sf)
            rel = _merged_data_path(shard, dst)
            _place_data_file(shard, src, building / rel)
            sizes[rel] = (building / rel).stat().st_size
    except BaseException:
        shutil.rmtree(building, ignore_errors=True)
        raise
    replace_folder(building, placed.folder)
    marker = {"depends_digest": _depends_digest(shard), "depends": placement_depends(shard), "sizes": sizes}
    write_json(placed.marker, marker)
    return marker


def place_files(shards: list[ShardFiles], staging: Path, workers: int = 1) -> dict[str, int]:
    """Put every shard's data and video files at their merged numbers under ``staging`` (planned first).

    Returns how many data files were taken from placed rows (``placed``, linked), linked from a shard whose
    rows need no change (``linked``), and rewritten here (``rewritten``).
    """
    info = shards[0].info
    jobs = []
    counts = {"placed": 0, "linked": 0, "rewritten": 0}
    for shard in shards:
        for key, numbers in shard.video_files.items():
            for (sc, sf), (dc, df) in numbers.items():
                src = shard.root / info.video_path.format(video_key=key, chunk_index=sc, file_index=sf)
                link_or_copy(
                    src, staging / info.video_path.format(video_key=key, chunk_index=dc, file_index=df)
                )
        ready = placed_data_files(shard)
        if shard.placed is not None and ready is None:
            logger.info("shard %s: no current placed rows; the merge rewrites them", shard.name)
        for (sc, sf), dst in shard.data_files.items():
            target = staging / _merged_data_path(shard, dst)
            if ready is not None:
                link_or_copy(ready[dst], target)
                counts["placed"] += 1
                continue
            src = shard.root / info.data_path.format(chunk_index=sc, file_index=sf)
            jobs.append((shard, src, target))
            counts["linked" if shard.unchanged_rows() else "rewritten"] += 1
    if workers <= 1:
        for job in jobs:
            _place_data_file(*job)
        return counts
    with ThreadPoolExecutor(max_workers=workers, thread_name_prefix="limo-merge") as pool:
        for future in [pool.submit(_place_data_file, *job) for job in jobs]:
            future.result()  # the first failure is raised here; the caller removes staging
    return counts


# ---------------------------------------------------------------- meta/episodes


def _shift_list_column(column, offset: float):
    """A list<double> (or double) stats column with every value shifted by ``offset``."""
    import pyarrow as pa
    import pyarrow.compute as pc

    column = column.combine_chunks() if isinstance(column, pa.ChunkedArray) else column
    if not pa.types.is_list(column.type):
        return pc.add(column, pa.scalar(offset, column.type))
    values = pc.add(column.flatten(), pa.scalar(offset, column.type.value_type))
    offsets = pc.subtract(column.offsets, column.offsets[0])
    return pa.ListArray.from_arrays(offsets, values, type=column.type)


def _task_stats_column(column, episode_tasks: list[list[str]], merged_tasks: list[str], stat: str):
    """Per-episode stats of ``task_index`` recomputed from each episode's tasks under the merged numbering."""
    import pyarrow as pa

    rows = []
    for original, names in zip(column.to_pylist(), episode_tasks, strict=True):
        ids = np.array([merged_tasks.index(n) for n in names], dtype=np.float64)
        if stat == "min":
            value = ids.min()
        elif stat == "max":
            value = ids.max()
        elif stat == "std":
            value = ids.std()
        elif stat in _TASK_QUANTILES:
            value = np.quantile(ids, _TASK_QUANTILES[stat])
        else:
            value = ids.mean()
        rows.append([float(value)] * len(original) if isinstance(original, list) else float(value))
    return pa.array(rows, type=column.type)


def merged_episodes_rows(shard: ShardFiles, merged_tasks: list[str]):
    """A shard's ``meta/episodes`` rows as they read in the merged dataset (``meta/episodes/*`` file
    numbers excepted: :func:`write_episodes` sets them)."""
    import pyarrow as pa

    table = shard.episodes
    columns = {
        "episode_index": _shift_list_column(table.column("episode_index"), shard.episode_offset),
        "dataset_from_index": _shift_list_column(table.column("dataset_from_index"), shard.frame_offset),
        "dataset_to_index": _shift_list_column(table.column("dataset_to_index"), shard.frame_offset),
    }
    prefixes = {"data": shard.data_files, **{f"videos/{k}": v for k, v in shard.video_files.items()}}
    for prefix, numbers in prefixes.items():
        pairs = zip(
            table.column(f"{prefix}/chunk_index").to_pylist(),
            table.column(f"{prefix}/file_index").to_pylist(),
            strict=True,
        )
        placed = [numbers[pair] for pair in pairs]
        columns[f"{prefix}/chunk_index"] = [c for c, _ in placed]
        columns[f"{prefix}/file_index"] = [f for _, f in placed]
    remapped_tasks = not all(k == v for k, v in shard.task_map.items())
    for name in table.column_names:
        if not name.startswith("stats/"):
            continue
        _, feature, stat = name.split("/")
        if feature in ("index", "episode_index") and _is_shifted_stat(stat):
            offset = shard.frame_offset if feature == "index" else shard.episode_offset
            columns[name] = _shift_list_column(table.column(name), offset)
        elif feature == "task_index" and remapped_tasks and stat != "count":
            columns[name] = _task_stats_column(
                table.column(name), table.column("tasks").to_pylist(), merged_tasks, stat
            )
    for name, values in columns.items():
        i = table.schema.get_field_index(name)
        field_ = table.schema.field(name)
        array = values if isinstance(values, pa.Array | pa.ChunkedArray) else pa.array(values, field_.type)
        table = table.set_column(i, field_, array)
    return table


def write_episodes(tables: list, staging: Path, chunks_size: int, file_size_in_mb: float) -> None:
    """The merged ``meta/episodes`` in files of about ``file_size_in_mb``, ``chunks_size`` files a chunk."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    episodes = pa.concat_tables(tables, promote_options="none").combine_chunks()
    per_row = max(1, episodes.nbytes // max(1, episodes.num_rows))
    rows_per_file = max(1, int(file_size_in_mb * 1024 * 1024) // per_row)
    numbers = _numbering(chunks_size)
    for start in range(0, episodes.num_rows, rows_per_file):
        part = episodes.slice(start, rows_per_file)
        chunk, file = next(numbers)
        for name, value in (("meta/episodes/chunk_index", chunk), ("meta/episodes/file_index", file)):
            part = _replaced(part, name, [value] * part.num_rows)
        path = staging / _EPISODES_FILE.format(chunk_index=chunk, file_index=file)
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(part, path)


def merge_shard_files(
    shards: list[ShardFiles],
    staging: Path,
    workers: int = 1,
    chunks_size: int | None = None,
    episodes_file_size_in_mb: float | None = None,
) -> dict[str, int]:
    """Merge ``shards`` (in dataset order) into the LeRobot v3 dataset files under ``staging``: data,
    videos, ``meta/episodes``, ``meta/info.json`` and ``meta/tasks.parquet`` (see the module docstring).
    Returns :func:`place_files`'s counts of data files placed ahead, linked and rewritten.

    ``chunks_size`` and ``episodes_file_size_in_mb`` default to the first shard's settings (files per chunk
    folder; LeRobot's data file size for the episodes files).
    """
    import dataclasses

    import pandas as pd
    from lerobot.datasets.io_utils import write_info, write_tasks

    staging = Path(staging)
    tasks = plan_merge(shards, chunks_size)
    first = shards[0].info
    chunks_size = chunks_size or first.chunks_size
    counts = place_files(shards, staging, workers)
    write_episodes(
        [merged_episodes_rows(s, tasks) for s in shards],
        staging,
        chunks_size,
        episodes_file_size_in_mb or first.data_files_size_in_mb,
    )
    total_episodes = sum(s.info.total_episodes for s in shards)
    info = dataclasses.replace(
        first,
        total_episodes=total_episodes,
        total_frames=sum(s.info.total_frames for s in shards),
        total_tasks=len(tasks),
        chunks_size=chunks_size,
        splits={"train": f"0:{total_episodes}"},
    )
    write_info(info, staging)
    write_tasks(pd.DataFrame({"task_index": range(len(tasks))}, index=pd.Index(tasks, name="task")), staging)
    return counts
