"""The paper's effect, measured: D_TEL- versus D_AUG-trained LiMo beside the baselines, over several seeds.

The whole pipeline of the paper (sections III-IV, docs/DESIGN.md sections 3-5) at a CPU-affordable scale,
once per seed:

1. ``synth``: synthesise ``train_missions`` + ``test_missions`` GrandTour-format missions in worlds of
   ``--difficulty`` (default ``mixed``: a straight line meets obstacles on a good share of goals);
2. ``convert``: convert them (teleop slot plus ``goals_per_frame`` MPPI goal slots per frame, the
   held-out missions in the ``test`` split);
3. ``train_k<K>``: one ``lerobot-train --policy.type=limo`` run (a subprocess, as a user would run it) per
   entry of ``ablation_goals``: K = 0 is D_TEL (teleop goals only), K = ``goals_per_frame`` is D_AUG, the
   others use the first K geometric slots of each frame (the paper's figure 6 ablation);
4. ``eval``: `lerobot_limo.evaluation.evaluate` on the held-out missions with every trained policy, the
   straight line, the recorded paths, the dataset labels and the oracle planner, collisions and geodesic
   distances on the worlds' true heightfields (paper IV-C), plus path-shape statistics of every method
   (length over geodesic distance, waypoint jitter).

5. ``closed_loop``: `lerobot_limo.envs.rollout` (lerobot-eval's own loop on ``--env.type=limo_nav``) with the
   D_TEL- and D_AUG-trained checkpoints, the straight line and the oracle planner, on held-out worlds of the
   same difficulty (episode seeds from 100000 + 1000 x seed, disjoint from every mission's world seed).

The report (``report.md`` and ``report.json`` in ``--output_dir``) gives mean and spread (sample standard
deviation, min-max) over the seeds and says, per seed, whether the paper's ordering held: on D_AUG goals
D_AUG-trained above D_TEL-trained, and D_AUG-trained at least as good as the straight line in SPL with fewer
collisions. It is a hypothesis test at small scale (a small random backbone trained for minutes), not a
reproduction of table II.

Every stage writes a ``stage.json`` marker holding its settings; a rerun reuses every finished stage whose
settings (and upstream stages) are unchanged, so an interrupted run resumes where it stopped.

Examples::

    PYTHONPATH=. python benchmarks/paper_effect.py --output_dir=outputs/paper_effect        # defaults
    PYTHONPATH=. python benchmarks/paper_effect.py --output_dir=/tmp/pe_smoke --seeds='[0]' \\
        --train_missions=1 --test_missions=1 --duration_s=12 --train_steps=4 --ablation_goals='[0,2]' \\
        --goals_per_frame=2
"""

from __future__ import annotations

import functools
import hashlib
import json
import logging
import os
import re
import shutil
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from lerobot_limo.metrics import lateral_offsets
from lerobot_limo.pipeline.training_view import training_view
from lerobot_limo.small_network import SmallNetworkConfig, flag_value
from lerobot_limo.video_backend import video_backend

logger = logging.getLogger("paper_effect")

REPO_ID = "local/limo_paper_effect"
STAGE_FILE = "stage.json"


@dataclass
class PaperEffectConfig:
    """``benchmarks/paper_effect.py`` options (defaults: about an hour on 2 CPU cores for 3 seeds).

    Args:
        output_dir: where every stage and the report go (reused stage by stage on a rerun).
        seeds: one full pipeline per seed (worlds, labels, training and oracle seeds all derive from it).
        train_missions / test_missions: synthetic missions per seed for training and held out.
        duration_s: length of each mission (s).
        difficulty: world difficulty preset of the simulator (open, mixed, cluttered).
        camera_rate_hz: camera rate of the missions and dataset fps (fewer frames, fewer labels).
        elevation_rate_hz: GridMap rate of the missions.
        render_height / render_width: rendered camera size before conversion.
        goals_per_frame: K geometric (MPPI) goal slots per frame in the dataset (paper: 10); D_AUG uses all.
        ablation_goals: geometric goals per frame of each trained policy; 0 is D_TEL, ``goals_per_frame``
            is D_AUG (both are always trained).
        planner_population / planner_iterations: MPPI samples and iterations for the labels and the oracle
            (released planner: 512 and 15; lowered for a CPU budget).
        train_steps / batch_size / learning_rate: lerobot-train settings (one-cycle schedule to this peak).
        train_episodes: train on the first n training missions only (0: all ``train_missions``): the
            frames-per-seed ablation on the same dataset.
        train_flags: extra lerobot-train flags for every trained policy, for ablations of LimoConfig fields
            outside ``backbone`` (e.g. ``['--policy.path_velocity_loss_weight=0']``,
            ``['--policy.use_amp=true']``).
        train_d_tel: also train the D_TEL policy (K = 0); false trains only the K > 0 policies (ablations
            that only need D_AUG; the per-seed orderings need both).
        eval_frame_stride: evaluate every n-th held-out frame.
        eval_blind: also score every trained policy with its camera images replaced by one uniform colour
            (the batch's mean): what is left of its score is what it gets from the goal alone, without seeing.
        eval_hypotheses: for a policy trained with ``--policy.num_path_hypotheses`` > 1, also score each of
            its hypotheses alone and the best of them per goal (an oracle that knows the ground truth): is
            a good path among the hypotheses, and does the score pick it?
        eval_label_budgets: also score the held-out frames' goals replanned on each frame's own (recorded)
            elevation map, as the labeller plans, at other MPPI budgets: ``['512x15']`` is the released
            planner (population x iterations). What labels at that budget would be worth, i.e. the ceiling
            that a policy imitating them approaches; nothing is trained on them.
        closed_loop_episodes: closed-loop episodes per trained policy and for the straight line (0: skip the
            stage).
        closed_loop_planner_episodes: closed-loop episodes of the oracle planner (slow: one MPPI plan per
            step); 0 leaves it out.
        closed_loop_d_tel: also run the D_TEL-trained policy closed loop (the orderings need only the
            D_AUG-trained one and the straight line; false saves a third of the stage).
        closed_loop_world_m: side of the closed-loop worlds (the missions' worlds: 40 m).
        device: "cpu" or "cuda" (labelling, training, evaluation).
        cameras: the cameras rendered, converted and fed to the policies: ``[front]`` or
            ``[front, left, right]`` (the side cameras: about 3x the backbone's work per training sample;
            benchmarks/obstacle_probe.py found they let the encoder see the boxes). The closed loop renders
            the same cameras.
        backbone: the small network (`lerobot_limo.small_network.SmallNetworkConfig`, LimoConfig's field
            names: ``--backbone.backbone_hidden_size``, ``--backbone.image_size``, ...).
        progress: progress bars.
    """

    output_dir: Path = Path("outputs/paper_effect")
    seeds: list[int] = field(default_factory=lambda: [0, 1, 2])
    train_missions: int = 4
    test_missions: int = 1
    duration_s: float = 60.0
    difficulty: str = "mixed"
    camera_rate_hz: int = 3
    elevation_rate_hz: float = 5.0
    render_height: int = 240
    render_width: int = 360
    goals_per_frame: int = 10
    ablation_goals: list[int] = field(default_factory=lambda: [0, 1, 4, 10])
    planner_population: int = 128
    planner_iterations: int = 8
    train_steps: int = 800
    batch_size: int = 8
    learning_rate: float = 1e-3
    train_episodes: int = 0
    train_flags: list[str] = field(default_factory=list)
    train_d_tel: bool = True
    eval_frame_stride: int = 1
    eval_blind: bool = False
    eval_hypotheses: bool = False
    eval_label_budgets: list[str] = field(default_factory=list)
    closed_loop_episodes: int = 20
    closed_loop_planner_episodes: int = 10
    closed_loop_d_tel: bool = True
    closed_loop_world_m: float = 40.0
    device: str = "cpu"
    cameras: list[str] = field(default_factory=lambda: ["front"])
    backbone: SmallNetworkConfig = field(default_factory=SmallNetworkConfig)
    progress: bool = True

    def __post_init__(self):
        if not self.seeds:
            raise ValueError("--seeds must name at least one seed")
        if self.train_missions < 1 or self.test_missions < 1:
            raise ValueError(
                f"--train_missions ({self.train_missions}) and --test_missions ({self.test_missions}) "
                "must both be >= 1"
            )
        if self.goals_per_frame < 1:
            raise ValueError(f"--goals_per_frame must be >= 1 (D_AUG needs them), got {self.goals_per_frame}")
        bad = [k for k in self.ablation_goals if not 0 <= k <= self.goals_per_frame]
        if bad:
            raise ValueError(f"--ablation_goals {bad} outside 0..goals_per_frame={self.goals_per_frame}")
        if self.train_steps < 2:
            raise ValueError(f"--train_steps must be >= 2 (one-cycle schedule), got {self.train_steps}")
        if not 0 <= self.train_episodes <= self.train_missions:
            raise ValueError(
                f"--train_episodes must be in 0..train_missions={self.train_missions}, got {self.train_episodes}"
            )
        _ = self.label_budgets  # raises on a malformed --eval_label_budgets
        if list(self.cameras) not in (["front"], ["front", "left", "right"]):
            raise ValueError(f"--cameras={self.cameras}: expected [front] or [front,left,right]")
        bad = [f for f in self.train_flags if not f.startswith("--") or "=" not in f]
        if bad:
            raise ValueError(f"--train_flags {bad}: expected lerobot-train flags like '--policy.field=value'")

    @property
    def label_budgets(self) -> list[tuple[int, int]]:
        """``eval_label_budgets`` as (population, iterations) pairs."""
        budgets = []
        for text in self.eval_label_budgets:
            population, _, iterations = str(text).partition("x")
            if not (
                population.isdigit() and iterations.isdigit() and int(population) > 1 and int(iterations) > 0
            ):
                raise ValueError(
                    f"--eval_label_budgets: {text!r} is not '<population>x<iterations>' (e.g. '512x15', the "
                    "released planner; population >= 2, iterations >= 1)"
                )
            budgets.append((int(population), int(iterations)))
        return budgets

    @property
    def trained_goals(self) -> list[int]:
        """Geometric goals per frame of every trained policy, in training order: 0 (D_TEL) and K (D_AUG)
        first, so an interrupted run already has the main comparison, then the rest of the ablation."""
        rest = sorted(set(self.ablation_goals) - {0, self.goals_per_frame})
        return [0, self.goals_per_frame, *rest] if self.train_d_tel else [self.goals_per_frame, *rest]


