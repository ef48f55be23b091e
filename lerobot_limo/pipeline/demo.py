"""The limo-demo pipeline: LiMo's key idea end to end, offline, on synthetic GrandTour-format missions.

A little teleoperation data, multiplied by planner labels. :func:`run_demo`

1. synthesises ``missions`` missions (ROS1 bags in the GrandTour layout, with their ground truth); the
   last ``test_missions`` of them are held out;
2. converts them with the library behind ``limo-convert`` (``lerobot_limo.pipeline.convert``): the teleop
   slot plus ``geometric.goals_per_frame`` geometric (MPPI) slots per frame, elevation maps stored, a split
   file marking the held-out missions as ``test``;
3. trains two LiMo policies with the real ``lerobot-train --policy.type=limo`` (subprocesses, a small
   randomly initialised DINOv2, nothing downloaded): one on teleop goals only (D_TEL), one on teleop and
   geometric goals (D_AUG), same steps, same seed;
4. evaluates both on the held-out mission(s) with the paper's metrics (collision, success, SPL) on D_TEL and
   D_AUG goals, beside the straight-line baseline, the dataset labels and the geometric planner as an
   oracle, with collisions and geodesic distances measured on the ground-truth heightfield;
5. draws a PNG of a few held-out frames (image, risk map, goals, predicted paths vs labels).

Everything goes to ``output_dir`` (report.md, report.json, demo_frames.png, the dataset, the runs). The
command is ``limo-demo`` (:mod:`lerobot_limo.cli.demo`).
"""

from __future__ import annotations

import json
import logging
import os
import re
import shutil
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np

from lerobot_limo.io_utils import check_overwritable
from lerobot_limo.planning.config import GeometricLabelConfig, PlannerConfig
from lerobot_limo.small_network import SmallNetworkConfig
from lerobot_limo.video_backend import video_backend

logger = logging.getLogger(__name__)


def _cuda_available() -> bool:
    import torch  # only when a CUDA device is asked for: parsing the demo's flags needs no torch

    return torch.cuda.is_available()


DEMO_MARKER_FILE = "limo_demo.json"  # the demo's configuration, written first into --output_dir

HONESTY_NOTE = (
    "This is a smoke-scale demonstration of the pipeline, not the paper's experiment: the DINOv2 backbone is "
    "small and randomly initialised (no pretrained weights are downloaded), each policy trains for about a "
    "thousand steps on a CPU, and the missions are a few minutes of synthetic terrain. The numbers show that "
    "every stage runs and how the comparison is set up; they are not comparable to the paper's table II."
)


@dataclass
class DemoPolicyConfig(SmallNetworkConfig):
    """The demo's network: the shared small network (`SmallNetworkConfig`, LimoConfig's own field names) and
    its peak learning rate, passed to lerobot-train as ``--policy.<field>=<value>``."""

    optimizer_lr: float = 1e-3


# draccus shows a group's class docstring as its --help: the network's Args, then the one field added here.
DemoPolicyConfig.__doc__ = (
    f"{DemoPolicyConfig.__doc__}\n\n    {SmallNetworkConfig.__doc__.strip()}\n"
    "        optimizer_lr: peak learning rate of the one-cycle schedule.\n"
)


@dataclass
class DemoGeometricConfig(GeometricLabelConfig):
    """`GeometricLabelConfig` with the demo's K: 4 geometric goal slots per frame (paper: 10)."""

    goals_per_frame: int = 4


@dataclass
class DemoPlannerConfig(PlannerConfig):
    """`PlannerConfig` lowered so that labelling fits a CPU budget (released planner: 512 samples, 15
    iterations)."""

    population_size: int = 128
    num_iterations: int = 8


