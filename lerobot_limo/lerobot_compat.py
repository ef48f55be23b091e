"""Every use of LeRobot's internals, in one place, checked against the installed LeRobot.

The plugin is written against LeRobot ``LEROBOT_REQUIREMENT`` (the range in pyproject.toml). Where LeRobot
has a public function or an extension point, the plugin calls it; this module holds the few places where
it has none, states what each replaces and why, and :func:`lerobot_problems` checks that the installed
LeRobot still has what they rely on (``tests/test_lerobot_compat.py`` fails naming the function when it
does not; :func:`require_compatible_lerobot` raises the same message at run time).

What the plugin replaces, and why:

- ``DatasetWriter.save_episode``'s call of ``compute_episode_stats`` (lerobot.datasets.dataset_writer):
  LiMo's stats skip unknown elevation cells and empty goal slots (LeRobot's are NaN for any map with an
  unknown cell, and average in the zeros of empty slots; docs/DESIGN.md section 7). LeRobot has no stats
  hook; letting it compute its stats and replacing them afterwards would run its running-histogram
  quantiles over every map cell of every episode only to discard them.
- ``DatasetWriter._save_episode_data``'s ``embed_images`` and ``datasets.Dataset``: the per-row
  ``embed_images`` pass changes nothing when no feature is an image (LiMo stores images as video), and the
  episode's short-lived table is given a random fingerprint instead of a hash of all of its data (it only
  lives until its rows are written). No hook either.
- ``aggregate_datasets``'s data step ``aggregate_data`` (lerobot.datasets.aggregate): it round-trips every
  data file through pandas, which fails for multi-dimensional features once ``datasets`` is imported
  (pyarrow ``ArrowTypeError: Did not pass numpy.dtype object`` for ``observation.goal``, (G, 3)). The
  plugin's step does the same in Arrow (converters are not involved; see lerobot_limo/scaleout/aggregate.py).
  LeRobot's aggregation is the scale-out's reference merge; its default merge
  (lerobot_limo/scaleout/merge_files.py) places the shards' files itself, because LeRobot's concatenates
  every video. It reads and writes the v3 layout through LeRobot's own ``load_info``/``write_info``,
  ``load_tasks``/``write_tasks``, ``load_stats``, ``DatasetInfo`` (its fields and path templates),
  and ``update_chunk_file_indices`` (files per chunk folder).

Each is done by :func:`with_module_steps`: LeRobot's own function (the same code object, so a LeRobot fix
to it is picked up), with the named module-level steps it calls resolved to the plugin's, for that copy
only. Nothing process-wide changes: any other dataset written or merged in the process, in any thread, goes
through LeRobot's own code. The encoder is not replaced this way: it comes through LeRobot's extension
point ``LeRobotDataset._build_streaming_encoder``. ``LeRobotDataset.create`` and ``resume`` build the
``DatasetWriter`` by name (no factory to override), so :func:`use_writer_class` gives the writer they
built a subclass that adds no state.
"""

from __future__ import annotations

import dataclasses
import functools
import importlib
import inspect
import types
from collections.abc import Callable
from dataclasses import dataclass

#: The LeRobot versions this module was checked against; the same range as pyproject.toml's dependency.
LEROBOT_REQUIREMENT = ">=0.6.1,<0.7"


def with_module_steps(function: Callable, **steps) -> Callable:
    """LeRobot's ``function`` itself (same code object), with the module-level ``steps`` it calls
    resolved to other objects, for this copy only.

    Raises ImportError naming the function if it no longer refers to one of the steps (a LeRobot upgrade
    that stops calling a step would otherwise make the replacement silently do nothing).
    """
    code = function.__code__
    unused = sorted(set(steps) - set(code.co_names))
    if unused:
        raise ImportError(
            f"lerobot's {function.__module__}.{function.__qualname__} no longer refers to {unused}: "
            f"lerobot_limo/lerobot_compat.py was written against lerobot {LEROBOT_REQUIREMENT} and needs "
            "updating for this version"
        )
    scope = {**function.__globals__, **steps}
    copy = types.FunctionType(code, scope, function.__name__, function.__defaults__, function.__closure__)
    copy.__kwdefaults__ = function.__kwdefaults__
    return functools.update_wrapper(copy, function)


