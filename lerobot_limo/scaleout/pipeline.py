"""``limo-convert --executor.type=local|slurm``: a conversion spread over datatrove tasks, then one merge.

Stages (each a datatrove executor; on slurm each a job array depending on the one before):

1. convert: every mission, or with ``--executor.shard_s`` every time window of a mission
   (:mod:`lerobot_limo.scaleout.windows`), into its own LiMo shard (``ConvertMissions``), teleop slot and
   elevation maps;
2. label (only with ``--geometric.goals_per_frame`` > 0): K MPPI goals per frame into each shard
   (``LabelMissions``; on a GPU partition with ``--device=cuda``), frame ids offset so that labels equal a
   one-process conversion's;
3. place: every finished shard's data rows written at their merged numbers (``PlaceShards``,
   :mod:`lerobot_limo.scaleout.place`), shards spread over the tasks;
4. aggregate: the placed data files and the shards' videos linked into LeRobot v3's file numbering and the
   metadata written (`lerobot_limo.scaleout.merge_files`; rows not placed are rewritten here), plus the
   merged LiMo metadata, beside the target and moved into place only when complete.

Resumable and idempotent: a shard whose completion marker names the current settings and which still
validates is never redone; rerunning the same command after an interruption runs only the tasks with
missing shards, and after completion runs nothing and leaves the dataset as it is.
"""

from __future__ import annotations

import json
import logging
from collections import Counter
from pathlib import Path

from converters.mission import MissionError
from converters.to_lerobot import MissionReport
from lerobot_limo.io_utils import LIMO_META_FILE, check_overwritable, write_json
from lerobot_limo.locking import lock_target
from lerobot_limo.pipeline.convert import select_missions
from lerobot_limo.scaleout.aggregate import Shard, aggregate_limo_shards
from lerobot_limo.scaleout.interrupts import command_signals
from lerobot_limo.scaleout.place import PLACE, place_for_rank, placed_rows, plan_placement, unplaced
from lerobot_limo.scaleout.shards import (
    CONVERT,
    LABEL,
    PlannedMission,
    ShardError,
    ShardLayout,
    _digest,
    convert_fingerprint,
    converted_missions,
    frame_offsets,
    label_fingerprint,
    validate_shard,
)
from lerobot_limo.scaleout.windows import (
    cells_per_window,
    combined_counts,
    merge_window_metadata,
    mission_span,
    plan_windows,
)

logger = logging.getLogger("limo-convert")


def check_shard_s(cfg) -> None:
    """``--executor.shard_s`` against the episode grid: at least one cell (max_episode_frames / fps)."""
    cell_s = cfg.writer.episode_cell_s
    shard_s = cfg.executor.shard_s
    if 0 < shard_s < cell_s:
        raise ValueError(
            f"--executor.shard_s={shard_s:g} is shorter than one episode cell, --writer.max_episode_frames / "
            f"--writer.fps = {cell_s:g} s; pass 0 (one shard per mission) or a multiple of {cell_s:g}"
        )
    if shard_s > 0 and abs(cells_per_window(shard_s, cell_s) * cell_s - shard_s) > 1e-9:
        logger.info(
            "--executor.shard_s=%g rounded to %g s (whole episode cells of %g s)",
            shard_s,
            cells_per_window(shard_s, cell_s) * cell_s,
            cell_s,
        )


def plan_missions(cfg) -> list[PlannedMission]:
    """The shards to convert, in dataset order: the missions of a one-process run with their splits, each
    cut into time windows with ``--executor.shard_s`` (spans from the recordings' indexes, no image read)."""
    check_shard_s(cfg)
    planned = []
    for name, split, opener in select_missions(cfg):
        span = None
        if cfg.executor.shard_s > 0:
            try:
                span = mission_span(opener, cfg.assembly.key_camera)
            except MissionError as err:  # the conversion of the mission reports it
                logger.warning("mission %s: no time span (%s); one shard", name, err)
        windows = plan_windows(cfg.executor.shard_s, cfg.writer.episode_cell_s, span, cfg.writer.fps)
        for k, w in enumerate(windows):
            planned.append(PlannedMission(name, split, k, len(windows), w.first_cell, w.end_cell, w.origin_s))
    if not planned:
        raise MissionError(f"no missions to convert under {cfg.source.path}")
    return planned