@dataclass
class DemoConfig:
    """``limo-demo`` options.

    Args:
        output_dir: where everything goes (refused if it exists, unless ``overwrite``).
        overwrite: delete ``output_dir`` first (only a folder an earlier limo-demo wrote, marked by its
            limo_demo.json).
        missions: synthetic missions in all; the last ``test_missions`` are held out.
        test_missions: held-out missions (at least 1, fewer than ``missions``).
        duration_s: length of each mission.
        seed: first mission seed (mission i uses seed + i); also the training seed (labels: --geometric.seed).
        image_height / image_width: rendered camera size (the dataset stores the policy's input size).
        camera_rate_hz: camera rate of the synthetic missions (Hz, also the dataset fps): fewer frames,
            fewer planner labels (GrandTour: 10).
        elevation_rate_hz: GridMap rate of the synthetic missions.
        geometric: the geometric goal slots, as limo-convert's and limo-label's ``--geometric.*``
            (``goals_per_frame`` K, default 4 here, paper: 10; ``seed``).
        planner: MPPI of the labels and of the evaluation's oracle, as limo-label's ``--planner.*``
            (``population_size`` 128 and ``num_iterations`` 8 here, released planner: 512 and 15, lowered so
            that labelling fits a CPU budget).
        train_steps / batch_size: lerobot-train settings.
        parallel_training: train D_TEL and D_AUG side by side, each on half the CPU threads, rather than one
            after the other (on 2 cores the small network runs no faster on two threads than on one).
        device: "cpu" or "cuda" for training, labelling and evaluation.
        policy: the small network and its learning rate, as lerobot-train's ``--policy.*`` (see
            `DemoPolicyConfig`).
        eval_frame_stride: evaluate every n-th held-out frame.
        figure_frames: frames drawn in demo_frames.png.
    """

    output_dir: Path = Path("outputs/demo")
    overwrite: bool = False
    missions: int = 4
    test_missions: int = 1
    duration_s: float = 60.0
    seed: int = 0
    image_height: int = 240
    image_width: int = 360
    camera_rate_hz: int = 3
    elevation_rate_hz: float = 5.0
    geometric: DemoGeometricConfig = field(default_factory=DemoGeometricConfig)
    planner: DemoPlannerConfig = field(default_factory=DemoPlannerConfig)
    train_steps: int = 1000
    batch_size: int = 8
    parallel_training: bool = True
    device: str = "cpu"
    policy: DemoPolicyConfig = field(default_factory=DemoPolicyConfig)
    eval_frame_stride: int = 2
    figure_frames: int = 4

    def validate(self) -> None:
        if not 1 <= self.test_missions < self.missions:
            raise ValueError(
                f"--test_missions={self.test_missions} must be >= 1 and below --missions={self.missions} "
                "(at least one mission trains, at least one is held out)"
            )
        if self.geometric.goals_per_frame < 1:
            raise ValueError(
                "--geometric.goals_per_frame must be >= 1 (D_AUG needs planner goals), "
                f"got {self.geometric.goals_per_frame}"
            )
        if self.camera_rate_hz < 1:
            raise ValueError(f"--camera_rate_hz must be >= 1, got {self.camera_rate_hz}")
        if self.train_steps < 2:
            raise ValueError(f"--train_steps must be >= 2 (one-cycle schedule), got {self.train_steps}")
        if self.device not in ("cpu", "cuda") and not self.device.startswith("cuda:"):
            raise ValueError(f"--device must be cpu or cuda, got {self.device!r}")
        if self.device.startswith("cuda") and not _cuda_available():
            raise ValueError(f"--device={self.device} but torch sees no CUDA device")


class _Stages:
    """Stage banners and wall times."""

    def __init__(self):
        self.times: dict[str, float] = {}
        self._t0 = time.perf_counter()

    def run(self, name: str, fn, *args, **kwargs):
        print(f"\n=== [{len(self.times) + 1}/5] {name} ===", flush=True)
        start = time.perf_counter()
        result = fn(*args, **kwargs)
        self.times[name] = round(time.perf_counter() - start, 1)
        print(f"=== {name}: {self.times[name]:.1f} s ===", flush=True)
        return result

    @property
    def total(self) -> float:
        return round(time.perf_counter() - self._t0, 1)


