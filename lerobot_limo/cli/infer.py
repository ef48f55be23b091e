"""``limo-infer``: run a LiMo checkpoint on camera images and goals; write the paths and pictures of them.

Examples::

    limo-infer --policy.path=outputs/limo_d_aug/checkpoints/last/pretrained_model --images=frames/ \\
        --goals='[[4,1,0],[3,-2,0.5]]' --output_dir=outputs/infer
    limo-infer --policy.path=<user>/limo --images=mission.bag --topic=/boxi/hdr/front/image_raw/compressed \\
        --goals=goals.csv --stride=10 --policy.use_amp=true --output_dir=outputs/infer_bag
    limo-infer ... --backend=onnx --onnx_path=model.onnx          # ONNX Runtime (see limo-export)
    limo-infer ... --camera.model=pinhole --camera.K=[600,600,320,240] --camera.rpy_deg=[0,10,0]

Writes ``paths.json`` and ``paths.csv`` (paths (G, 50, 3) [x, y, yaw] in the robot frame at the image time,
metres and radians, 0.1 s apart) and ``pictures/<image>.png``: the paths projected into the camera image
through its camera model (the bag's CameraInfo, ``--camera.*`` flags, or the GrandTour front fisheye)
beside a bird's-eye view.
"""

from __future__ import annotations

import logging
import sys

from lerobot_limo.cli.common import parse_config
from lerobot_limo.runtime.infer import InferConfig, run_inference
from lerobot_limo.runtime.sources import InputError


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")
    config = parse_config(InferConfig, argv, "limo-infer")
    if config is None:
        return 1
    import torch  # after parsing: --help need not load torch

    from lerobot_limo.runtime.backends import CheckpointError

    if config.threads:
        torch.set_num_threads(config.threads)  # the command's choice; the library never sets threads
    try:
        summary = run_inference(config)
    except (InputError, CheckpointError, FileExistsError) as err:
        print(f"limo-infer: error: {err}", file=sys.stderr)
        return 1
    print(
        f"limo-infer: {summary['num_images']} image(s) planned with {summary['backend']}"
        f"{' (use_amp)' if summary['use_amp'] else ''}, median {summary['median_ms_per_image']:.0f} ms per image; "
        f"wrote {config.output_dir}/paths.json, paths.csv{', pictures/' if config.pictures else ''}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
