"""``limo-convert --executor.*``: how a conversion is spread over processes or a cluster.

Kept free of heavy imports (datatrove is imported only when a scaled-out conversion runs), so the CLI's
config can nest it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

EXECUTOR_TYPES = ("none", "local", "slurm")


@dataclass
class ExecutorConfig:
    """Scale-out of ``limo-convert`` with datatrove executors (README "Scale-out").

    With ``type`` local or slurm every mission (or, with ``shard_s``, every time window of a mission)
    becomes its own LiMo dataset (a shard) under ``work_dir``,
    converted by a datatrove task, optionally labelled with geometric goals by a second datatrove stage,
    then all shards are merged into ``--root`` with LeRobot's ``aggregate_datasets``. Rerunning the same
    command resumes: finished, validated shards are kept, only missing ones are made.

    Args:
        type: "none" (one process, the default), "local" (datatrove LocalPipelineExecutor: worker processes
            on this machine) or "slurm" (SlurmPipelineExecutor: job arrays on a cluster, then a one-task
            aggregation job; the command returns once the jobs are submitted).
        tasks: datatrove tasks; shard i goes to task i mod tasks. -1: one task per shard.
        shard_s: cut each mission into time windows of about this many seconds, each its own shard, so
            that a long mission is not the floor of the wall time. Rounded to whole cells of the episode
            grid (``--writer.max_episode_frames / --writer.fps`` seconds, e.g. 50 s; a shorter value is
            refused); the result equals a one-process conversion frame by frame. 0: one shard per mission.
        workers: tasks running at once (local: processes; slurm: the array's throttle). -1: all tasks.
        work_dir: shards, their completion markers and the datatrove logs; default ``.<root name>.scaleout``
            beside ``--root``. Keep it to resume; delete it once the dataset is complete.
        partition: slurm partition of the conversion tasks (and of the others unless set below).
        label_partition: slurm partition of the labelling tasks, e.g. a GPU partition (with
            ``--device=cuda`` and ``gpus_per_task``); default ``partition``.
        time: slurm time limit of one task ("HH:MM:SS").
        cpus_per_task: slurm CPUs per task (the converter uses about 3: reader, decoder, writer).
        mem_per_cpu_gb: slurm memory per CPU in GB.
        gpus_per_task: GPUs per labelling task (slurm); 0 plans on the CPUs.
        qos: slurm quality of service.
        job_name: prefix of the slurm job names.
        venv_path: activate script sourced by each slurm job (e.g. ``.venv/bin/activate``).
        logging_dir: datatrove logs, stats and completion files; default ``<work_dir>/logs``.
        sbatch_args: extra sbatch directives for every job, e.g. ``--executor.sbatch_args='{account: me}'``.
    """

    type: str = "none"
    tasks: int = -1
    shard_s: float = 0.0
    workers: int = -1
    work_dir: Path | None = None
    partition: str | None = None
    label_partition: str | None = None
    time: str = "04:00:00"
    cpus_per_task: int = 4
    mem_per_cpu_gb: int = 4
    gpus_per_task: int = 0
    qos: str = "normal"
    job_name: str = "limo-convert"
    venv_path: str | None = None
    logging_dir: Path | None = None
    sbatch_args: dict[str, str] = field(default_factory=dict)

    def __post_init__(self):
        if self.type not in EXECUTOR_TYPES:
            raise ValueError(f"--executor.type must be one of {EXECUTOR_TYPES}, got {self.type!r}")
        if self.tasks == 0 or self.tasks < -1:
            raise ValueError(f"--executor.tasks must be >= 1 (or -1: one per mission), got {self.tasks}")
        if not math.isfinite(self.shard_s) or self.shard_s < 0:
            raise ValueError(
                f"--executor.shard_s must be 0 (one shard per mission) or a positive number of seconds, "
                f"got {self.shard_s}"
            )
        if self.shard_s > 0 and self.type == "none":
            raise ValueError(
                "--executor.shard_s cuts missions into shards of a scaled-out conversion; it needs "
                "--executor.type=local or slurm"
            )
        if self.workers == 0 or self.workers < -1:
            raise ValueError(f"--executor.workers must be >= 1 (or -1: all tasks), got {self.workers}")
        if self.type == "slurm" and not self.partition:
            raise ValueError("--executor.type=slurm needs --executor.partition=<slurm partition>")
        if self.gpus_per_task < 0 or self.cpus_per_task < 1 or self.mem_per_cpu_gb < 1:
            raise ValueError(
                "--executor.cpus_per_task and --executor.mem_per_cpu_gb must be >= 1 and "
                f"--executor.gpus_per_task >= 0, got {self.cpus_per_task}, {self.mem_per_cpu_gb}, {self.gpus_per_task}"
            )

    @property
    def enabled(self) -> bool:
        return self.type != "none"

    def work_dir_for(self, root: Path) -> Path:
        root = Path(root)
        return Path(self.work_dir) if self.work_dir is not None else root.parent / f".{root.name}.scaleout"