def policy_name(k: int, cfg: PaperEffectConfig) -> str:
    if k == 0:
        return "limo_d_tel"
    if k == cfg.goals_per_frame:
        return "limo_d_aug"
    return f"limo_k{k}"


def policy_label(k: int, cfg: PaperEffectConfig) -> str:
    if k == 0:
        return "LiMo trained on D_TEL"
    if k == cfg.goals_per_frame:
        return f"LiMo trained on D_AUG (K={k})"
    return f"LiMo trained on D_TEL + {k} geometric goals/frame"


# ---- stage bookkeeping -------------------------------------------------------------------------------------
def _fingerprint(settings: dict) -> str:
    return hashlib.sha256(json.dumps(settings, sort_keys=True, default=str).encode()).hexdigest()[:16]


class Stage:
    """A resumable stage: done when its folder holds a marker with the same settings fingerprint."""

    def __init__(self, folder: Path, settings: dict):
        self.folder = Path(folder)
        self.settings = settings
        self.fingerprint = _fingerprint(settings)

    @property
    def marker(self) -> Path:
        return self.folder / STAGE_FILE

    def done(self) -> dict | None:
        if not self.marker.is_file():
            return None
        data = json.loads(self.marker.read_text())
        return data if data.get("fingerprint") == self.fingerprint else None

    def start(self) -> None:
        """Clear what an unfinished or differently configured earlier run of this stage left."""
        if self.folder.exists():
            shutil.rmtree(self.folder)
        self.folder.mkdir(parents=True)

    def finish(self, result: dict, seconds: float) -> dict:
        data = {"fingerprint": self.fingerprint, "settings": self.settings, "seconds": round(seconds, 1)}
        data["result"] = result
        tmp = self.marker.with_suffix(".tmp")
        tmp.write_text(json.dumps(data, indent=2, default=str))
        tmp.replace(self.marker)
        return data


def run_stage(stage: Stage, fn, bar=None, name: str = "") -> dict:
    """Reuse a finished stage or run ``fn(folder) -> result dict``; returns the marker's content."""
    done = stage.done()
    if done is not None:
        if bar is not None:
            bar.write(f"  {name}: reused ({stage.folder})")
        return done
    if bar is not None:
        bar.write(f"  {name}: running -> {stage.folder}")
    stage.start()
    start = time.perf_counter()
    result = fn(stage.folder)
    data = stage.finish(result, time.perf_counter() - start)
    if bar is not None:
        bar.write(f"  {name}: {data['seconds']:.0f} s")
    return data


# ---- 1. synthesise -------------------------------------------------------------------------------------------
def mission_config(cfg: PaperEffectConfig, cameras: Sequence[str] | None = None):
    """The simulator's settings for the run's missions, with ``cameras`` (short names, default
    ``cfg.cameras``; benchmarks/obstacle_probe_dataset.py renders any subset with front)."""
    from lerobot_limo.sim.mission import SyntheticMissionConfig

    mission_cfg = SyntheticMissionConfig(
        duration_s=cfg.duration_s,
        image_hw=(cfg.render_height, cfg.render_width),
        camera_rate_hz=cfg.camera_rate_hz,
        elevation_rate_hz=cfg.elevation_rate_hz,
        cameras=tuple(f"hdr_{c}" for c in (cfg.cameras if cameras is None else cameras)),
        write_zarr=False,
        show_progress=False,
    )
    _set_difficulty(mission_cfg, cfg.difficulty)
    return mission_cfg