# ---- stage 1 ----------------------------------------------------------------------------------------------
def synthesise(cfg: DemoConfig, out: Path):
    from lerobot_limo.sim.mission import SyntheticMissionConfig, generate_mission

    mission_cfg = SyntheticMissionConfig(
        duration_s=cfg.duration_s,
        image_hw=(cfg.image_height, cfg.image_width),
        camera_rate_hz=cfg.camera_rate_hz,
        elevation_rate_hz=cfg.elevation_rate_hz,
        write_zarr=False,
    )
    missions = []
    for i in range(cfg.missions):
        m = generate_mission(out / "synthetic", seed=cfg.seed + i, config=mission_cfg)
        role = "test" if i >= cfg.missions - cfg.test_missions else "train"
        print(f"  mission {m.name} [{role}]: {len(m.truth.image_times['hdr_front'])} frames")
        missions.append((m.name, role, m.ground_truth_npz))
    return missions


# ---- stage 2 ----------------------------------------------------------------------------------------------
def planner_config(cfg: DemoConfig) -> PlannerConfig:
    return cfg.planner


def convert_synthetic_missions(
    bags: Path,
    out: Path,
    test_missions: list[str],
    repo_id: str,
    image_size: tuple[int, int],
    fps: int,
    geometric: GeometricLabelConfig,
    planner: PlannerConfig,
    device: str,
    progress: bool = True,
    cameras: list[str] | None = None,
):
    """Convert the synthetic missions under ``bags`` into ``out/dataset`` at the network's ``image_size``
    with elevation maps and ``geometric``'s slots; ``test_missions`` form the test split (``out/split.yaml``),
    every other mission trains; ``cameras`` (default ``[front]``) are the cameras stored. Returns ``(root,
    reports)`` of `lerobot_limo.pipeline.convert.convert`. Also used by benchmarks/paper_effect.py."""
    from converters.to_lerobot import WriterConfig
    from lerobot_limo.pipeline.convert import ConvertConfig, GeometricConfig, GrandTourBagsSource, convert

    split_file = out / "split.yaml"
    split_file.write_text("default: train\ntest:\n" + "".join(f"  - '{name}'\n" for name in test_missions))
    return convert(
        ConvertConfig(
            source=GrandTourBagsSource(path=bags),
            repo_id=repo_id,
            root=out / "dataset",
            writer=WriterConfig(
                image_height=image_size[0],
                image_width=image_size[1],
                with_elevation=True,
                fps=fps,
                cameras=list(cameras or ["front"]),
            ),
            split_file=split_file,
            geometric=GeometricConfig(**{f.name: getattr(geometric, f.name) for f in fields(geometric)}),
            planner=planner,
            device="cuda" if device.startswith("cuda") else "cpu",
            progress=progress,
        )
    )


def convert_missions(cfg: DemoConfig, out: Path, missions):
    from converters.to_lerobot import format_summary

    root, reports = convert_synthetic_missions(
        out / "synthetic" / "bags",
        out,
        [name for name, role, _ in missions if role == "test"],
        "local/limo_demo",
        cfg.policy.image_size,
        cfg.camera_rate_hz,
        cfg.geometric,
        cfg.planner,
        cfg.device,
    )
    print(format_summary(reports))
    meta = json.loads((root / "meta" / "limo.json").read_text())
    summary = meta["geometric_labelling"]["summary"]
    print(
        f"geometric labeller: {summary['plans']} plans on {summary['frames_labelled']} frames at "
        f"{summary['plans_per_s']:.1f} plans/s; frames skipped: {summary['frames_skipped']}"
    )
    return root, meta, summary


# ---- stage 3 ----------------------------------------------------------------------------------------------
TRAININGS = {"LiMo trained on D_TEL": ["teleop"], "LiMo trained on D_AUG": ["teleop", "geometric"]}