def _final_stage(cfg) -> str:
    return LABEL if cfg.geometric.goals_per_frame > 0 else CONVERT


def _stage_fingerprint(cfg, stage: str) -> str:
    return convert_fingerprint(cfg) if stage == CONVERT else label_fingerprint(cfg)


def missing_missions(cfg, layout: ShardLayout, stage: str, missions: list[PlannedMission]) -> list[str]:
    """Missions whose shard of ``stage`` is not finished (for labelling: with the current frame offset).

    Before the conversion stage has finished, labelling offsets are not known yet; every mission then
    counts as missing.
    """
    fingerprint = _stage_fingerprint(cfg, stage)
    if stage == CONVERT:
        return [
            m.key
            for m in missions
            if layout.finished(CONVERT, m.key, fingerprint, window=m.window_fields) is None
        ]
    offsets = frame_offsets(layout, missions, cfg)
    if len(offsets) < len(missions) and not cfg.skip_failed_missions:
        return [m.key for m in missions]
    return [
        m.key
        for m in missions
        if m.key in offsets
        and layout.finished(LABEL, m.key, fingerprint, offsets[m.key], m.window_fields) is None
    ]


def _ranks_with_work(missions: list[PlannedMission], missing: list[str], tasks: int) -> list[int]:
    missing = set(missing)
    return sorted({i % tasks for i, m in enumerate(missions) if m.key in missing})


def _stage_failures(layout: ShardLayout, stage: str, missions: list[PlannedMission], cfg) -> dict[str, dict]:
    """The failed shards of a stage, by mission (the first failed shard of each)."""
    fingerprint = _stage_fingerprint(cfg, stage)
    failures = {}
    for m in missions:
        if m.name in failures:
            continue
        if (
            stage == CONVERT
            and layout.finished(CONVERT, m.key, fingerprint, window=m.window_fields) is not None
        ):
            continue
        failure = layout.read_failure(stage, m.key)
        if failure is not None:
            failures[m.name] = failure
    return failures


def _format_failures(failures: dict[str, dict]) -> str:
    return "; ".join(f"mission {name} ({f['stage']}): {f['error']}" for name, f in failures.items())


def _mission_names(missions: list[PlannedMission]) -> list[str]:
    return list(dict.fromkeys(m.name for m in missions))


def _signature(cfg, layout: ShardLayout, missions: list[PlannedMission]) -> tuple[str, list[Shard], dict]:
    """The finished shards the target should hold, their identity, and the failed missions (a mission with
    any unfinished shard is failed as a whole)."""
    stage = _final_stage(cfg)
    fingerprint = _stage_fingerprint(cfg, stage)
    offsets = frame_offsets(layout, missions, cfg) if stage == LABEL else {}
    markers, failed = {}, {}
    for m in missions:
        marker = layout.finished(
            stage, m.key, fingerprint, offsets.get(m.key) if stage == LABEL else None, m.window_fields
        )
        if marker is None and m.name not in failed:
            failure = layout.read_failure(CONVERT, m.key) or layout.read_failure(LABEL, m.key)
            error = failure["error"] if failure else "shard not finished"
            failed[m.name] = {
                "split": m.split,
                "error": error,
                "counts": MissionReport(m.name, m.split, error=error).to_dict(),
            }
        markers[m.key] = marker
    shards, identity = [], []
    for m in missions:
        marker = markers[m.key]
        if m.name in failed or marker.get("empty"):
            continue
        shards.append(Shard(m.name, layout.shard(stage, m.key)))
        identity.append([m.key, m.split, marker["fingerprint"], marker["frames"], marker.get("frame_offset")])
    for name in _mission_names(missions):
        if name not in failed and not any(s.mission == name for s in shards):
            error = "no frames kept (every time window of the mission is empty)"
            split = next(m.split for m in missions if m.name == name)
            failed[name] = {
                "split": split,
                "error": error,
                "counts": MissionReport(name, split, error=error).to_dict(),
            }
    return _digest({"shards": identity, "repo_id": cfg.repo_id}), shards, failed


