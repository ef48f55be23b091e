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
beside a bird's-eye view. Pictures are named by the image's stem; images sharing a stem (``x.jpeg`` and
``x.png``) get the whole name (``x_jpeg.png``, ``x_png.png``).

The camera model is never stretched: an image whose aspect ratio differs from the model's (more than 1 %)
is centre-cropped to the model's aspect ratio (the largest centred window), the model scaled uniformly onto
the crop; the policy and the pictures see the crop, a note is logged and paths.json records it per image
(``crop``: top, left, height, width). Goals farther than 5.1 m (the 5 s horizon at the robot's top speed,
beyond the training distribution) are planned but flagged: a note in the log and the summary,
``goals_beyond_reach`` in paths.json, ``beyond_reach`` in paths.csv.

``--goals`` is read as typed (JSON, NaN refused as non-finite): limo-infer quotes it for the flag parser.
"""

from __future__ import annotations

import logging
import sys

from lerobot_limo.cli.common import parse_config
from lerobot_limo.runtime.infer import InferConfig, run_inference
from lerobot_limo.runtime.sources import InputError, goals_flag_verbatim


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")
    argv = sys.argv[1:] if argv is None else argv
    config = parse_config(InferConfig, goals_flag_verbatim(argv), "limo-infer")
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
    if summary["num_goals_beyond_reach"]:
        print(
            f"limo-infer: note: {summary['num_goals_beyond_reach']} goal(s) beyond {summary['goal_reach_m']:.1f} m "
            "(outside the training distribution), flagged in paths.json and paths.csv (beyond_reach)"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
