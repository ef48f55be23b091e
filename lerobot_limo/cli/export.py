"""``limo-export``: a LiMo checkpoint as an ONNX model, checked against PyTorch with ONNX Runtime.

Examples::

    limo-export --policy.path=outputs/limo_d_aug/checkpoints/last/pretrained_model --output=model.onnx
    limo-export --policy.path=<user>/limo --output=model.onnx --quantize_int8=true   # also model.int8.onnx

The model takes ``images`` (B, V, 3, H, W) float32 RGB in [0, 1] at the policy's image size (static,
308 x 476 by default; resize first) and ``goals`` (B, G, 3) [x, y, yaw], any G, and returns ``paths``
(B, G, 50, 3): one image encoding for all goals, the position-embedding interpolation and the image
normalisation baked in. Use it with ``limo-infer --backend=onnx --onnx_path=model.onnx``.
"""

from __future__ import annotations

import logging
import sys
from dataclasses import dataclass, field
from pathlib import Path

from lerobot_limo.cli.common import parse_config
from lerobot_limo.runtime.infer import PolicyArgs


@dataclass
class ExportConfig:
    """``limo-export`` options.

    Args:
        policy: the checkpoint: ``--policy.path=DIR_OR_REPO``.
        output: the .onnx file to write.
        quantize_int8: also write ``<output stem>.int8.onnx`` with int8 dynamic quantisation of the MatMul
            weights (smaller; check its paths against fp32 with benchmarks/inference.py before using it).
        overwrite: replace an existing ``output`` (and, with quantize_int8, ``<stem>.int8.onnx``); only ONNX
            models limo-export wrote are replaced, anything else is refused.
    """

    policy: PolicyArgs = field(default_factory=PolicyArgs)
    output: Path = Path("model.onnx")
    quantize_int8: bool = False
    overwrite: bool = False

    def __post_init__(self):
        if not self.policy.path:
            raise ValueError("give the checkpoint: --policy.path=<pretrained_model folder or hub repo id>")
        if Path(self.output).suffix != ".onnx":
            raise ValueError(f"--output must be a .onnx file, got {self.output}")


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")
    config = parse_config(ExportConfig, argv, "limo-export")
    if config is None:
        return 1
    from lerobot_limo.runtime.backends import CheckpointError, load_policy  # torch: after parsing
    from lerobot_limo.runtime.export import check_output_files, export_onnx, int8_path

    output = Path(config.output)
    try:
        check_output_files([output, *([int8_path(output)] if config.quantize_int8 else [])], config.overwrite)
        policy = load_policy(config.policy.path)
        report = export_onnx(policy, output, quantize_int8=config.quantize_int8)
    except (CheckpointError, FileExistsError, RuntimeError) as err:
        print(f"limo-export: error: {err}", file=sys.stderr)
        return 1
    print(
        f"limo-export: wrote {report.path}; ONNX Runtime = PyTorch within {report.max_abs_error_m:.1e} m "
        f"(goal sets of {', '.join(map(str, report.goal_counts_checked))})"
    )
    if report.quantized_path is not None:
        print(
            f"limo-export: wrote {report.quantized_path} (int8; max path difference {report.quantized_max_abs_error_m:.3f} m)"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