def _target_signature(target: Path) -> tuple[str | None, str | None]:
    try:
        scaleout = json.loads((target / LIMO_META_FILE).read_text()).get("scaleout", {})
    except (OSError, ValueError):
        return None, None
    return scaleout.get("signature"), scaleout.get("work_dir")


def _check_target(cfg, target: Path, layout: ShardLayout) -> None:
    """Refuse a target this command may not replace before any work starts."""
    if not target.exists():
        return
    _, work_dir = _target_signature(target)
    if work_dir is not None and Path(work_dir) == layout.work_dir.resolve():
        return  # our own merge of this work folder: brought up to date in place of itself
    if not cfg.overwrite:
        raise FileExistsError(
            f"{target} already exists; pass --overwrite=true to replace it, or pick another --root"
        )
    check_overwritable(target)


def _check_work_dir(cfg, layout: ShardLayout) -> None:
    if not layout.plan_file.is_file():
        return
    plan = json.loads(layout.plan_file.read_text())
    stale = [
        stage
        for stage, key, now in (
            (CONVERT, "convert_fingerprint", convert_fingerprint(cfg)),
            (LABEL, "label_fingerprint", label_fingerprint(cfg)),
        )
        if plan.get(key) != now and (stage == CONVERT or cfg.geometric.goals_per_frame > 0)
    ]
    if stale and not cfg.overwrite:
        raise ValueError(
            f"{layout.work_dir} holds shards made with other {'/'.join(stale)} settings; rerun with the same "
            "flags to resume, pass --overwrite=true to redo them, or choose another --executor.work_dir"
        )


def aggregate_finished_shards(cfg, layout: ShardLayout) -> Path:
    """Merge the finished shards into ``--root`` unless it already holds exactly them; returns the root.

    Missions without a finished shard are an error naming each mission and its error, unless
    ``--skip_failed_missions``: then they are left out and recorded in meta/limo.json.
    """
    target = cfg.output_root()
    missions = layout.read_plan()
    signature, shards, failed = _signature(cfg, layout, missions)
    if failed and not cfg.skip_failed_missions:
        raise MissionError(
            f"{len(failed)} of {len(_mission_names(missions))} mission(s) failed (finished shards are kept in {layout.work_dir}; "
            f"fix or drop them and rerun, or pass --skip_failed_missions=true): "
            + "; ".join(f"mission {n}: {f['error']}" for n, f in failed.items())
        )
    if not shards:
        raise MissionError("no mission was converted; nothing written: " + "; ".join(failed))
    if target.exists() and _target_signature(target)[0] == signature:
        problem = merged_output_problem(target, sum(_shard_frames(s) for s in shards))
        if problem is None:
            logger.info("%s already holds the %d finished shard(s); nothing to merge", target, len(shards))
            return target
        logger.warning(
            "note: %s does not match its merge record (%s); merging the shards again", target, problem
        )
    scaleout = {
        "executor": cfg.executor.type,
        "tasks": cfg.executor.tasks,
        "workers": cfg.executor.workers,
        "work_dir": str(layout.work_dir.resolve()),
        "signature": signature,
        "failed_missions": sorted(failed),
    }
    logger.info("merging %d shard(s) into %s", len(shards), target)
    with lock_target(target):  # re-entrant under limo-convert's own lock; taken afresh by a slurm job
        placed = [placed_rows(layout, s) for s in shards]
        aggregate_limo_shards(shards, target, cfg.repo_id, failed, scaleout, placed=placed)
        merge_window_metadata(target, [(s.mission, s.root) for s in shards], cfg.assembly.key_camera)
        record_merged_files(target)
    return target


def place_finished_shards(cfg, layout: ShardLayout, rank: int = 0, world_size: int = 1) -> dict[str, int]:
    """One place task: its share of the finished shards' data rows at their merged numbers."""
    _, shards, _ = _signature(cfg, layout, layout.read_plan())
    return place_for_rank(plan_placement(layout, shards), rank, world_size) if shards else {}