def mission_seed(seed: int, i: int) -> int:
    """Mission seeds of different pipeline seeds never overlap."""
    return 1000 * seed + i


def synthesise(cfg: PaperEffectConfig, seed: int, folder: Path) -> dict:
    from lerobot_limo.sim.mission import generate_mission

    mission_cfg = mission_config(cfg)
    missions = []
    total = cfg.train_missions + cfg.test_missions
    for i in range(total):
        m = generate_mission(folder, seed=mission_seed(seed, i), config=mission_cfg)
        role = "test" if i >= cfg.train_missions else "train"
        missions.append({"name": m.name, "split": role, "ground_truth": str(m.ground_truth_npz)})
    return {"missions": missions}


def _set_difficulty(mission_cfg, difficulty: str) -> None:
    """Build the mission's world from the simulator's ``difficulty`` preset (lerobot_limo.sim.world)."""
    world = getattr(mission_cfg, "world", None)
    if world is not None and hasattr(world, "difficulty"):
        # The preset fills the knobs in WorldConfig.__post_init__, so make a new config rather than edit one.
        mission_cfg.world = type(world)(
            size_m=world.size_m, resolution_m=world.resolution_m, difficulty=difficulty
        )
    elif difficulty != "mixed":
        raise ValueError(
            f"--difficulty={difficulty!r}: this simulator has no world difficulty presets (only its one "
            "world, which is the 'mixed' preset); pass --difficulty=mixed"
        )


# ---- 2. convert ----------------------------------------------------------------------------------------------
def planner_config(cfg: PaperEffectConfig):
    from lerobot_limo.planning import PlannerConfig

    return PlannerConfig(population_size=cfg.planner_population, num_iterations=cfg.planner_iterations)


def convert(cfg: PaperEffectConfig, seed: int, synth: dict, folder: Path) -> dict:
    from lerobot_limo.pipeline.convert import GeometricConfig
    from lerobot_limo.pipeline.demo import convert_synthetic_missions

    root, _ = convert_synthetic_missions(
        Path(synth["folder"]) / "bags",
        folder,
        [m["name"] for m in synth["missions"] if m["split"] == "test"],
        REPO_ID,
        cfg.backbone.image_size,
        cfg.camera_rate_hz,
        GeometricConfig(goals_per_frame=cfg.goals_per_frame, seed=seed),
        planner_config(cfg),
        cfg.device,
        progress=False,
        cameras=list(cfg.cameras),
    )
    meta = json.loads((root / "meta" / "limo.json").read_text())
    episodes = {
        split: [e["episode_index"] for e in meta["episodes"] if e["split"] == split]
        for split in ("train", "test")
    }
    if not episodes["train"] or not episodes["test"]:
        raise RuntimeError(f"conversion gave train episodes {episodes['train']} and test {episodes['test']}")
    return {
        "root": str(root),
        "episodes": episodes,
        "frames": {s: sum(e["num_frames"] for e in meta["episodes"] if e["split"] == s) for s in episodes},
        "labelling": meta.get("geometric_labelling", {}).get("summary"),
    }


# ---- 3. train ------------------------------------------------------------------------------------------------
_STEP_RE = re.compile(r"Training:.*?(\d+)/(\d+) \[")


MAP_TERMS = ("--policy.obstacle_loss_weight", "--policy.obstacle_map_loss_weight")


def uses_elevation_maps(train_flags: list[str]) -> bool:
    """Whether lerobot-train needs the elevation maps in its batches: ``--policy.obstacle_loss_weight`` or
    ``--policy.obstacle_map_loss_weight`` > 0, or ``--policy.detour_loss_weight`` > 0 with
    ``--policy.detour_criterion=blocked_line``, or ``--policy.hypothesis_score_target=collision_free`` with
    several ``--policy.num_path_hypotheses`` (the last of repeated flags wins, as in draccus)."""
    flags = dict(flag.partition("=")[::2] for flag in train_flags)
    if any(float(flags.get(name, 0)) > 0 for name in MAP_TERMS):
        return True
    if (
        int(flags.get("--policy.num_path_hypotheses", 1)) > 1
        and flags.get("--policy.hypothesis_score_target") == "collision_free"
    ):
        return True
    return (
        float(flags.get("--policy.detour_loss_weight", 0)) > 0
        and flags.get("--policy.detour_criterion") == "blocked_line"
    )


def train(cfg: PaperEffectConfig, seed: int, k: int, dataset: dict, folder: Path) -> dict:
    """One lerobot-train run on D_TEL (k = 0) or teleop + the first k geometric slots per frame."""
    sources = "[teleop]" if k == 0 else "[teleop, geometric]"
    run_dir = folder / "run"
    episodes = dataset["episodes"]["train"]
    if cfg.train_episodes:
        episodes = episodes[: cfg.train_episodes]
    root = dataset["root"]
    if not uses_elevation_maps(cfg.train_flags):  # the loader's slowest column, unused by the policy
        root = training_view(root, REPO_ID, folder / "dataset_without_maps", video_backend())
    command = [
        str(Path(sys.executable).with_name("lerobot-train")),
        "--policy.type=limo",
        f"--dataset.repo_id={REPO_ID}",
        f"--dataset.root={root}",
        f"--dataset.episodes=[{', '.join(str(e) for e in episodes)}]",
        f"--output_dir={run_dir}",
        f"--job_name=paper_effect_s{seed}_k{k}",
        f"--policy.device={cfg.device}",
        "--policy.push_to_hub=false",
        f"--policy.train_goal_sources={sources}",
        f"--policy.optimizer_lr={cfg.learning_rate}",
        *cfg.backbone.policy_flags(),
        f"--policy.cameras={flag_value(list(cfg.cameras))}",
        f"--steps={cfg.train_steps}",
        f"--batch_size={cfg.batch_size}",
        "--num_workers=0",
        f"--dataset.video_backend={video_backend()}",
        f"--save_freq={cfg.train_steps}",
        f"--log_freq={max(cfg.train_steps // 10, 1)}",
        f"--seed={seed}",
        *cfg.train_flags,
    ]
    if 0 < k < cfg.goals_per_frame:
        command.append(f"--policy.train_geometric_goals_per_frame={k}")
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "WANDB_MODE": "disabled"}
    log_path = folder / "train.log"
    code = _run_logged(command, env, log_path, cfg.train_steps, f"seed {seed} k={k}", cfg.progress)
    text = log_path.read_text()
    if code != 0:
        raise RuntimeError(
            f"lerobot-train (seed {seed}, k={k}) failed (exit {code}); log {log_path}:\n{text[-2000:]}"
        )
    losses = [float(m) for m in re.findall(r" loss:([0-9.eE+-]+)", text)]
    checkpoint = run_dir / "checkpoints" / "last" / "pretrained_model"
    return {"checkpoint": str(checkpoint), "logged_losses": losses, "command": " ".join(command[1:])}


