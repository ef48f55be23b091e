"""``limo-convert``: GrandTour missions or your own ROS1/ROS2 bags -> a LiMo LeRobotDataset.

Examples::

    # one GrandTour mission folder (<mission>_<name>.bag files), or a folder of such folders
    limo-convert --source.type=grandtour_bags --source.path=/data/grandtour --repo_id=me/limo_grandtour \\
        --split_file=configs/grandtour_split.yaml

    # the Hugging Face zarr release (tars extracted or not)
    limo-convert --source.type=grandtour_zarr --source.path=/data/grandtour_zarr/2024-11-02-17-18-32 \\
        --repo_id=me/limo_gt

    # any ROS1 bag / rosbag2 folder, mapped with a topic YAML
    limo-convert --source.type=bags --source.path=my_run.bag --source.topics=my_topics.yaml --repo_id=me/my_run

The dataset is written to ``--root`` (default ``$HF_LEROBOT_HOME/<repo_id>``) through a temporary folder
beside it and moved into place only when complete; ``--overwrite=true`` replaces an existing dataset (never
a folder that is not one). SIGINT, SIGTERM and SIGHUP leave no partial folder and the old dataset in place.
"""

from __future__ import annotations

import logging
import os
import sys

from converters.mission import MissionError
from converters.to_lerobot import ConversionInterrupted, format_summary, push_limo_dataset
from lerobot_limo.cli.common import parse_config
from lerobot_limo.pipeline.convert import ConvertConfig, convert
from lerobot_limo.scaleout.pipeline import convert_scaled


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    os.environ.setdefault("SVT_LOG", "1")  # SVT-AV1 prints its whole configuration for every episode
    cfg = parse_config(ConvertConfig, argv, "limo-convert")
    if cfg is None:
        return 1
    try:
        if cfg.executor.enabled:  # datatrove tasks, one shard per mission (or time window), then one merge
            root, reports = convert_scaled(cfg)
        else:
            root, reports = convert(cfg)
    except (MissionError, OSError, ValueError, RuntimeError) as err:  # OSError: files, permissions, disk
        print(f"limo-convert: error: {err}", file=sys.stderr)
        return 1
    except ConversionInterrupted as err:
        print(f"limo-convert: {err}", file=sys.stderr)
        return 128 + err.signum
    print(format_summary(reports))
    if not root.exists():  # --executor.type=slurm: the submitted jobs write it
        print(f"jobs submitted; the dataset is written to {root} when they finish")
        return 0
    print(f"dataset written to {root}")
    if cfg.push_to_hub:
        push_limo_dataset(root, cfg.repo_id, private=cfg.private)
        print(f"pushed to https://huggingface.co/datasets/{cfg.repo_id}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