# ---- the merge's own record: a resume checks the merged output it did not just write

MERGED_FILES_KEY = "merged_files"  # in meta/limo.json's "scaleout": {relative path: size in bytes}


def _shard_frames(shard: Shard) -> int:
    return json.loads((Path(shard.root) / "meta" / "info.json").read_text())["total_frames"]


def _manifest(target: Path) -> dict[str, int]:
    """Every file of the merged dataset but meta/limo.json (which holds the manifest), with its size."""
    return {
        str(p.relative_to(target)): p.stat().st_size
        for p in sorted(target.rglob("*"))
        if p.is_file() and p.relative_to(target).as_posix() != LIMO_META_FILE
    }


def record_merged_files(target: Path) -> None:
    """Write the merged dataset's file list and sizes into its meta/limo.json (written after the merge is
    in place: an interruption in between leaves no record, and a resume then merges again)."""
    meta_file = target / LIMO_META_FILE
    meta = json.loads(meta_file.read_text())
    meta.setdefault("scaleout", {})[MERGED_FILES_KEY] = _manifest(target)
    write_json(meta_file, meta)


def merged_output_problem(target: Path, expected_frames: int) -> str | None:
    """Why the merged dataset at ``target`` is not what its merge wrote (None: it is): frame counts against
    the shards, the LiMo dataset checks of a shard, and every file against the recorded list and sizes."""
    try:
        summary = validate_shard(target)
    except ShardError as err:
        return str(err)
    if summary["frames"] != expected_frames:
        return f"{summary['frames']} frames, the shards hold {expected_frames}"
    try:
        recorded = json.loads((target / LIMO_META_FILE).read_text())["scaleout"][MERGED_FILES_KEY]
    except (OSError, ValueError, KeyError, TypeError):
        return "no record of the merged files"
    present = _manifest(target)
    missing = sorted(set(recorded) - set(present))
    if missing:
        return f"{len(missing)} file(s) missing, e.g. {missing[0]}"
    changed = sorted(k for k in recorded if present[k] != recorded[k])
    if changed:
        return f"{len(changed)} file(s) changed size, e.g. {changed[0]}"
    extra = sorted(set(present) - set(recorded))
    if extra:
        return f"{len(extra)} file(s) not written by the merge, e.g. {extra[0]}"
    return None


def mission_reports(cfg, layout: ShardLayout) -> list[MissionReport]:
    """Per-mission reports (frames read / kept / dropped, or the error) from the shards' markers (a
    windowed mission's windows combined)."""
    reports = []
    plan = layout.read_plan()
    converted = converted_missions(layout, plan, cfg)
    for name in _mission_names(plan):
        shards = [m for m in plan if m.name == name]
        split = shards[0].split
        markers = converted.get(name)
        failure = None
        for m in shards:
            failure = failure or (
                layout.read_failure(LABEL, m.key) if markers else layout.read_failure(CONVERT, m.key)
            )
        if markers:
            windows = [
                (mk.get("report") or {"mission": name, "split": split}, mk.get("window_record"))
                for mk in markers
            ]
            raw = combined_counts(windows, cfg.assembly.key_camera)
        else:
            raw = {"mission": name, "split": split}
        report = MissionReport(
            mission=name,
            split=split,
            frames_read=raw.get("frames_read", 0),
            frames_kept=raw.get("frames_kept", 0),
            episodes=raw.get("episodes", 0),
            dropped=Counter(raw.get("dropped", {})),
            notes=Counter(raw.get("notes", {})),
            error=raw.get("error") or (failure["error"] if failure else None),
        )
        reports.append(report)
    return reports


def _executor_kwargs(cfg, layout: ShardLayout, stage: str, tasks: int) -> dict:
    e = cfg.executor
    return {
        "tasks": tasks,
        "workers": min(e.workers, tasks) if e.workers > 0 else tasks if e.type == "local" else -1,
        "logging_dir": str(layout.logs(stage, e.logging_dir)),
        "skip_completed": True,
    }