def _run_logged(command, env, log_path: Path, steps: int, desc: str, progress: bool) -> int:
    """Run lerobot-train with its whole output in ``log_path`` and one progress bar here."""
    from tqdm import tqdm

    with (
        log_path.open("w") as log,
        tqdm(total=steps, desc=f"    train {desc}", unit="step", leave=False, disable=not progress) as bar,
        subprocess.Popen(
            command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env, text=True
        ) as proc,
    ):
        for line in proc.stdout:
            log.write(line)
            match = _STEP_RE.search(line)
            if match:
                bar.update(int(match.group(1)) - bar.n)
        return proc.wait()


# ---- 4. evaluate ---------------------------------------------------------------------------------------------
def path_shape(paths: torch.Tensor, goals: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
    """Per-path shape statistics of ``paths (P, N, 3)`` starting at the robot (the origin).

    length_m: sum of segment lengths (the SPL's p); jitter_m: mean norm of the xy second differences (a
    smooth path at constant speed has ~0); heading_error_rad: mean |yaw - direction of travel| over moving
    segments (how far the predicted yaw is from where the path goes). With ``goals (P, 3)`` also
    lateral_offset_m: the signed offset of largest magnitude from the line robot -> goal (left positive), how
    far and to which side the path detours.
    """
    xy = torch.cat([torch.zeros_like(paths[:, :1, :2]), paths[..., :2]], dim=1)
    seg = xy[:, 1:] - xy[:, :-1]
    seg_len = seg.norm(dim=-1)
    jitter = (xy[:, 2:] - 2 * xy[:, 1:-1] + xy[:, :-2]).norm(dim=-1).mean(dim=-1)
    travel = torch.atan2(seg[..., 1], seg[..., 0])
    diff = torch.remainder(travel - paths[..., 2] + torch.pi, 2 * torch.pi) - torch.pi
    moving = seg_len > 0.02
    heading = (diff.abs() * moving).sum(-1) / moving.sum(-1).clamp(min=1)
    out = {"length_m": seg_len.sum(-1), "jitter_m": jitter, "heading_error_rad": heading}
    if goals is not None:
        lateral = lateral_offsets(paths, goals)
        out["lateral_offset_m"] = lateral.gather(1, lateral.abs().argmax(1, keepdim=True)).squeeze(1)
    return out


# A label that leaves the straight line by more than this detours (the footprint is 0.9 m wide).
DETOUR_M = 0.3


def short_of_goal_stats(
    length: np.ndarray, shortest: np.ndarray, chosen: np.ndarray, success: np.ndarray, collided: np.ndarray
) -> dict:
    """The chosen goals a path neither reaches nor collides on (it ends outside the success radius: too
    short, or astray), in percent, and the median of its length over the geodesic distance there."""
    short = chosen & ~success & ~collided
    ratio = length[short] / np.maximum(shortest[short], 1e-3)
    return {
        "short_of_goal_pct": 100.0 * float(short.sum()) / max(int(chosen.sum()), 1),
        "length_over_geodesic_short_of_goal": float(np.median(ratio)) if ratio.size else float("nan"),
    }


def detour_stats(offset: np.ndarray, label_offset: np.ndarray, chosen: np.ndarray) -> dict:
    """How a method detours where it must: on the ``chosen`` goals (the straight line collides) whose label
    leaves the straight line by more than ``DETOUR_M``, the share of the method's paths that leave it to the
    label's side and the median of their offset over the label's (1: as far; 0: straight ahead)."""
    must = chosen & (np.abs(label_offset) > DETOUR_M)
    if not must.any():
        return {}
    same = np.sign(offset[must]) == np.sign(label_offset[must])
    return {
        "detour_goals": int(must.sum()),
        "detour_same_side_pct": 100 * float(same.mean()),
        "detour_offset_ratio": float(np.median(np.abs(offset[must]) / np.abs(label_offset[must]))),
    }


class ShapeRecorder:
    """Wraps a method's ``predict`` and keeps the shape statistics of its paths on every used slot."""

    def __init__(self, predict):
        self.predict = predict
        self.stats: dict[str, list[torch.Tensor]] = {}

    def __call__(self, batch):
        paths = torch.as_tensor(self.predict(batch)).float()
        used = (batch.sources >= 0) & torch.isfinite(batch.goals).all(dim=-1)
        goals = batch.goals[used].cpu()
        for key, value in path_shape(
            torch.nan_to_num(paths[used.to(paths.device)][..., :3]).cpu(), goals
        ).items():
            self.stats.setdefault(key, []).append(value)
        return paths

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: torch.cat(v).numpy() for k, v in self.stats.items()}


class _OneHypothesis:
    """A LiMo policy seen through one of its path hypotheses (``eval_hypotheses``): what PolicyPredictor
    needs of a policy, with ``predict_goal_set`` returning hypothesis ``index`` instead of the best-scored."""

    def __init__(self, policy, index: int):
        self.policy, self.index, self.config = policy, index, policy.config

    def eval(self):
        self.policy.eval()
        return self

    @torch.no_grad()
    def predict_goal_set(self, batch):
        goals = batch["observation.goal"]
        goals = goals[:, None] if goals.dim() == 2 else goals
        memory = self.policy.model.encode(self.policy._stack_images(batch))
        return self.policy.model.decode_hypotheses(memory, goals)[0][:, :, self.index].float()


def hypothesis_methods(checkpoint: str, device: str, name: str, label: str) -> list:
    """One Method per path hypothesis of a LiMo checkpoint (none with one hypothesis)."""
    from lerobot_limo.evaluation import Method
    from lerobot_limo.evaluation.methods import PolicyPredictor, load_policy

    policy, pre, post = load_policy(checkpoint, device)
    return [
        Method(
            f"{name}_hyp{h}",
            PolicyPredictor(_OneHypothesis(policy, h), pre, post),
            f"{label}, hypothesis {h}",
        )
        for h in range(policy.config.num_path_hypotheses if policy.config.num_path_hypotheses > 1 else 0)
    ]


def best_hypothesis_scores(scores: list, chosen: np.ndarray) -> dict:
    """Per goal the hypothesis with the highest SPL (one that does not collide first among equals), scored
    over the ``chosen`` goals: what a perfect pick among the hypotheses would get, in percent."""
    spl = np.stack([s.spl for s in scores]).astype(np.float64)
    collided = np.stack([s.collided for s in scores])
    pick = np.argmax(2 * spl + ~collided, axis=0)  # SPL is in [0, 1]: it decides first
    take = np.arange(spl.shape[1])
    n = int(chosen.sum())

    def pct(values):
        return 100.0 * float(np.asarray(values, dtype=np.float64)[chosen].sum()) / max(n, 1)

    return {
        "collision": pct(collided[pick, take]),
        "success": pct(np.stack([s.success for s in scores])[pick, take]),
        "spl": pct(spl[pick, take]),
        "n": n,
    }