def use_writer_class(dataset, writer_class: type) -> None:
    """Give the ``DatasetWriter`` that ``LeRobotDataset.create``/``resume`` built the subclass
    ``writer_class``, which must add no state (it only runs other steps, see :func:`with_module_steps`)."""
    from lerobot.datasets.dataset_writer import DatasetWriter

    if type(dataset.writer) is not DatasetWriter:
        raise TypeError(f"expected LeRobot's DatasetWriter, got {type(dataset.writer).__name__}")
    if not issubclass(writer_class, DatasetWriter) or "__init__" in vars(writer_class):
        raise TypeError(f"{writer_class.__name__} must subclass DatasetWriter without state of its own")
    dataset.writer.__class__ = writer_class


# ---------------------------------------------------------------- what the plugin relies on


@dataclass(frozen=True)
class Reliance:
    """One thing the plugin relies on in LeRobot: ``target`` ("module:qualname") and what must hold."""

    target: str
    #: module-level names the function must still call (the steps :func:`with_module_steps` replaces)
    calls: tuple[str, ...] = ()
    #: the function's parameter names, in order, when the plugin passes them or provides a drop-in
    parameters: tuple[str, ...] | None = None
    #: attributes (methods) the object must have
    attributes: tuple[str, ...] = ()
    #: dataclass fields the object (a dataclass) must have
    fields: tuple[str, ...] = ()
    why: str = ""


_MERGE = "lerobot_limo/scaleout/merge_files.py reads and writes the v3 layout with it"

RELIANCES = (
    Reliance(
        "lerobot.datasets.dataset_writer:DatasetWriter.save_episode",
        calls=("compute_episode_stats",),
        parameters=("self", "episode_data", "parallel_encoding"),
        why="converters/lerobot_writing.py binds compute_episode_stats to LiMo's stats",
    ),
    Reliance(
        "lerobot.datasets.dataset_writer:DatasetWriter._save_episode_data",
        calls=("embed_images", "datasets"),
        parameters=("self", "episode_buffer"),
        why="converters/lerobot_writing.py skips embed_images without image features, unhashed table",
    ),
    Reliance(
        "lerobot.datasets.compute_stats:compute_episode_stats",
        parameters=("episode_data", "features", "quantile_list"),
        why="converters/episode_stats.py's limo_episode_stats is its drop-in",
    ),
    Reliance(
        "lerobot.datasets.io_utils:embed_images",
        parameters=("dataset",),
        why="converters/lerobot_writing.py's _embed_images_if_any is its drop-in",
    ),
    Reliance(
        "lerobot.datasets.lerobot_dataset:LeRobotDataset._build_streaming_encoder",
        parameters=("fps", "rgb_encoder", "depth_encoder", "encoder_queue_maxsize", "encoder_threads"),
        why="LeRobot's encoder hook; converters/video_encoding.py's BlockingVideoEncoder is built there",
    ),
    Reliance(
        "lerobot.datasets.video_utils:StreamingVideoEncoder",
        attributes=("start_episode", "feed_frame", "finish_episode", "cancel_episode", "close"),
        why="the methods LeRobot calls on its encoder; BlockingVideoEncoder provides the same",
    ),
    Reliance(
        "lerobot.datasets.lerobot_dataset:LeRobotDataset.create",
        calls=("DatasetWriter",),
        why="use_writer_class: create builds the writer by name",
    ),
    Reliance(
        "lerobot.datasets.lerobot_dataset:LeRobotDataset.resume",
        calls=("DatasetWriter",),
        why="use_writer_class: resume builds the writer by name",
    ),
    Reliance(
        "lerobot.datasets.aggregate:aggregate_datasets",
        calls=("aggregate_data",),
        parameters=(
            "repo_ids",
            "aggr_repo_id",
            "roots",
            "aggr_root",
            "data_files_size_in_mb",
            "video_files_size_in_mb",
            "chunk_size",
            "concatenate_videos",
            "concatenate_data",
        ),
        why="lerobot_limo/scaleout/aggregate.py runs it with its Arrow data step",
    ),
    Reliance(
        "lerobot.datasets.aggregate:aggregate_data",
        parameters=(
            "src_meta",
            "dst_meta",
            "data_idx",
            "data_files_size_in_mb",
            "chunk_size",
            "concatenate_data",
        ),
        why="lerobot_limo/scaleout/aggregate.py's aggregate_data_arrow is its drop-in",
    ),
    *(
        Reliance(f"lerobot.datasets.io_utils:{name}", parameters=parameters, why=_MERGE)
        for name, parameters in (
            ("load_info", ("local_dir",)),
            ("write_info", ("info", "local_dir")),
            ("load_tasks", ("local_dir",)),
            ("write_tasks", ("tasks", "local_dir")),
            ("load_stats", ("local_dir",)),
            ("write_stats", ("stats", "local_dir")),
        )
    ),
    Reliance(
        "lerobot.datasets.io_utils:write_table_one_row_group_per_episode",
        parameters=("table", "path"),
        why="lerobot_limo/scaleout/aggregate.py's aggregate_data_arrow writes with it",
    ),
    Reliance(
        "lerobot.datasets.utils:update_chunk_file_indices",
        parameters=("chunk_idx", "file_idx", "chunks_size"),
        why=_MERGE,
    ),
    Reliance(
        "lerobot.datasets.utils:DatasetInfo",
        attributes=("from_dict", "to_dict"),
        fields=(
            "codebase_version",
            "fps",
            "features",
            "robot_type",
            "total_episodes",
            "total_frames",
            "total_tasks",
            "chunks_size",
            "data_files_size_in_mb",
            "data_path",
            "video_path",
            "splits",
        ),
        why=_MERGE,
    ),
)