def _forget_completions(layout: ShardLayout, cfg, stage: str, ranks: list[int]) -> None:
    """Datatrove skips a task it once completed; a task whose shards are missing must run again."""
    completions = layout.logs(stage, cfg.executor.logging_dir) / "completions"
    for rank in ranks:
        (completions / f"{rank:05d}").unlink(missing_ok=True)


def _step(stage: str, cfg, layout: ShardLayout):
    from lerobot_limo.scaleout.steps import AggregateShards, ConvertMissions, LabelMissions, PlaceShards

    steps = {CONVERT: ConvertMissions, LABEL: LabelMissions, PLACE: PlaceShards, "aggregate": AggregateShards}
    return steps[stage](cfg, layout.work_dir)


def _run_local_place(cfg, layout: ShardLayout, tasks: int) -> None:
    """The place stage, for the shards whose placed rows are missing or stale."""
    from datatrove.executor.local import LocalPipelineExecutor

    _, shards, _ = _signature(cfg, layout, layout.read_plan())
    todo = unplaced(plan_placement(layout, shards)) if shards else []
    if not todo:
        logger.info("%s: all %d shard(s) placed", PLACE, len(shards))
        return
    tasks = min(tasks, len(shards))
    ranks = sorted({i % tasks for i in todo})
    logger.info("%s: %d shard(s) to do in %d of %d task(s)", PLACE, len(todo), len(ranks), tasks)
    _forget_completions(layout, cfg, PLACE, ranks)
    LocalPipelineExecutor([_step(PLACE, cfg, layout)], **_executor_kwargs(cfg, layout, PLACE, tasks)).run()


# What every local worker needs before it can unpickle and run a stage: loaded once by the forkserver
# that datatrove's local executor forks its workers from (``multiprocess``), not once per worker and stage.
WORKER_PRELOAD = (
    "__main__",  # multiprocess's default
    "torch",
    "lerobot.datasets.lerobot_dataset",
    "lerobot_limo.pipeline.convert",
    "lerobot_limo.scaleout.steps",
    "lerobot_limo.scaleout.pipeline",
    "lerobot_limo.planning.labeller",
)


def preload_local_workers() -> None:
    """Make the local executor's forkserver import `WORKER_PRELOAD` (seconds of torch and LeRobot that each
    worker of each stage would import again). Takes effect when the forkserver starts (the first pool of
    the process); a module missing is skipped by the forkserver."""
    import multiprocess

    multiprocess.set_forkserver_preload(list(WORKER_PRELOAD))


def _run_local(cfg, layout: ShardLayout, missions: list[PlannedMission], tasks: int) -> None:
    from datatrove.executor.local import LocalPipelineExecutor

    preload_local_workers()
    for stage in (CONVERT, LABEL)[: 2 if cfg.geometric.goals_per_frame > 0 else 1]:
        missing = missing_missions(cfg, layout, stage, missions)
        ranks = _ranks_with_work(missions, missing, tasks)
        if ranks:
            logger.info("%s: %d shard(s) to do in %d of %d task(s)", stage, len(missing), len(ranks), tasks)
            _forget_completions(layout, cfg, stage, ranks)
            LocalPipelineExecutor(
                [_step(stage, cfg, layout)], **_executor_kwargs(cfg, layout, stage, tasks)
            ).run()
        else:
            logger.info("%s: all %d shard(s) finished", stage, len(missions))
        failures = _stage_failures(layout, stage, missions, cfg)
        if failures and not cfg.skip_failed_missions:
            raise MissionError(
                f"{len(failures)} of {len(_mission_names(missions))} mission(s) failed in the {stage} stage (finished shards are "
                f"kept in {layout.work_dir}; rerun to retry, or pass --skip_failed_missions=true): "
                + _format_failures(failures)
            )
    _run_local_place(cfg, layout, tasks)