class BlindPredictor:
    """A method's paths with every camera image replaced by its batch's mean colour (the ``eval_blind``
    probe): the same goals, nothing to see."""

    def __init__(self, predict):
        self.predict = predict

    def __call__(self, batch):
        uniform = {k: v.mean(dim=(0, 2, 3), keepdim=True).expand_as(v) for k, v in batch.images.items()}
        return self.predict(replace(batch, images=uniform))


def replanned_labels_method(ds, population: int, iterations: int, seed: int, device: str = "cpu"):
    """A Method that plans every goal of a batch on its frame's recorded elevation map (what the labeller
    sees; the evaluation's batches hold the ground truth) with MPPI ``population`` x ``iterations``."""
    import torch

    from lerobot_limo import dataset_schema as schema
    from lerobot_limo.evaluation import Method
    from lerobot_limo.planning import PlannerConfig
    from lerobot_limo.planning.costs import prepare_maps
    from lerobot_limo.planning.mppi import plan_paths
    from lerobot_limo.planning.traversability import make_traversability

    planner = PlannerConfig(population_size=population, num_iterations=iterations)
    traversability = make_traversability(planner)
    recorded = ds.hf_dataset.with_format("torch")

    def predict(batch) -> torch.Tensor:
        frames, slots = batch.sources.shape
        paths = torch.full((frames, slots, schema.NUM_WAYPOINTS, 3), float("nan"))
        used = (batch.sources >= 0) & torch.isfinite(batch.goals).all(dim=-1)
        if not used.any():
            return paths
        elevation = torch.stack([recorded[int(i)][schema.ELEVATION_KEY] for i in batch.indices]).float()
        maps = prepare_maps(elevation.to(device), planner, traversability)
        frame_of = torch.arange(frames)[:, None].expand(frames, slots)[used]
        slot_of = torch.arange(slots)[None, :].expand(frames, slots)[used]
        seeds = (1000 * seed + batch.indices[frame_of] * slots + slot_of).tolist()
        result = plan_paths(
            maps, batch.goals[used].float().to(device), planner, seed=seeds, map_index=frame_of.to(device)
        )
        paths[used] = result.paths.float().cpu()
        return paths

    name = f"labels_{population}x{iterations}"
    return Method(name, predict, f"labels replanned, MPPI {population} x {iterations}")