def _resolve(target: str):
    module_name, qualname = target.split(":")
    obj = importlib.import_module(module_name)
    for part in qualname.split("."):
        obj = getattr(obj, part)
    return obj


def _version_problem() -> str | None:
    from importlib.metadata import PackageNotFoundError, version

    from packaging.specifiers import SpecifierSet

    try:
        installed = version("lerobot")
    except PackageNotFoundError:
        return "lerobot is not installed"
    if installed not in SpecifierSet(LEROBOT_REQUIREMENT):
        return (
            f"lerobot {installed} is installed; lerobot_limo/lerobot_compat.py supports {LEROBOT_REQUIREMENT}"
        )
    return None


def lerobot_problems() -> list[str]:
    """What the installed LeRobot no longer has of :data:`RELIANCES` (and its version), one line each,
    naming the function; empty when everything matches."""
    problems = []
    version_problem = _version_problem()
    if version_problem:
        problems.append(version_problem)
    for reliance in RELIANCES:
        where = f"lerobot's {reliance.target.replace(':', '.')} ({reliance.why})"
        try:
            obj = _resolve(reliance.target)
        except (ImportError, AttributeError) as err:
            problems.append(f"{where} is gone: {err}")
            continue
        if reliance.calls:
            names = set(getattr(getattr(obj, "__code__", None), "co_names", ()))
            missing = [name for name in reliance.calls if name not in names]
            if missing:
                problems.append(f"{where} no longer calls {missing}")
        if reliance.parameters is not None:
            found = tuple(inspect.signature(obj).parameters)
            if found != reliance.parameters:
                problems.append(f"{where} takes {list(found)}, expected {list(reliance.parameters)}")
        missing = [name for name in reliance.attributes if not hasattr(obj, name)]
        if missing:
            problems.append(f"{where} has no {missing}")
        if reliance.fields:
            found = {f.name for f in dataclasses.fields(obj)} if dataclasses.is_dataclass(obj) else set()
            missing = [name for name in reliance.fields if name not in found]
            if missing:
                problems.append(f"{where} has no field(s) {missing}")
    return problems


def require_compatible_lerobot() -> None:
    """Raise ImportError listing :func:`lerobot_problems` if there are any."""
    problems = lerobot_problems()
    if problems:
        raise ImportError("the installed LeRobot does not match lerobot-limo:\n  " + "\n  ".join(problems))
