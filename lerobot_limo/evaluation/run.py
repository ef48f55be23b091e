"""The whole ``limo-eval`` run as one library call: open the dataset, evaluate, write the output folder."""

from __future__ import annotations

import shutil
from pathlib import Path

from lerobot_limo.evaluation.core import EvalConfig, evaluate
from lerobot_limo.evaluation.dataset import EvaluationSetError, limo_metadata
from lerobot_limo.evaluation.methods import DEFAULT_METHODS, parse_method_list
from lerobot_limo.evaluation.projection import cameras_from_limo_metadata
from lerobot_limo.evaluation.report import format_table, write_results
from lerobot_limo.io_utils import check_overwritable, replace_folder
from lerobot_limo.video_backend import video_backend as default_video_backend

RESULTS_FILE = "results.json"


def open_dataset(repo_id: str | None, root: str | Path | None, video_backend: str | None = None):
    """A ``LeRobotDataset`` from ``root`` (or ``$HF_LEROBOT_HOME/<repo_id>``, or the hub); one-line errors."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    if root is not None and not (Path(root) / "meta" / "info.json").is_file():
        raise EvaluationSetError(f"{root}: not a LeRobot dataset (no meta/info.json)")
    repo = repo_id or f"local/{Path(root).name}"
    try:
        return LeRobotDataset(repo, root=root, video_backend=video_backend or default_video_backend())
    except Exception as err:  # offline, missing repo, unreadable files: say which dataset
        raise EvaluationSetError(f"dataset {repo_id or root} could not be opened ({_reason(err)})") from err


def _first_line(err: BaseException) -> str:
    text = str(err).strip()
    return text.splitlines()[0] if text else type(err).__name__


def _reason(err: BaseException) -> str:
    """The first line of ``err`` and of the innermost error it was raised from (the Hugging Face
    datasets loader says only "An error occurred while generating the dataset"; its cause names the file)."""
    inner, seen = err, {id(err)}
    while (nxt := inner.__cause__ or inner.__context__) is not None and id(nxt) not in seen:
        seen.add(id(nxt))
        inner = nxt
    outer = _first_line(err)
    return outer if inner is err else f"{outer}: {_first_line(inner)}"


def run_limo_eval(cfg) -> tuple[dict[str, Path], str]:
    """Run ``limo-eval`` for a `lerobot_limo.cli.eval.LimoEvalConfig`; returns the files written and the
    table. The output is written to a staging folder and moved onto ``output_dir`` when complete."""
    out = Path(cfg.output_dir)
    occupied = out.is_file() or (out.is_dir() and any(out.iterdir()))
    if occupied:
        if not cfg.overwrite:
            raise FileExistsError(f"{out} exists; pass --overwrite=true to replace it")
        check_overwritable(out, marker_files=(RESULTS_FILE,))
    if cfg.methods is None:
        methods = list(DEFAULT_METHODS) if cfg.policy.path else [m for m in DEFAULT_METHODS if m != "policy"]
    else:
        methods = parse_method_list(cfg.methods)
    dataset = open_dataset(cfg.repo_id, cfg.root, cfg.video_backend)
    config = EvalConfig(
        episodes=cfg.episodes,
        split=cfg.split,
        frame_stride=cfg.frame_stride,
        batch_size=cfg.batch_size,
        num_workers=cfg.num_workers,
        device=cfg.device,
        seed=cfg.seed,
        planner=cfg.planner,
        gallery_frames=cfg.gallery_frames,
        progress=cfg.progress,
    )
    results = evaluate(dataset, methods, config, policy_path=cfg.policy.path)
    camera = dataset.meta.camera_keys[0].rsplit(".", 1)[-1]
    cameras = cameras_from_limo_metadata(limo_metadata(dataset), camera)
    staging = out.with_name(f".{out.name}.partial")
    if staging.exists():
        shutil.rmtree(staging)
    write_results(results, staging, cameras=cameras, gallery_title=f"limo-eval: {dataset.repo_id}")
    replace_folder(staging, out)
    files = {name: out / name for name in sorted(p.name for p in out.iterdir())}
    return files, format_table(results)