def _submit_slurm(cfg, layout: ShardLayout, missions: list[PlannedMission], tasks: int) -> None:
    from datatrove.executor.slurm import SlurmPipelineExecutor

    e = cfg.executor
    common = {
        "time": e.time,
        "cpus_per_task": e.cpus_per_task,
        "mem_per_cpu_gb": e.mem_per_cpu_gb,
        "qos": e.qos,
        "venv_path": e.venv_path,
        "sbatch_args": dict(e.sbatch_args),
        "mail_type": "NONE",
    }
    stages = [CONVERT] + ([LABEL] if cfg.geometric.goals_per_frame > 0 else [])
    previous = None
    for stage in stages:
        ranks = _ranks_with_work(missions, missing_missions(cfg, layout, stage, missions), tasks)
        _forget_completions(layout, cfg, stage, ranks)
        previous = SlurmPipelineExecutor(
            [_step(stage, cfg, layout)],
            partition=(e.label_partition or e.partition) if stage == LABEL else e.partition,
            gpus_per_task=e.gpus_per_task if stage == LABEL else 0,
            job_name=f"{e.job_name}-{stage}",
            depends=previous,
            **_executor_kwargs(cfg, layout, stage, tasks),
            **common,
        )
    # Placing: which shards it finds finished is known only when the last stage has run; every task looks.
    _forget_completions(layout, cfg, PLACE, list(range(tasks)))
    previous = SlurmPipelineExecutor(
        [_step(PLACE, cfg, layout)],
        partition=e.partition,
        job_name=f"{e.job_name}-{PLACE}",
        depends=previous,
        **_executor_kwargs(cfg, layout, PLACE, tasks),
        **common,
    )
    _forget_completions(layout, cfg, "aggregate", [0])
    aggregate = SlurmPipelineExecutor(
        [_step("aggregate", cfg, layout)],
        partition=e.partition,
        job_name=f"{e.job_name}-aggregate",
        depends=previous,
        **_executor_kwargs(cfg, layout, "aggregate", 1),
        **common,
    )
    aggregate.run()
    logger.info(
        "submitted the slurm jobs (last: %s); %s appears when they finish; rerun this command to resume",
        aggregate.job_id,
        cfg.output_root(),
    )


def convert_scaled(cfg) -> tuple[Path, list[MissionReport]]:
    """Run (local) or submit (slurm) a scaled-out conversion; returns the dataset folder and the reports."""
    if cfg.geometric.goals_per_frame > 0 and not cfg.writer.with_elevation:
        raise ValueError(
            "--executor with --geometric.goals_per_frame > 0 labels the converted shards from their stored maps; "
            "it needs --writer.with_elevation=true"
        )
    target = cfg.output_root()
    layout = ShardLayout(cfg.executor.work_dir_for(target))
    missions = plan_missions(cfg)
    # One run per target and per work folder, for the whole run (local) or the submission (slurm; the
    # aggregation job takes the target's lock again when it merges).
    with lock_target(target), lock_target(layout.work_dir):
        return _convert_scaled_locked(cfg, target, layout, missions)


def _convert_scaled_locked(cfg, target: Path, layout: ShardLayout, missions: list[PlannedMission]):
    _check_target(cfg, target, layout)
    _check_work_dir(cfg, layout)
    layout.write_plan(missions, cfg)
    tasks = len(missions) if cfg.executor.tasks == -1 else min(cfg.executor.tasks, len(missions))
    if cfg.executor.type == "local":
        with command_signals(layout.work_dir):  # a signal ends the whole run, workers included
            _run_local(cfg, layout, missions, tasks)
            aggregate_finished_shards(cfg, layout)
    else:
        done = not any(
            missing_missions(cfg, layout, stage, missions) for stage in (CONVERT, _final_stage(cfg))
        )
        signature, shards, _ = _signature(cfg, layout, missions)
        complete = done and target.exists() and _target_signature(target)[0] == signature
        if complete and merged_output_problem(target, sum(_shard_frames(s) for s in shards)) is None:
            logger.info("%s is complete; nothing to submit", target)
        else:
            _submit_slurm(cfg, layout, missions, tasks)
    return target, mission_reports(cfg, layout)
