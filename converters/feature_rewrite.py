"""A copy of a LeRobot dataset in which existing features take new values (limo-label's rewrite).

:func:`replace_feature_values` writes what limo-label needs and ``lerobot.datasets.dataset_tools`` cannot
do: new values (possibly of a new shape) for features that exist, with the same stats as the writer's
(:func:`converters.episode_stats.limo_episode_stats`).
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import datasets
import numpy as np

from converters.episode_stats import SLOTTED_STATS_KEYS, limo_episode_stats
from lerobot_limo import dataset_schema as schema


class DatasetFormatError(ValueError):
    """A dataset file does not hold what its ``meta/info.json`` declares (the message says what and where)."""


#: the files of a LeRobot v3 dataset that `replace_feature_values` writes anew; the rest is copied
REWRITTEN_META_FILES = ("meta/info.json", "meta/stats.json")


def feature_column(table, key: str, shape: tuple[int, ...], where: Path) -> np.ndarray:
    """A fixed-shape column of a LeRobot data parquet table as numpy ``(N, *shape)`` (nested lists flattened)."""
    import pyarrow as pa

    column = table.column(key).combine_chunks()
    if isinstance(column, pa.ExtensionArray):
        column = column.storage
    if column.null_count:
        raise DatasetFormatError(f"{where}: column {key} has {column.null_count} null rows")
    values = column
    while (
        pa.types.is_list(values.type)
        or pa.types.is_fixed_size_list(values.type)
        or pa.types.is_large_list(values.type)
    ):
        values = values.flatten()
    flat = values.to_numpy(zero_copy_only=False)
    n = len(table)
    if flat.size != n * int(np.prod(shape)):
        raise DatasetFormatError(
            f"{where}: column {key} holds {flat.size} values for {n} rows; expected shape {list(shape)} per row"
        )
    return flat.reshape(n, *shape)


def _link_or_copy(src: Path, dst: Path, link: bool) -> None:
    dst.parent.mkdir(parents=True, exist_ok=True)
    if link:
        try:
            os.link(src, dst)
            return
        except OSError:  # another filesystem, or links not supported: copy instead
            pass
    shutil.copy2(src, dst)


def _with_columns(table, columns: dict, schema_metadata: dict[bytes, bytes]):
    """``table`` with the named columns replaced in place (same order) and its schema metadata updated."""
    import pyarrow as pa

    fields = [
        pa.field(name, columns[name].type) if name in columns else table.schema.field(name)
        for name in table.column_names
    ]
    arrays = [columns.get(name, table.column(name)) for name in table.column_names]
    metadata = {**(table.schema.metadata or {}), **schema_metadata}
    return pa.Table.from_arrays(arrays, schema=pa.schema(fields, metadata=metadata))


def replace_feature_values(
    source_root: str | Path,
    target_root: str | Path,
    features: dict[str, dict],
    new_values,
    link_videos: bool = True,
) -> dict[str, dict]:
    """Write a copy of the LeRobot (v3) dataset at ``source_root`` into the new folder ``target_root`` in
    which existing features take new values, possibly of a new shape. Returns the new dataset stats.

    ``features`` maps each replaced feature to its new description (dtype, shape, names); ``new_values(table,
    path)`` is called once per data file, in order, with its pyarrow table and returns ``{feature: (N,
    *shape) array}`` for its N rows. Everything else is kept byte for byte (videos hard-linked when
    ``link_videos``, copied across filesystems). Rewritten: the data files (replaced columns typed as
    LeRobot types them, one row group per episode as LeRobot writes them), the replaced features' stats in
    ``meta/episodes`` (:func:`limo_episode_stats`, so LeRobot's ``compute_episode_stats`` wherever LiMo
    adds nothing) and in ``meta/stats.json`` (LeRobot's ``aggregate_stats`` over the episodes), and the
    feature shapes in ``meta/info.json``.

    Why not ``lerobot.datasets.dataset_tools`` (0.6.1): ``modify_features`` refuses to add a feature that
    exists, and removing then adding copies the dataset twice and leaves the new features without stats
    (it keeps the old stats of the features it already knew, per episode and in stats.json);
    ``recompute_stats`` rewrites stats.json only, with LeRobot's pooled stats (empty goal slots counted as
    zeros, NaN for any map with an unknown cell). None of them can "replace the values of existing
    features"; this writer does only that, with LeRobot's own io and stats helpers.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq
    from lerobot.datasets.compute_stats import aggregate_stats
    from lerobot.datasets.feature_utils import get_hf_features_from_features
    from lerobot.datasets.io_utils import (
        load_info,
        load_stats,
        write_info,
        write_stats,
        write_table_one_row_group_per_episode,
    )

    source_root, target_root = Path(source_root), Path(target_root)
    info = load_info(source_root)
    unknown = sorted(set(features) - set(info.features))
    if unknown:
        raise DatasetFormatError(f"{source_root} has no feature(s) {unknown} to replace")
    info.features = {
        key: ({**ft, **features[key], "shape": tuple(features[key]["shape"])} if key in features else ft)
        for key, ft in info.features.items()
    }
    all_features = {key: {**ft, "shape": tuple(ft["shape"])} for key, ft in info.features.items()}
    hf_features = get_hf_features_from_features(
        {key: ft for key, ft in all_features.items() if ft["dtype"] != "video"}
    )
    replaced_hf = datasets.Features({key: hf_features[key] for key in features})
    schema_metadata = hf_features.arrow_schema.metadata  # LeRobot's "huggingface" features entry
    data_files = sorted((source_root / "data").glob("*/*.parquet"))
    episode_files = sorted((source_root / "meta" / "episodes").glob("*/*.parquet"))
    if not data_files or not episode_files:
        raise DatasetFormatError(f"{source_root} holds no data or no meta/episodes parquet files")

    rewritten = {source_root / p for p in REWRITTEN_META_FILES} | set(data_files) | set(episode_files)
    for src in sorted(p for p in source_root.rglob("*") if p.is_file()):
        if src not in rewritten:
            rel = src.relative_to(source_root)
            _link_or_copy(src, target_root / rel, link=link_videos and rel.parts[0] == "videos")

    episode_stats: dict[int, dict] = {}
    for data_file in data_files:
        table = pq.read_table(data_file)
        values = new_values(table, data_file)
        if set(values) != set(features):
            raise ValueError(f"new_values returned {sorted(values)}; expected {sorted(features)}")
        for key, value in values.items():
            expected = (len(table), *all_features[key]["shape"])
            if tuple(np.shape(value)) != expected:
                raise ValueError(
                    f"new_values for {data_file}: {key} has shape {np.shape(value)}, expected {expected}"
                )
        columns = datasets.Dataset.from_dict(
            {key: values[key] for key in features}, features=replaced_hf
        ).with_format("arrow")[:]
        out_file = target_root / data_file.relative_to(source_root)
        out_file.parent.mkdir(parents=True, exist_ok=True)
        write_table_one_row_group_per_episode(
            _with_columns(table, {key: columns.column(key) for key in features}, schema_metadata), out_file
        )
        stats_input = dict(values)
        if set(SLOTTED_STATS_KEYS) & set(features) and schema.GOAL_SOURCE_KEY not in stats_input:
            source_shape = all_features[schema.GOAL_SOURCE_KEY]["shape"]
            stats_input[schema.GOAL_SOURCE_KEY] = feature_column(
                table, schema.GOAL_SOURCE_KEY, source_shape, data_file
            )
        episode_index = table.column("episode_index").to_numpy()
        for ep in np.unique(episode_index).tolist():
            if ep in episode_stats:
                raise DatasetFormatError(f"{data_file}: episode {ep} also appears in an earlier data file")
            rows = episode_index == ep
            stats = limo_episode_stats({k: v[rows] for k, v in stats_input.items()}, all_features)
            episode_stats[ep] = {key: stats[key] for key in features}

    for episode_file in episode_files:
        table = pq.read_table(episode_file)
        eps = table.column("episode_index").to_pylist()
        absent = [e for e in eps if e not in episode_stats]
        if absent:
            raise DatasetFormatError(
                f"{episode_file}: episode(s) {absent[:5]} have no rows in {source_root}/data"
            )
        columns = {}
        for key in features:
            for stat in episode_stats[eps[0]][key]:
                name = f"stats/{key}/{stat}"
                if name in table.column_names:
                    rows = [np.asarray(episode_stats[e][key][stat]).tolist() for e in eps]
                    columns[name] = pa.array(rows, type=table.schema.field(name).type)
        out_file = target_root / episode_file.relative_to(source_root)
        out_file.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(_with_columns(table, columns, {}), out_file)

    stats = load_stats(source_root) or {}
    stats.update(aggregate_stats([episode_stats[e] for e in sorted(episode_stats)]))
    write_stats(stats, target_root)
    write_info(info, target_root)
    return stats