def train_policies(cfg: DemoConfig, out: Path, dataset_root: Path, train_episodes: list[int]):
    from lerobot_limo.pipeline.training_view import training_view

    # The policy never reads the elevation maps, and they are most of what the loader converts per sample.
    train_root = training_view(dataset_root, "local/limo_demo", out / "dataset_without_maps", video_backend())
    print(f"  training copy without the elevation maps: {train_root}")
    # A network this small gains nothing from a second CPU thread (RESULTS "Training throughput"), so on a
    # CPU the two trainings run side by side, one thread each, instead of one after the other on two.
    side_by_side = cfg.parallel_training
    threads = max(1, (os.cpu_count() or 1) // len(TRAININGS)) if side_by_side else None
    stage_start = time.perf_counter()

    def train_one(position: int, name: str, sources: list[str]):
        tag = "d_tel" if sources == ["teleop"] else "d_aug"
        run_dir = out / f"train_{tag}"
        command = [
            str(Path(sys.executable).with_name("lerobot-train")),
            "--policy.type=limo",
            "--dataset.repo_id=local/limo_demo",
            f"--dataset.root={train_root}",
            f"--dataset.video_backend={video_backend()}",  # decode as this process does
            f"--dataset.episodes=[{', '.join(str(e) for e in train_episodes)}]",
            f"--output_dir={run_dir}",
            f"--job_name=limo_demo_{tag}",
            f"--policy.device={cfg.device}",
            "--policy.push_to_hub=false",
            f"--policy.train_goal_sources=[{', '.join(sources)}]",
            *cfg.policy.policy_flags(),
            f"--steps={cfg.train_steps}",
            f"--batch_size={cfg.batch_size}",
            "--num_workers=0",
            f"--save_freq={cfg.train_steps}",
            f"--log_freq={max(cfg.train_steps // 5, 1)}",
            f"--seed={cfg.seed}",
        ]
        print(f"  {name}: lerobot-train ... --policy.train_goal_sources=[{', '.join(sources)}] -> {run_dir}")
        env = {**os.environ, "HF_HUB_OFFLINE": "1", "WANDB_MODE": "disabled"}
        if threads is not None:
            env.update(OMP_NUM_THREADS=str(threads), MKL_NUM_THREADS=str(threads))
        start = time.perf_counter()
        log_path = out / f"train_{tag}.log"
        code = _run_logged(command, env, log_path, cfg.train_steps, desc=f"train {tag}", position=position)
        text = log_path.read_text()
        if code != 0:
            raise RuntimeError(
                f"lerobot-train for {name} failed (exit {code}); log {log_path}:\n{text[-3000:]}"
            )
        losses = [line for line in text.splitlines() if " loss:" in line and "step:" in line]
        last = losses[-1].split("ot_train.py")[-1].strip() if losses else "(no log line)"
        seconds = round(time.perf_counter() - start, 1)
        print(f"    {name} done in {seconds:.0f} s; last log: {last[:160]}")
        return run_dir / "checkpoints" / "last" / "pretrained_model", {
            "log": str(log_path),
            "last_log_line": last,
            "seconds": seconds,
            # when it ran, in seconds from the start of the training stage
            "window_s": [round(start - stage_start, 1), round(time.perf_counter() - stage_start, 1)],
            "torch_threads": threads,
        }

    with ThreadPoolExecutor(max_workers=len(TRAININGS) if side_by_side else 1) as pool:
        futures = {
            name: pool.submit(train_one, position if side_by_side else 0, name, sources)
            for position, (name, sources) in enumerate(TRAININGS.items())
        }
        results = {name: future.result() for name, future in futures.items()}
    checkpoints = {name: result[0] for name, result in results.items()}
    logs = {name: result[1] for name, result in results.items()}
    return checkpoints, logs


_STEP_RE = re.compile(r"Training:.*?(\d+)/(\d+) \[")


def _run_logged(
    command: list[str], env: dict, log_path: Path, steps: int, desc: str, position: int = 0
) -> int:
    """Run lerobot-train, keeping its whole output in ``log_path`` and showing one progress bar here
    (``position``: its line, when several trainings run at once)."""
    from tqdm import tqdm

    with (
        log_path.open("w") as log,
        tqdm(total=steps, desc=f"  {desc}", unit="step", position=position) as bar,
        subprocess.Popen(
            command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env, text=True
        ) as proc,
    ):
        for line in proc.stdout:  # text mode: tqdm's carriage returns arrive as line ends
            log.write(line)
            match = _STEP_RE.search(line)
            if match:
                bar.update(int(match.group(1)) - bar.n)
            elif " step:" in line and " loss:" in line:
                bar.set_postfix_str(line.split(" loss:")[1].split()[0], refresh=True)
        return proc.wait()


# ---- stage 4 ----------------------------------------------------------------------------------------------
def demo_cameras(meta: dict, gt_files: dict[str, Path], episodes) -> dict:
    """The front camera of each held-out episode: intrinsics from meta/limo.json, pose from the ground truth."""
    from lerobot_limo.evaluation.projection import CameraProjection
    from lerobot_limo.sim.ground_truth import load_ground_truth

    episode_mission = {e["episode_index"]: e["mission"] for e in meta["episodes"]}
    cameras = {}
    for episode in episodes:
        mission = episode_mission[episode]
        info = ((meta.get("missions", {}).get(mission) or {}).get("camera_info") or {}).get("front")
        if info is None:
            continue
        pose = load_ground_truth(gt_files[mission]).T_base_camera.get("hdr_front")
        cameras[episode] = CameraProjection.from_camera_info(info, tuple(meta["image_hw"]), pose)
    return cameras


def evaluate(cfg: DemoConfig, dataset_root: Path, meta: dict, checkpoints: dict, test_episodes, gt_files):
    """The library's evaluation (lerobot_limo.evaluation) of both policies beside the baselines."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_limo.evaluation import EvalConfig, policy_method
    from lerobot_limo.evaluation import evaluate as evaluate_methods
    from lerobot_limo.sim.ground_truth import true_elevation_fn

    dataset = LeRobotDataset("local/limo_demo", root=dataset_root, video_backend=video_backend())
    policies = [
        policy_method(
            path,
            cfg.device,
            name="policy_" + ("d_tel" if TRAININGS[name] == ["teleop"] else "d_aug"),
            label=name,
        )
        for name, path in checkpoints.items()
    ]
    config = EvalConfig(
        episodes=list(test_episodes),
        frame_stride=cfg.eval_frame_stride,
        device=cfg.device,
        seed=cfg.seed + 1,
        planner=planner_config(cfg),
        gallery_frames=cfg.figure_frames,
    )
    return evaluate_methods(
        dataset,
        [*policies, "straight_line", "labels", "planner"],
        config,
        elevation_fn=true_elevation_fn(meta, gt_files),
    )


# ---- stage 5 ----------------------------------------------------------------------------------------------
def draw(cfg: DemoConfig, out: Path, result, meta: dict, gt_files, test_episodes) -> Path:
    from lerobot_limo.evaluation import write_results
    from lerobot_limo.evaluation.plots import render_gallery

    cameras = demo_cameras(meta, gt_files, test_episodes)
    write_results(result, out / "evaluation", cameras=cameras, gallery_title="limo-demo: held-out frames")
    return render_gallery(
        out / "demo_frames.png",
        result.gallery,
        result.method_labels,
        cameras=cameras,
        title="limo-demo: held-out frames (smoke-scale, random backbone)",
    )


def write_report(cfg: DemoConfig, out: Path, report: dict, table: str) -> None:
    (out / "report.json").write_text(json.dumps(report, indent=2, default=str))
    times = "\n".join(f"| {k} | {v:.1f} |" for k, v in report["stage_seconds"].items())
    d = report["dataset"]
    md = f"""# limo-demo report

> {HONESTY_NOTE}

## Setup
- {cfg.missions} synthetic GrandTour-format missions of {cfg.duration_s:.0f} s ({cfg.missions - cfg.test_missions} train, {cfg.test_missions} held out), cameras at {cfg.camera_rate_hz} Hz.
- Dataset: {d["frames"]} frames, {d["teleop_slots"]["train"]} teleop and {d["geometric_slots"]["train"]} geometric goal slots in the train split ({cfg.geometric.goals_per_frame} planner goals per frame: D_AUG has {d["augmentation_factor"]:.1f}x the supervised paths of D_TEL).
- Training: `lerobot-train --policy.type=limo`, {cfg.train_steps} steps, batch {cfg.batch_size}, peak lr {cfg.policy.optimizer_lr}, random DINOv2 ({cfg.policy.backbone_num_layers} layers, width {cfg.policy.backbone_hidden_size}), device {cfg.device}, {"both side by side" if cfg.parallel_training else "one after the other"}.
- Evaluation: {report["evaluation"]["num_frames"]} held-out frames; collisions and geodesic distances on the ground-truth heightfield; goals limited to those the oracle planner reaches (paper IV-C).

## Results (collision % / success % / SPL %)
{table}

## Stage times (s)
| stage | seconds |
|---|---|
{times}
| total | {report["total_seconds"]:.1f} |
"""
    (out / "report.md").write_text(md)


def run_demo(cfg: DemoConfig) -> dict:
    """Run all five stages; returns the report dict (also written to ``output_dir``)."""
    cfg.validate()
    out = Path(cfg.output_dir)
    if out.exists():
        if not cfg.overwrite:
            raise FileExistsError(f"{out} exists; pass --overwrite=true to replace it")
        check_overwritable(out, [DEMO_MARKER_FILE, "report.json"])
        shutil.rmtree(out)
    out.mkdir(parents=True)
    # The marker that lets a later --overwrite=true replace this folder (even after a failed run).
    (out / DEMO_MARKER_FILE).write_text(json.dumps(asdict(cfg), indent=2, default=str))
    stages = _Stages()
    missions = stages.run("synthesise missions", synthesise, cfg, out)
    gt_files = {name: path for name, _, path in missions}
    root, meta, label_summary = stages.run(
        "convert + label (teleop + geometric goals)", convert_missions, cfg, out, missions
    )
    train_episodes = [e["episode_index"] for e in meta["episodes"] if e["split"] == "train"]
    test_episodes = [e["episode_index"] for e in meta["episodes"] if e["split"] == "test"]
    if not train_episodes or not test_episodes:
        raise RuntimeError(
            f"conversion gave train episodes {train_episodes} and test episodes {test_episodes}"
        )
    checkpoints, train_logs = stages.run(
        "train D_TEL and D_AUG policies", train_policies, cfg, out, root, train_episodes
    )
    result = stages.run(
        "evaluate on the held-out mission", evaluate, cfg, root, meta, checkpoints, test_episodes, gt_files
    )
    figure = stages.run("draw held-out frames", draw, cfg, out, result, meta, gt_files, test_episodes)

    from lerobot_limo.evaluation import format_table, results_json

    table = format_table(result)
    slot_counts = _slot_counts(root, meta)
    report = {
        "note": HONESTY_NOTE,
        "config": json.loads(json.dumps(asdict(cfg), default=str)),
        "missions": [{"name": n, "split": r} for n, r, _ in missions],
        "dataset": {
            "root": str(root),
            "frames": sum(e["num_frames"] for e in meta["episodes"]),
            **slot_counts,
        },
        "labeller": label_summary,
        "training": {name: {**train_logs[name], "checkpoint": str(p)} for name, p in checkpoints.items()},
        "evaluation": results_json(result),
        "figure": str(figure),
        "stage_seconds": stages.times,
        "total_seconds": stages.total,
    }
    write_report(cfg, out, report, table)
    print("\n" + table)
    print(f"\n{HONESTY_NOTE}")
    print(
        f"\nreport: {out / 'report.md'}, {out / 'report.json'}; figure: {figure}; total {stages.total:.0f} s"
    )
    return report


def _slot_counts(root: Path, meta: dict) -> dict:
    import pyarrow.parquet as pq

    split_of = {e["episode_index"]: e["split"] for e in meta["episodes"]}
    teleop, geometric = {}, {}
    for file in sorted((root / "data").rglob("*.parquet")):
        table = pq.read_table(file, columns=["episode_index", "observation.goal_source"])
        episodes = np.asarray(table.column("episode_index").to_pylist())
        sources = np.asarray(table.column("observation.goal_source").to_pylist())
        for split in set(split_of.values()):
            rows = np.isin(episodes, [e for e, s in split_of.items() if s == split])
            teleop[split] = teleop.get(split, 0) + int((sources[rows] == 0).sum())
            geometric[split] = geometric.get(split, 0) + int((sources[rows] == 1).sum())
    train_tel = teleop.get("train", 0)
    return {
        "teleop_slots": teleop,
        "geometric_slots": geometric,
        "augmentation_factor": (train_tel + geometric.get("train", 0)) / max(train_tel, 1),
    }
