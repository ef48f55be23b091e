"""``limo-eval``: success, SPL and collisions of a LiMo checkpoint and the baselines on held-out episodes.

The paper's table II (section IV-C) on a LiMo dataset that stores ``observation.elevation``: D_TEL goals
(the teleop slots) and D_AUG goals (teleop and geometric slots) of the chosen episodes, goals limited to
those the geometric planner reaches on the ground-truth maps. See `lerobot_limo.evaluation.core` for how
the ground-truth maps and every metric are made.

Examples::

    limo-eval --root=data/limo_synth --split=test --policy.path=outputs/limo/checkpoints/last/pretrained_model
    limo-eval --repo_id=me/limo_grandtour --episodes='[3, 4]' --policy.path=me/limo_d_aug \\
        --methods=policy,straight_line,recorded,planner --device=cuda --output_dir=outputs/eval
    limo-eval --root=data/limo_synth --split=test --methods=straight_line,planner   # baselines only

Writes ``output_dir``/results.json (``{"d_tel": {METHOD: {"collision", "success", "spl", "n"}}, "d_aug":
...}``, percentages), results.md (the table), success_spl_vs_distance.png and gallery.png.
"""

from __future__ import annotations

import logging
import sys
from dataclasses import dataclass, field
from pathlib import Path

from lerobot_limo.cli.common import parse_config
from lerobot_limo.planning.config import PlannerConfig

logger = logging.getLogger("limo-eval")


@dataclass
class EvalPolicyPath:
    """The checkpoint of the ``policy`` method.

    Args:
        path: a LiMo pretrained_model folder (config.json, model.safetensors and the processor files) or
            a hub repo id.
    """

    path: str | None = None


@dataclass
class LimoEvalConfig:
    """``limo-eval`` options.

    Args:
        repo_id: dataset id; read from ``root`` or ``$HF_LEROBOT_HOME/<repo_id>`` (the hub if absent).
        root: local folder of the dataset.
        episodes: episode indices to evaluate, e.g. ``'[3, 4]'``.
        split: or a split recorded in the dataset's meta/limo.json, e.g. ``test`` (neither: every episode).
        methods: comma list (or ``[a,b]``) among policy, straight_line, recorded, planner, labels; default
            all four of the paper's (policy only when ``--policy.path`` is given).
        policy: ``--policy.path``: the LiMo checkpoint (folder or hub repo id).
        output_dir: where results.json, results.md and the plots go.
        overwrite: replace an earlier limo-eval output in ``output_dir``.
        batch_size: frames per batch (each frame's goal slots are decoded together).
        num_workers: DataLoader worker processes decoding frames.
        device: "cpu" or "cuda" (maps, oracle planner, policy, metrics).
        seed: oracle planner seed (the results are deterministic for a seed).
        frame_stride: evaluate every n-th frame of each episode.
        gallery_frames: frames drawn in gallery.png.
        planner: oracle planner and ground-truth map parameters (``--planner.population_size``,
            ``--planner.num_iterations``, ``--planner.traversability_method``, ...; released defaults).
        video_backend: video decoder, "torchcodec" or "pyav" (default: torchcodec where it loads, see
            lerobot_limo/video_backend.py).
        progress: show the progress bar.
    """

    repo_id: str | None = None
    root: Path | None = None
    episodes: list[int] | None = None
    split: str | None = None
    methods: str | None = None
    policy: EvalPolicyPath = field(default_factory=EvalPolicyPath)
    output_dir: Path = Path("outputs/eval")
    overwrite: bool = False
    batch_size: int = 8
    num_workers: int = 0
    device: str = "cpu"
    seed: int = 0
    frame_stride: int = 1
    gallery_frames: int = 4
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    video_backend: str | None = None
    progress: bool = True

    def __post_init__(self):
        if self.repo_id is None and self.root is None:
            raise ValueError("give the dataset: --root=<folder> and/or --repo_id=<user/name>")
        if self.batch_size < 1:
            raise ValueError(f"--batch_size must be >= 1, got {self.batch_size}")
        if self.frame_stride < 1:
            raise ValueError(f"--frame_stride must be >= 1, got {self.frame_stride}")
        if self.episodes is not None and self.split is not None:
            raise ValueError("give --episodes or --split, not both")


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    cfg = parse_config(LimoEvalConfig, argv, "limo-eval")
    if cfg is None:
        return 1
    from lerobot_limo.evaluation.run import run_limo_eval

    try:
        files, table = run_limo_eval(cfg)
    except (FileExistsError, FileNotFoundError, ValueError, RuntimeError) as err:
        print(f"limo-eval: error: {err}", file=sys.stderr)
        return 1
    print(table)
    print("\n" + ", ".join(str(p) for p in files.values()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
