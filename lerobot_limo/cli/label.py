"""``limo-label``: add geometric (MPPI) goal slots to an existing LiMo dataset, writing a new dataset.

A dataset edit, named as LeRobot's ``lerobot-edit-dataset`` names one: ``--repo_id``/``--root`` the dataset
read, ``--new_repo_id``/``--new_root`` the dataset written.

Examples::

    # a dataset converted with limo-convert (it must store observation.elevation, the default)
    limo-label --repo_id=local/limo_demo --root=data/limo_demo \\
        --new_repo_id=local/limo_demo_geo --new_root=data/limo_demo_geo --geometric.goals_per_frame=10

    # from the hub (or $HF_LEROBOT_HOME/<repo_id>), on a GPU, pushing the result
    limo-label --repo_id=me/limo_gt --new_repo_id=me/limo_gt_geo --device=cuda --push_to_hub=true

    # the elevation_mapping_cupy CNN instead of the geometric traversability, exact footprint costs
    limo-label --root=... --new_root=... --planner.traversability_method=cnn \\
        --planner.traversability_weights=/path/weights.dat --planner.mode=exact

Slot 0 (teleop), images and every other column are kept exactly (videos are hard-linked or copied, never
re-encoded); existing geometric slots are replaced by K new ones. The result is written beside the target
in a temporary folder and moved into place when complete; ``--overwrite=true`` replaces an existing one.
"""

from __future__ import annotations

import logging
import sys
from dataclasses import dataclass, field
from pathlib import Path

from lerobot_limo.cli.common import parse_config
from lerobot_limo.planning.config import GeometricLabelConfig, PlannerConfig

logger = logging.getLogger("limo-label")


@dataclass
class LabelConfig:
    """``limo-label`` options.

    Args:
        repo_id: id of the LiMo dataset to label (``user/name``); without ``root`` it is read from
            ``$HF_LEROBOT_HOME/<repo_id>``, downloaded from the hub if absent.
        root: local folder of the dataset to label (then ``repo_id`` is optional: the id recorded in the
            dataset is used).
        new_repo_id: id of the new dataset; default ``<repo_id>_geo<K>``.
        new_root: folder of the new dataset; default ``$HF_LEROBOT_HOME/<new_repo_id>``.
        geometric: goals per frame, seed, goal distribution and frame-validity rules.
        planner: MPPI and traversability parameters (``--planner.mode=fast|exact``,
            ``--planner.traversability_method=geometric|cnn``, ``--planner.traversability_weights=PATH_OR_URL``,
            ``--planner.population_size``, ...).
        device: "cpu" or "cuda" (or "cuda:N").
        batch_size: frames labelled together (their K goals go through one batched plan call).
        link_videos: hard-link the video files instead of copying them (falls back to a copy across
            filesystems); both keep them byte-identical.
        overwrite: replace an existing dataset at the output.
        push_to_hub: upload the result to ``new_repo_id`` with a dataset card.
        private: create the hub repository private.
        progress: show the progress bar.
    """

    repo_id: str | None = None
    root: Path | None = None
    new_repo_id: str | None = None
    new_root: Path | None = None
    geometric: GeometricLabelConfig = field(default_factory=GeometricLabelConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    device: str = "cpu"
    batch_size: int = 16
    link_videos: bool = True
    overwrite: bool = False
    push_to_hub: bool = False
    private: bool = False
    progress: bool = True

    def __post_init__(self):
        if self.root is None and self.repo_id is None:
            raise ValueError("give the dataset to label: --repo_id=<user/name> and/or --root=<folder>")
        if self.geometric.goals_per_frame < 1:
            raise ValueError(
                f"--geometric.goals_per_frame must be >= 1, got {self.geometric.goals_per_frame}"
            )
        if self.batch_size < 1:
            raise ValueError(f"--batch_size must be >= 1, got {self.batch_size}")


def resolve_input_root(cfg: LabelConfig) -> Path:
    """The input dataset folder: --root, else $HF_LEROBOT_HOME/<repo_id>, else downloaded."""
    if cfg.root is not None:
        return Path(cfg.root)
    from lerobot.utils.constants import HF_LEROBOT_HOME

    local = Path(HF_LEROBOT_HOME) / cfg.repo_id
    if (local / "meta" / "info.json").is_file():
        return local
    from huggingface_hub import snapshot_download

    try:
        snapshot_download(cfg.repo_id, repo_type="dataset", local_dir=local)
    except Exception as err:  # offline, missing repo, no access: say which dataset could not be had
        raise FileNotFoundError(
            f"dataset {cfg.repo_id} is neither at {local} nor downloadable from the hub ({type(err).__name__}: "
            f"{err}); pass --root=<folder>"
        ) from None
    return local


def resolve_output(cfg: LabelConfig, input_repo_id: str) -> tuple[Path, str]:
    repo_id = cfg.new_repo_id or f"{input_repo_id}_geo{cfg.geometric.goals_per_frame}"
    if cfg.new_root is not None:
        return Path(cfg.new_root), repo_id
    from lerobot.utils.constants import HF_LEROBOT_HOME

    return Path(HF_LEROBOT_HOME) / repo_id, repo_id


def run(cfg: LabelConfig):
    """Label the dataset; returns the `LabelDatasetReport`."""
    from lerobot_limo.pipeline.label import check_labelable_dataset, label_dataset
    from lerobot_limo.planning.labeller import check_device

    device = check_device(cfg.device)
    input_root = resolve_input_root(cfg)
    source = check_labelable_dataset(input_root)  # fail on a bad input before building the planner
    input_repo_id = cfg.repo_id or source.limo.get("repo_id") or f"local/{input_root.name}"
    output_root, output_repo_id = resolve_output(cfg, input_repo_id)
    labeller = cfg.geometric.make_labeller(cfg.planner, device)
    return label_dataset(
        input_root,
        output_root,
        labeller,
        output_repo_id=output_repo_id,
        overwrite=cfg.overwrite,
        batch_size=cfg.batch_size,
        link_videos=cfg.link_videos,
        show_progress=cfg.progress,
    )


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    cfg = parse_config(LabelConfig, argv, "limo-label")
    if cfg is None:
        return 1
    try:
        report = run(cfg)
    except (FileExistsError, FileNotFoundError, ValueError, RuntimeError) as err:
        print(f"limo-label: error: {err}", file=sys.stderr)
        return 1
    print(report.format())
    if cfg.push_to_hub:
        from converters.to_lerobot import push_limo_dataset

        push_limo_dataset(report.root, report.repo_id, private=cfg.private)
        print(f"pushed to https://huggingface.co/datasets/{report.repo_id}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
