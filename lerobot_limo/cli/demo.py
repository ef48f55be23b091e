"""``limo-demo``: LiMo's key idea end to end, offline, on synthetic GrandTour-format missions.

A little teleoperation data, multiplied by planner labels: synthesise missions, convert them with teleop
and geometric (MPPI) goal slots, train two LiMo policies with ``lerobot-train`` (D_TEL and D_AUG), evaluate
both on held-out missions beside the baselines, and draw held-out frames. The stages are
`lerobot_limo.pipeline.demo.run_demo`; this module parses the flags (``--help``) and calls it.

Everything goes to ``--output_dir`` (report.md, report.json, demo_frames.png, the dataset, the runs).

Examples::

    limo-demo                                    # defaults, about 10 minutes on a 2-core CPU
    limo-demo --output_dir=outputs/demo --overwrite=true --device=cuda --train_steps=2000
    limo-demo --missions=2 --duration_s=10 --train_steps=4   # a smoke run

The result is a smoke-scale demonstration (random backbone, minutes of CPU training, four short synthetic
missions), not a reproduction of the paper's numbers: the report says so.
"""

from __future__ import annotations

import logging
import os
import sys

from lerobot_limo.cli.common import parse_config
from lerobot_limo.pipeline.demo import DemoConfig, run_demo


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    os.environ.setdefault("SVT_LOG", "1")  # SVT-AV1 prints its whole configuration for every episode
    cfg = parse_config(DemoConfig, argv, "limo-demo")
    if cfg is None:
        return 1
    try:
        run_demo(cfg)
    except (FileExistsError, ValueError, RuntimeError) as err:
        print(f"limo-demo: error: {err}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
