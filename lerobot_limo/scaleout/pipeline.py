"""``limo-convert --executor.type=local|slurm``: a conversion spread over datatrove tasks, then one merge.

Stages (each a datatrove executor; on slurm each a job array depending on the one before):

1. convert: every mission into its own LiMo shard (``ConvertMissions``), teleop slot and elevation maps;
2. label (only with ``--geometric.goals_per_frame`` > 0): K MPPI goals per frame into each shard
   (``LabelMissions``; on a GPU partition with ``--device=cuda``), frame ids offset so that labels equal a
   one-process conversion's;
3. aggregate: LeRobot's ``aggregate_datasets`` into ``--root`` plus the merged LiMo metadata, written beside
   the target and moved into place only when complete.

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
from lerobot_limo.scaleout.shards import (
    CONVERT,
    LABEL,
    PlannedMission,
    ShardError,
    ShardLayout,
    _digest,
    convert_fingerprint,
    frame_offsets,
    label_fingerprint,
    validate_shard,
)

logger = logging.getLogger("limo-convert")


def plan_missions(cfg) -> list[PlannedMission]:
    """The missions to convert, in dataset order, with their splits (the same selection as one process)."""
    planned = [PlannedMission(name, split) for name, split, _ in select_missions(cfg)]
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
        return [m.name for m in missions if layout.finished(CONVERT, m.name, fingerprint) is None]
    offsets = frame_offsets(layout, missions, cfg)
    if len(offsets) < len(missions) and not cfg.skip_failed_missions:
        return [m.name for m in missions]
    return [
        m.name
        for m in missions
        if m.name in offsets and layout.finished(LABEL, m.name, fingerprint, offsets[m.name]) is None
    ]


def _ranks_with_work(missions: list[PlannedMission], missing: list[str], tasks: int) -> list[int]:
    missing = set(missing)
    return sorted({i % tasks for i, m in enumerate(missions) if m.name in missing})


def _stage_failures(layout: ShardLayout, stage: str, missions: list[PlannedMission], cfg) -> dict[str, dict]:
    fingerprint = _stage_fingerprint(cfg, stage)
    failures = {}
    for m in missions:
        if stage == CONVERT and layout.finished(CONVERT, m.name, fingerprint) is not None:
            continue
        failure = layout.read_failure(stage, m.name)
        if failure is not None:
            failures[m.name] = failure
    return failures


def _format_failures(failures: dict[str, dict]) -> str:
    return "; ".join(f"mission {name} ({f['stage']}): {f['error']}" for name, f in failures.items())


def _signature(cfg, layout: ShardLayout, missions: list[PlannedMission]) -> tuple[str, list[Shard], dict]:
    """The finished shards the target should hold, their identity, and the failed missions."""
    stage = _final_stage(cfg)
    fingerprint = _stage_fingerprint(cfg, stage)
    offsets = frame_offsets(layout, missions, cfg) if stage == LABEL else {}
    shards, failed, identity = [], {}, []
    for m in missions:
        marker = layout.finished(stage, m.name, fingerprint, offsets.get(m.name) if stage == LABEL else None)
        if marker is None:
            failure = layout.read_failure(CONVERT, m.name) or layout.read_failure(LABEL, m.name)
            error = failure["error"] if failure else "shard not finished"
            failed[m.name] = {
                "split": m.split,
                "error": error,
                "counts": MissionReport(m.name, m.split, error=error).to_dict(),
            }
            continue
        shards.append(Shard(m.name, layout.shard(stage, m.name)))
        identity.append(
            [m.name, m.split, marker["fingerprint"], marker["frames"], marker.get("frame_offset")]
        )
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
            f"{len(failed)} of {len(missions)} mission(s) failed (finished shards are kept in {layout.work_dir}; "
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
        aggregate_limo_shards(shards, target, cfg.repo_id, failed, scaleout)
        record_merged_files(target)
    return target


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
    """Per-mission reports (frames read / kept / dropped, or the error) from the shards' markers."""
    reports = []
    fingerprint = convert_fingerprint(cfg)
    for m in layout.read_plan():
        marker = layout.finished(CONVERT, m.name, fingerprint)
        failure = layout.read_failure(LABEL, m.name) if marker else layout.read_failure(CONVERT, m.name)
        raw = (marker or {}).get("report") or {"mission": m.name, "split": m.split}
        report = MissionReport(
            mission=m.name,
            split=m.split,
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
    from lerobot_limo.scaleout.steps import AggregateShards, ConvertMissions, LabelMissions

    return {CONVERT: ConvertMissions, LABEL: LabelMissions, "aggregate": AggregateShards}[stage](
        cfg, layout.work_dir
    )


def _run_local(cfg, layout: ShardLayout, missions: list[PlannedMission], tasks: int) -> None:
    from datatrove.executor.local import LocalPipelineExecutor

    for stage in (CONVERT, LABEL)[: 2 if cfg.geometric.goals_per_frame > 0 else 1]:
        missing = missing_missions(cfg, layout, stage, missions)
        ranks = _ranks_with_work(missions, missing, tasks)
        if ranks:
            logger.info("%s: %d mission(s) to do in %d of %d task(s)", stage, len(missing), len(ranks), tasks)
            _forget_completions(layout, cfg, stage, ranks)
            LocalPipelineExecutor(
                [_step(stage, cfg, layout)], **_executor_kwargs(cfg, layout, stage, tasks)
            ).run()
        else:
            logger.info("%s: all %d shard(s) finished", stage, len(missions))
        failures = _stage_failures(layout, stage, missions, cfg)
        if failures and not cfg.skip_failed_missions:
            raise MissionError(
                f"{len(failures)} of {len(missions)} mission(s) failed in the {stage} stage (finished shards are "
                f"kept in {layout.work_dir}; rerun to retry, or pass --skip_failed_missions=true): "
                + _format_failures(failures)
            )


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