def held_out_dataset(root):
    """A seed's converted dataset, read with this benchmark's video backend."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset(REPO_ID, root=root, video_backend=video_backend())


def held_out_evaluation(
    ds, synth: dict, methods: list, seed: int, frame_stride: int, planner, device: str, progress: bool
):
    """The evaluation core (lerobot_limo.evaluation) of ``methods`` on the held-out missions of ``ds``, with
    collisions and geodesic distances on the missions' ground truth. benchmarks/goal_outcomes.py calls it
    too, so that both score the same goals."""
    from lerobot_limo.evaluation import EvalConfig
    from lerobot_limo.evaluation import evaluate as run_evaluation
    from lerobot_limo.sim.ground_truth import true_elevation_fn

    meta = json.loads((Path(ds.root) / "meta" / "limo.json").read_text())
    gt = {m["name"]: m["ground_truth"] for m in synth["missions"]}
    return run_evaluation(
        ds,
        methods,
        EvalConfig(
            split="test",
            frame_stride=frame_stride,
            device=device,
            seed=seed + 1,
            planner=planner,
            gallery_frames=0,
            progress=progress,
        ),
        elevation_fn=true_elevation_fn(meta, gt),
    )


def evaluate(
    cfg: PaperEffectConfig, seed: int, synth: dict, dataset: dict, trained: dict, folder: Path
) -> dict:
    """Open-loop evaluation of every trained policy and baseline on the held-out missions (paper IV-C)."""
    from lerobot_limo import dataset_schema as schema
    from lerobot_limo.evaluation import Method, policy_method
    from lerobot_limo.evaluation.methods import resolve_methods

    ds = held_out_dataset(dataset["root"])
    methods, recorders, hypotheses = [], {}, {}
    for k, entry in sorted(trained.items()):
        base = policy_method(
            entry["checkpoint"], cfg.device, name=policy_name(k, cfg), label=policy_label(k, cfg)
        )
        methods.append(base)
        if cfg.eval_blind:
            blind = Method(f"{base.name}_blind", BlindPredictor(base.predict), f"{base.label}, blind")
            methods.append(blind)
        if cfg.eval_hypotheses:
            found = hypothesis_methods(entry["checkpoint"], cfg.device, base.name, base.label)
            hypotheses[base.name] = [m.name for m in found]
            methods += found
    for base in resolve_methods(["straight_line", "recorded", "labels", "planner"], None, cfg.device, 5.0):
        methods.append(base)
    for population, iterations in cfg.label_budgets:
        methods.append(replanned_labels_method(ds, population, iterations, seed, cfg.device))
    wrapped = []
    for base in methods:
        recorders[base.name] = ShapeRecorder(base.predict)
        wrapped.append(Method(base.name, recorders[base.name], base.label, base.goal_sources))
    results = held_out_evaluation(
        ds, synth, wrapped, seed, cfg.eval_frame_stride, planner_config(cfg), cfg.device, cfg.progress
    )
    out = {"num_frames": results.num_frames, "goal_sets": {}, "labels": results.method_labels}
    rec = results.records
    for key, gs in results.goal_sets.items():
        in_set = np.isin(rec.source, {"d_tel": [schema.SOURCE_TELEOP]}.get(key, [0, 1]))
        entry = {
            "num_goals": gs.num_goals,
            "num_goals_before_filter": gs.num_goals_before_filter,
            "methods": {},
        }
        line, labels = rec.scores.get("straight_line"), rec.scores.get("labels")
        # The goals a method must detour around: the straight line collides there and the label is scored.
        needs_detour = None if line is None or labels is None else line.scored & line.collided & labels.scored
        label_offset = recorders["labels"].arrays()["lateral_offset_m"] if needs_detour is not None else None
        for name, scores in gs.methods.items():
            s = rec.scores[name]
            chosen = in_set & rec.kept & s.scored
            shape = recorders[name].arrays()
            detours = {}
            if needs_detour is not None and key == "d_aug":
                detours = detour_stats(shape["lateral_offset_m"], label_offset, chosen & needs_detour)
            success = chosen & s.success
            ratio = shape["length_m"][success] / np.maximum(rec.shortest_m[success], 1e-3)
            entry["methods"][name] = (
                {
                    "collision": scores.collision,
                    "success": scores.success,
                    "spl": scores.spl,
                    "n": scores.n,
                    "length_over_geodesic_on_success": float(np.mean(ratio)) if ratio.size else float("nan"),
                    "jitter_cm": 100 * float(np.mean(shape["jitter_m"][chosen])),
                    "heading_error_rad": float(np.mean(shape["heading_error_rad"][chosen])),
                }
                | short_of_goal_stats(shape["length_m"], rec.shortest_m, chosen, s.success, s.collided)
                | detours
            )
        for name, members in hypotheses.items():
            if members and name in entry["methods"]:
                chosen = in_set & rec.kept & rec.scores[members[0]].scored
                best = best_hypothesis_scores([rec.scores[m] for m in members], chosen)
                entry["methods"][f"{name}_hyp_best"] = best
                out["labels"][f"{name}_hyp_best"] = (
                    f"{out['labels'][name]}, best hypothesis per goal (oracle)"
                )
        out["goal_sets"][key] = entry
    (folder / "eval.json").write_text(json.dumps(out, indent=2))
    return out


# ---- 5. closed loop -------------------------------------------------------------------------------------------
CLOSED_LOOP_SEED_BASE = 100_000  # mission worlds use seeds 1000 x seed + i; these never meet them


def closed_loop(cfg: PaperEffectConfig, seed: int, trained: dict, folder: Path) -> dict:
    """Closed-loop episodes of the D_TEL/D_AUG checkpoints and the baselines (paper IV-D's setting)."""
    from lerobot_limo.baselines.configuration_limo_planner import LimoPlannerConfig
    from lerobot_limo.baselines.configuration_limo_straight_line import LimoStraightLineConfig
    from lerobot_limo.baselines.modeling_limo_planner import LimoPlannerPolicy
    from lerobot_limo.baselines.modeling_limo_straight_line import LimoStraightLinePolicy
    from lerobot_limo.envs import LimoNavConfig, rollout
    from lerobot_limo.evaluation.methods import load_policy

    env_cfg = LimoNavConfig(
        difficulty=cfg.difficulty,
        image_height=cfg.backbone.image_size[0],
        image_width=cfg.backbone.image_size[1],
        world_size_m=cfg.closed_loop_world_m,
        cameras=list(cfg.cameras),
        bird_view=False,
    )
    start_seed = CLOSED_LOOP_SEED_BASE + 1000 * seed
    runs = []
    for k in (0, cfg.goals_per_frame) if cfg.closed_loop_d_tel else (cfg.goals_per_frame,):
        if k in trained:
            policy, pre, post = load_policy(trained[k]["checkpoint"], cfg.device)
            runs.append((policy_name(k, cfg), policy, pre, post, cfg.closed_loop_episodes))
    line = LimoStraightLinePolicy(LimoStraightLineConfig(device=cfg.device))
    runs.append(("straight_line", line, None, None, cfg.closed_loop_episodes))
    if cfg.closed_loop_planner_episodes > 0:
        oracle = LimoPlannerPolicy(LimoPlannerConfig(device=cfg.device, planner=planner_config(cfg)))
        runs.append(("planner", oracle, None, None, cfg.closed_loop_planner_episodes))
    out = {"start_seed": start_seed, "methods": {}}
    for name, policy, pre, post, n in runs:
        t0 = time.perf_counter()
        result = rollout(policy, env_cfg, n_episodes=n, seed=start_seed, preprocessor=pre, postprocessor=post)
        summary = {k: v for k, v in result["limo_nav"].items() if k != "per_episode"}
        summary["wall_s"] = round(time.perf_counter() - t0, 1)
        summary["outcomes"] = [e["outcome"] for e in result["limo_nav"]["per_episode"]]
        out["methods"][name] = summary
    (folder / "closed_loop.json").write_text(json.dumps(out, indent=2, default=str))
    return out


# ---- report --------------------------------------------------------------------------------------------------
def spread(values: list[float]) -> dict:
    v = np.asarray([x for x in values if x == x], dtype=np.float64)
    if v.size == 0:
        return {"mean": float("nan"), "std": float("nan"), "min": float("nan"), "max": float("nan"), "n": 0}
    return {
        "mean": float(v.mean()),
        "std": float(v.std(ddof=1)) if v.size > 1 else 0.0,
        "min": float(v.min()),
        "max": float(v.max()),
        "n": int(v.size),
    }


def aggregate(per_seed: dict[int, dict]) -> dict:
    """Mean and spread over seeds of every (goal set, method, metric)."""
    out: dict = {}
    for ev in per_seed.values():
        for key, gs in ev["goal_sets"].items():
            for method, m in gs["methods"].items():
                for metric, value in m.items():
                    out.setdefault(key, {}).setdefault(method, {}).setdefault(metric, []).append(value)
    return {
        key: {method: {metric: spread(v) for metric, v in ms.items()} for method, ms in methods.items()}
        for key, methods in out.items()
    }


def aggregate_closed_loop(per_seed: dict) -> dict:
    """Mean and spread over seeds of each closed-loop method's success, collision and SPL (percent)."""
    out: dict = {}
    for ev in per_seed.values():
        for method, m in ev.get("closed_loop", {}).get("methods", {}).items():
            for metric in ("success_pct", "collision_pct", "spl_pct", "timeout_pct", "n_episodes"):
                out.setdefault(method, {}).setdefault(metric, []).append(m[metric])
    return {method: {metric: spread(v) for metric, v in ms.items()} for method, ms in out.items()}


SPL_MARGIN_POINTS = 10.0  # issue 19: D_AUG-trained at least this many SPL points above D_TEL-trained
CLOSED_LOOP_COLLISION_RATIO = 0.6  # issue 19: D_AUG-trained collides on at most this share of the line's


def hypothesis_checks(ev: dict) -> dict:
    """The paper's ordering for one seed: open loop on D_AUG goals (D_AUG-trained above D_TEL-trained, by
    ``SPL_MARGIN_POINTS`` too; at least the straight line's SPL with fewer collisions) and, where the seed
    has a closed loop, D_AUG-trained colliding on at most ``CLOSED_LOOP_COLLISION_RATIO`` of the straight
    line's episodes with at least its success."""
    aug = ev["goal_sets"]["d_aug"]["methods"]
    d_aug, d_tel, line = aug.get("limo_d_aug"), aug.get("limo_d_tel"), aug.get("straight_line")
    if not (d_aug and line):
        return {}
    checks = {}
    if d_tel:  # not trained with --train_d_tel=false: the other orderings still hold or not
        checks["d_aug_spl_above_d_tel"] = d_aug["spl"] > d_tel["spl"]
        checks[f"d_aug_spl_{SPL_MARGIN_POINTS:.0f}_points_above_d_tel"] = (
            d_aug["spl"] >= d_tel["spl"] + SPL_MARGIN_POINTS
        )
    checks["d_aug_spl_at_least_straight_line"] = d_aug["spl"] >= line["spl"]
    checks["d_aug_fewer_collisions_than_straight_line"] = d_aug["collision"] < line["collision"]
    closed = ev.get("closed_loop", {}).get("methods", {})
    cl_aug, cl_line = closed.get("limo_d_aug"), closed.get("straight_line")
    if cl_aug and cl_line:
        checks[f"closed_loop_d_aug_collisions_at_most_{CLOSED_LOOP_COLLISION_RATIO}x_straight_line"] = (
            cl_aug["collision_pct"] <= CLOSED_LOOP_COLLISION_RATIO * cl_line["collision_pct"]
        )
        checks["closed_loop_d_aug_success_at_least_straight_line"] = (
            cl_aug["success_pct"] >= cl_line["success_pct"]
        )
    return checks


def _cell(stats: dict, metric: str, digits: int = 1) -> str:
    s = stats.get(metric)
    if s is None or s["n"] == 0:
        return "-"
    return f"{s['mean']:.{digits}f} ± {s['std']:.{digits}f}"


def format_report(cfg: PaperEffectConfig, report: dict) -> str:
    agg, labels = report["aggregate"], report["labels"]
    seeds = report["seeds"]
    order = [policy_name(k, cfg) for k in (0, cfg.goals_per_frame)]
    order += [f"{name}_blind" for name in order]
    order += ["straight_line", "recorded", "labels"]
    order += [f"labels_{p}x{i}" for p, i in cfg.label_budgets] + ["planner"]
    lines = [
        "# Paper effect (benchmarks/paper_effect.py)",
        "",
        f"Seeds {seeds}; per seed {cfg.train_missions} training + {cfg.test_missions} held-out synthetic "
        f"missions of {cfg.duration_s:.0f} s in `{cfg.difficulty}` worlds, cameras {'+'.join(cfg.cameras)} at {cfg.camera_rate_hz} Hz, "
        f"{cfg.goals_per_frame} MPPI goals per frame (population {cfg.planner_population}, "
        f"{cfg.planner_iterations} iterations); lerobot-train {cfg.train_steps} steps, batch {cfg.batch_size}, "
        f"peak lr {cfg.learning_rate}, random DINOv2 ({cfg.backbone.backbone_num_layers} layers, width "
        f"{cfg.backbone.backbone_hidden_size}). Mean ± sample std over seeds.",
        "",
        "## Collision % / success % / SPL % (held-out missions, goals the oracle reaches)",
        "",
        "| method | D_TEL goals: Col | Succ | SPL | D_AUG goals: Col | Succ | SPL |",
        "|---|---|---|---|---|---|---|",
    ]
    for method in order:
        if not any(method in agg.get(key, {}) for key in ("d_tel", "d_aug")):
            continue  # not run (e.g. the blind probe, or D_TEL with train_d_tel=false)
        cells = []
        for key in ("d_tel", "d_aug"):
            stats = agg.get(key, {}).get(method)
            cells += (
                ["-"] * 3 if stats is None else [_cell(stats, m) for m in ("collision", "success", "spl")]
            )
        lines.append(f"| {labels.get(method, method)} | " + " | ".join(cells) + " |")
    goals = {
        key: [report["per_seed"][str(s)]["goal_sets"][key]["num_goals"] for s in seeds]
        for key in ("d_tel", "d_aug")
    }
    lines += [
        "",
        f"Goals per seed after the oracle filter: D_TEL {goals['d_tel']}, D_AUG {goals['d_aug']}.",
        "",
    ]
    lines += [
        "## Ablation: SPL % against geometric goals per frame",
        "",
        "| geometric goals / frame | D_TEL goals SPL | D_AUG goals SPL | D_AUG goals Col |",
        "|---|---|---|---|",
    ]
    for k in sorted(cfg.trained_goals):
        name = policy_name(k, cfg)
        tel, aug = agg.get("d_tel", {}).get(name, {}), agg.get("d_aug", {}).get(name, {})
        lines.append(f"| {k} | {_cell(tel, 'spl')} | {_cell(aug, 'spl')} | {_cell(aug, 'collision')} |")
    lines += [
        "",
        "## Path shape (D_AUG goals): length / geodesic distance on successes, jitter, heading error, and the",
        "goals a path neither reaches nor collides on (short of the goal) with its length there",
        "",
        "| method | length / geodesic | jitter (cm, mean xy 2nd difference) | heading error (rad) "
        "| short of the goal % | length / geodesic there (median) |",
        "|---|---|---|---|---|---|",
    ]
    for method in order:
        stats = agg.get("d_aug", {}).get(method)
        if stats is None:
            continue
        short = stats.get("short_of_goal_pct")  # absent from evaluations made before it was recorded
        short_cells = (
            "- | -"
            if short is None
            else (
                f"{_cell(stats, 'short_of_goal_pct')} | {stats['length_over_geodesic_short_of_goal']['mean']:.2f}"
            )
        )
        lines.append(
            f"| {labels.get(method, method)} | {stats['length_over_geodesic_on_success']['mean']:.2f} | "
            f"{stats['jitter_cm']['mean']:.2f} | {stats['heading_error_rad']['mean']:.2f} | {short_cells} |"
        )
    detouring = [
        m
        for m in order
        if m not in ("labels", "straight_line") and "detour_goals" in agg.get("d_aug", {}).get(m, {})
    ]
    if detouring:
        lines += [
            "",
            f"## Detours (D_AUG goals where the straight line collides and the label leaves it by > {DETOUR_M} m)",
            "",
            "| method | goals / seed | to the label's side % | lateral offset / the label's (median) |",
            "|---|---|---|---|",
        ]
        for method in detouring:
            stats = agg["d_aug"][method]
            lines.append(
                f"| {labels.get(method, method)} | {stats['detour_goals']['mean']:.0f} | "
                f"{_cell(stats, 'detour_same_side_pct')} | {_cell(stats, 'detour_offset_ratio', 2)} |"
            )
    hypothesis_rows = []
    for m in order:
        if f"{m}_hyp_best" in agg.get("d_aug", {}):
            alone = [k for k in agg["d_aug"] if re.fullmatch(rf"{re.escape(m)}_hyp\d+", k)]
            hypothesis_rows += [m, *sorted(alone, key=lambda k: int(k.rsplit("hyp", 1)[1])), f"{m}_hyp_best"]
    if hypothesis_rows:
        lines += [
            "",
            "## Path hypotheses (D_AUG goals): the best-scored path, each hypothesis alone, the best per goal",
            "",
            "| method | Col | Succ | SPL |",
            "|---|---|---|---|",
        ]
        for method in hypothesis_rows:
            stats = agg["d_aug"][method]
            cells = [_cell(stats, m) for m in ("collision", "success", "spl")]
            lines.append(f"| {labels.get(method, method)} | " + " | ".join(cells) + " |")
    closed = report.get("closed_loop") or {}
    if closed:
        lines += [
            "",
            f"## Closed loop (limo_nav, `{cfg.difficulty}` worlds of {cfg.closed_loop_world_m:.0f} m, held-out "
            "world seeds)",
            "",
            "| method | episodes / seed | Col % | Succ % | SPL % | timeout % |",
            "|---|---|---|---|---|---|",
        ]
        for method in order:
            stats = closed.get(method)
            if stats is None:
                continue
            cells = [_cell(stats, m) for m in ("collision_pct", "success_pct", "spl_pct", "timeout_pct")]
            n = int(stats["n_episodes"]["mean"])
            lines.append(f"| {labels.get(method, method)} | {n} | " + " | ".join(cells) + " |")
    lines += ["", "## The paper's ordering on D_AUG goals, per seed", ""]
    checks = report["hypothesis"]
    names = list(dict.fromkeys(name for c in checks.values() for name in c))
    if not names:
        lines.append("Not checked: it needs the D_AUG-trained policy and the straight line.")
    else:
        lines += ["| seed | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
        for seed, c in checks.items():
            lines.append(f"| {seed} | " + " | ".join("yes" if c.get(n) else "no" for n in names) + " |")
    lines += ["", "## Stage times (s)", "", "| seed | stage | seconds |", "|---|---|---|"]
    for seed, stages in report["stage_seconds"].items():
        for stage, sec in stages.items():
            lines.append(f"| {seed} | {stage} | {sec:.0f} |")
    return "\n".join(lines) + "\n"


# ---- driver --------------------------------------------------------------------------------------------------
SYNTH_FIELDS = (
    "train_missions",
    "test_missions",
    "duration_s",
    "difficulty",
    "camera_rate_hz",
    "elevation_rate_hz",
    "render_height",
    "render_width",
)


def run_seed(cfg: PaperEffectConfig, seed: int, bar) -> tuple[dict, dict]:
    """Every stage of one seed (each reused when already done); returns its evaluation and stage times."""
    base = Path(cfg.output_dir) / f"seed_{seed}"
    times: dict[str, float] = {}

    # The cameras only when not the default, so that runs from before the option keep their fingerprints.
    cameras = {} if list(cfg.cameras) == ["front"] else {"cameras": list(cfg.cameras)}
    s_synth = Stage(base / "synth", {k: getattr(cfg, k) for k in SYNTH_FIELDS} | {"seed": seed} | cameras)
    synth = run_stage(
        s_synth, lambda f: synthesise(cfg, seed, f) | {"folder": str(f)}, bar, f"seed {seed} synth"
    )
    times["synth"] = synth["seconds"]
    bar.update()

    conv_settings = {
        "upstream": s_synth.fingerprint,
        "goals_per_frame": cfg.goals_per_frame,
        "planner": [cfg.planner_population, cfg.planner_iterations],
        "image": [cfg.backbone.image_size[0], cfg.backbone.image_size[1]],
    } | cameras
    s_conv = Stage(base / "convert", conv_settings)
    conv = run_stage(s_conv, lambda f: convert(cfg, seed, synth["result"], f), bar, f"seed {seed} convert")
    times["convert"] = conv["seconds"]
    bar.update()

    trained = {}
    for k in cfg.trained_goals:
        train_settings = {
            "upstream": s_conv.fingerprint,
            "k": k,
            "steps": cfg.train_steps,
            "batch": cfg.batch_size,
            "lr": cfg.learning_rate,
            "backbone": asdict(cfg.backbone),
        }
        # Only when set, so that runs from before these options keep their fingerprints (and are reused).
        if cfg.train_episodes:
            train_settings["train_episodes"] = cfg.train_episodes
        if cfg.train_flags:
            train_settings["train_flags"] = list(cfg.train_flags)
        s_train = Stage(base / f"train_k{k}", train_settings)
        done = run_stage(
            s_train,
            functools.partial(train, cfg, seed, k, conv["result"]),
            bar,
            f"seed {seed} train k={k}",
        )
        trained[k] = done["result"] | {"fingerprint": s_train.fingerprint}
        times[f"train_k{k}"] = done["seconds"]
        bar.update()

    eval_settings = {
        "trained": {k: v["fingerprint"] for k, v in trained.items()},
        "stride": cfg.eval_frame_stride,
        "planner": [cfg.planner_population, cfg.planner_iterations],
    }
    if cfg.eval_blind:  # only when set: earlier runs' evaluations stay valid
        eval_settings["blind"] = True
    if cfg.eval_hypotheses:
        eval_settings["hypotheses"] = True
    if cfg.eval_label_budgets:
        eval_settings["label_budgets"] = list(cfg.eval_label_budgets)
    s_eval = Stage(base / "eval", eval_settings)
    ev = run_stage(
        s_eval,
        functools.partial(evaluate, cfg, seed, synth["result"], conv["result"], trained),
        bar,
        f"seed {seed} eval",
    )
    times["eval"] = ev["seconds"]
    bar.update()

    result = dict(ev["result"])
    if cfg.closed_loop_episodes > 0:
        cl_settings = {
            "trained": {
                k: trained[k]["fingerprint"]
                for k in (0, cfg.goals_per_frame)
                if k in trained and (k or cfg.closed_loop_d_tel)
            },
            "episodes": [cfg.closed_loop_episodes, cfg.closed_loop_planner_episodes],
            "world_m": cfg.closed_loop_world_m,
            "difficulty": cfg.difficulty,
            "planner": [cfg.planner_population, cfg.planner_iterations],
        }
        s_cl = Stage(base / "closed_loop", cl_settings)
        cl = run_stage(
            s_cl, functools.partial(closed_loop, cfg, seed, trained), bar, f"seed {seed} closed loop"
        )
        times["closed_loop"] = cl["seconds"]
        result["closed_loop"] = cl["result"]
    bar.update()
    return result, times


def run(cfg: PaperEffectConfig) -> dict:
    """All seeds, then the report (report.json, report.md in ``output_dir``)."""
    from tqdm import tqdm

    out = Path(cfg.output_dir)
    out.mkdir(parents=True, exist_ok=True)
    per_seed, stage_seconds, hypothesis = {}, {}, {}
    start = time.perf_counter()
    total = (4 + len(cfg.trained_goals)) * len(cfg.seeds)
    with tqdm(total=total, desc="paper effect", unit="stage", disable=not cfg.progress) as bar:
        for seed in cfg.seeds:
            ev, times = run_seed(cfg, seed, bar)
            per_seed[str(seed)] = ev
            stage_seconds[str(seed)] = times
            hypothesis[str(seed)] = hypothesis_checks(ev)
    report = {
        "config": json.loads(json.dumps(asdict(cfg), default=str)),
        "seeds": cfg.seeds,
        "labels": next(iter(per_seed.values()))["labels"],
        "per_seed": per_seed,
        "aggregate": aggregate(per_seed),
        "closed_loop": aggregate_closed_loop(per_seed),
        "hypothesis": hypothesis,
        "stage_seconds": stage_seconds,
        "total_seconds_this_run": round(time.perf_counter() - start, 1),
        "machine": f"{os.cpu_count()} CPU threads visible, torch {torch.__version__}",
    }
    (out / "report.json").write_text(json.dumps(report, indent=2, default=str))
    (out / "report.md").write_text(format_report(cfg, report))
    return report


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    os.environ.setdefault("SVT_LOG", "1")
    from lerobot_limo.cli.common import parse_config

    cfg = parse_config(PaperEffectConfig, argv, "paper_effect")
    if cfg is None:
        return 1
    try:
        run(cfg)
    except (ValueError, RuntimeError, FileNotFoundError) as err:
        print(f"paper_effect: error: {err}", file=sys.stderr)
        return 1
    print((Path(cfg.output_dir) / "report.md").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
