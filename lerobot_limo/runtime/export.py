"""ONNX export of a LiMo policy: one graph from camera image(s) and a goal set to paths, checked on export.

The graph takes ``images`` (B, V, 3, H, W) float32 RGB in [0, 1] at the policy's ``image_size`` (static:
308 x 476 by default) and ``goals`` (B, G, 3) [x, y, yaw] in the robot frame, G free, and returns
``paths`` (B, G, T, 3). It holds what LimoPolicy does after resizing: the image normalisation, the DINOv2
position embeddings interpolated to the patch grid once at export (torch-hub's bicubic resize with a scale
factor has no static-shape ONNX form, see nn/backbone.py), one image encoding shared by every goal and the
waypoint decoder (paper III; docs/DESIGN.md section 2). Resizing stays outside the graph, as in the
preprocessor, so a caller can resize with whatever it has (OpenCV, the camera driver).
"""

from __future__ import annotations

import logging
import os
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import Tensor, nn

from lerobot_limo.modeling_limo import LimoPolicy
from lerobot_limo.processor_limo import IMAGENET_MEAN, IMAGENET_STD, LimoImageProcessorStep

ONNX_OPSET = 17
INPUT_NAMES = ("images", "goals")
OUTPUT_NAME = "paths"
# Tolerance of the export check against PyTorch (fp32 both sides; paths are metres and radians).
VERIFY_ATOL_M = 1e-3


class LimoExportGraph(nn.Module):
    """LimoNet with the image normalisation and the backbone position embeddings baked in."""

    def __init__(self, policy: LimoPolicy):
        super().__init__()
        config = policy.config
        self.net = policy.model
        self.image_size = tuple(config.image_size)
        positions = self.net.backbone.position_embeddings(self.image_size).detach().clone()
        self.register_buffer("backbone_positions", positions, persistent=False)
        if config.image_normalization == "imagenet":
            mean, std = torch.tensor(IMAGENET_MEAN), torch.tensor(IMAGENET_STD)
        else:
            mean, std = torch.zeros(3), torch.ones(3)
        self.register_buffer("mean", mean.view(1, 1, 3, 1, 1), persistent=False)
        self.register_buffer("std", std.view(1, 1, 3, 1, 1), persistent=False)

    def forward(self, images: Tensor, goals: Tensor) -> Tensor:
        images = (images - self.mean) / self.std
        return self.net.decode(self.net.encode(images, self.backbone_positions), goals)


@dataclass
class ExportReport:
    """What ``export_onnx`` wrote and how closely ONNX Runtime reproduced PyTorch."""

    path: Path
    max_abs_error_m: float
    goal_counts_checked: tuple[int, ...]
    quantized_path: Path | None = None
    quantized_max_abs_error_m: float | None = None


def example_inputs(policy: LimoPolicy, num_goals: int, seed: int = 0) -> tuple[Tensor, Tensor]:
    gen = torch.Generator().manual_seed(seed)
    views = len(policy.config.cameras)
    images = torch.rand(1, views, 3, *policy.config.image_size, generator=gen)
    goals = torch.randn(1, num_goals, 3, generator=gen) * torch.tensor([3.0, 3.0, 1.0])
    return images, goals


def export_onnx(
    policy: LimoPolicy,
    output: str | Path,
    verify_goal_counts: tuple[int, ...] = (1, 10),
    atol_m: float = VERIFY_ATOL_M,
    quantize_int8: bool = False,
) -> ExportReport:
    """Write ``policy`` as an ONNX model at ``output`` and check it with ONNX Runtime against PyTorch on
    random inputs with each goal count of ``verify_goal_counts``; raise if any path differs by more than
    ``atol_m``. With ``quantize_int8`` also write ``<output stem>.int8.onnx`` (dynamic int8 weights of the
    MatMul layers) and report its error (it is not held to ``atol_m``: int8 is judged on its paths)."""
    output = Path(output)
    output.parent.mkdir(parents=True, exist_ok=True)
    # Written beside the target and renamed onto it only once checked: a failed or interrupted export
    # leaves the old model (or nothing) in place, never a half-written or unchecked one.
    staging = output.with_name(f".{output.name}.partial")
    staging_int8 = output.with_name(f".{int8_path(output).name}.partial")
    try:
        report = _export_checked(policy, staging, verify_goal_counts, atol_m, quantize_int8, staging_int8)
        os.replace(staging, output)
        report.path = output
        if quantize_int8:
            os.replace(staging_int8, int8_path(output))
            report.quantized_path = int8_path(output)
    finally:
        for leftover in (staging, staging_int8):
            leftover.unlink(missing_ok=True)
    return report


def _export_checked(
    policy: LimoPolicy,
    output: Path,
    verify_goal_counts: tuple[int, ...],
    atol_m: float,
    quantize_int8: bool,
    int8_output: Path,
) -> ExportReport:
    import onnx

    graph = LimoExportGraph(policy.eval()).eval()
    images, goals = example_inputs(policy, max(2, max(verify_goal_counts)))
    with torch.no_grad(), warnings.catch_warnings():
        # Tracing warns about Python-side checks on shapes; the image size is static, the goal count free.
        warnings.simplefilter("ignore", torch.jit.TracerWarning)
        torch.onnx.export(
            graph,
            (images, goals),
            str(output),
            input_names=list(INPUT_NAMES),
            output_names=[OUTPUT_NAME],
            dynamic_axes={
                "images": {0: "batch"},
                "goals": {0: "batch", 1: "goals"},
                OUTPUT_NAME: {0: "batch", 1: "goals"},
            },
            opset_version=ONNX_OPSET,
            dynamo=False,  # the TorchScript exporter: no onnxscript needed, static image shape
        )
    model = onnx.load(str(output))
    onnx.checker.check_model(model)
    _stamp_metadata(model, policy)
    onnx.save(model, str(output))

    max_error = verify_against_torch(output, policy, verify_goal_counts, atol_m)
    report = ExportReport(output, max_error, tuple(verify_goal_counts))
    if quantize_int8:
        report.quantized_path = quantize_dynamic_int8(output, int8_output)
        report.quantized_max_abs_error_m = verify_against_torch(
            report.quantized_path, policy, verify_goal_counts, atol_m=float("inf")
        )
    return report


def _stamp_metadata(model, policy: LimoPolicy) -> None:
    """Record what a runtime needs to feed the graph (image size, cameras, waypoints) in the model."""
    config = policy.config
    entries = {
        "limo.image_size": f"{config.image_size[0]},{config.image_size[1]}",
        "limo.cameras": ",".join(config.cameras),
        "limo.num_waypoints": str(config.num_waypoints),
        "limo.input": "images (B, V, 3, H, W) RGB in [0, 1] at limo.image_size; goals (B, G, 3) x, y, yaw",
    }
    for key, value in entries.items():
        prop = model.metadata_props.add()
        prop.key, prop.value = key, value


def torch_reference_paths(policy: LimoPolicy, images: Tensor, goals: Tensor) -> Tensor:
    """fp32 PyTorch paths (B, G, T, 3) for images (B, V, 3, H, W) in [0, 1] at ``image_size``, normalised by
    LiMo's own preprocessor step."""
    step = LimoImageProcessorStep(
        image_keys=list(policy.config.image_keys),
        image_size=list(policy.config.image_size),
        normalization=policy.config.image_normalization,
    )
    views = step.observation({key: images[:, v] for v, key in enumerate(policy.config.image_keys)})
    with torch.no_grad():
        return policy.model(torch.stack([views[k] for k in policy.config.image_keys], dim=1), goals)


def verify_against_torch(
    path: str | Path, policy: LimoPolicy, goal_counts: tuple[int, ...], atol_m: float
) -> float:
    """Largest |ONNX - PyTorch| over the paths of random inputs with each goal count; raises past atol_m."""
    session = onnx_session(path, threads=None)
    worst = 0.0
    for num_goals in goal_counts:
        images, goals = example_inputs(policy, num_goals, seed=num_goals + 1)
        expected = torch_reference_paths(policy, images, goals).numpy()
        got = session.run(None, {"images": images.numpy(), "goals": goals.numpy()})[0]
        if got.shape != expected.shape:
            raise RuntimeError(f"the ONNX model at {path} gave paths {got.shape}, PyTorch {expected.shape}")
        worst = max(worst, float(np.abs(got - expected).max()))
    if worst > atol_m:
        raise RuntimeError(
            f"the ONNX model at {path} differs from PyTorch by {worst:.2e} m (tolerance {atol_m:.1e} m)"
        )
    return worst


def int8_path(path: str | Path) -> Path:
    """Where ``--quantize_int8=true`` writes the int8 model of ``path``: ``<stem>.int8.onnx`` beside it."""
    path = Path(path)
    return path.with_name(f"{path.stem}.int8.onnx")


def is_limo_onnx(path: str | Path) -> bool:
    """True when ``path`` is an ONNX model limo-export wrote (it carries the ``limo.image_size`` metadata)."""
    import onnx

    try:
        model = onnx.load(str(path), load_external_data=False)
    except Exception:  # not protobuf, truncated, unreadable: not ours
        return False
    return any(p.key == "limo.image_size" for p in model.metadata_props)


def check_output_files(paths: list[Path], overwrite: bool) -> None:
    """The converters' overwrite rule for limo-export's files: an existing file is replaced only with
    ``--overwrite=true`` and only if it is an ONNX model limo-export wrote; ``FileExistsError`` otherwise."""
    for path in paths:
        if not path.exists() and not path.is_symlink():
            continue
        if not overwrite:
            raise FileExistsError(f"{path} exists; pass --overwrite=true to replace it")
        if not path.is_file() or not is_limo_onnx(path):
            raise FileExistsError(
                f"{path} exists and is not an ONNX model written by limo-export; refusing to replace it with "
                "--overwrite=true: choose another --output or remove it yourself"
            )


def quantize_dynamic_int8(path: str | Path, target: str | Path | None = None) -> Path:
    """``target`` (default `int8_path`): int8 MatMul weights, activations quantised on the fly."""
    from onnxruntime.quantization import QuantType, quantize_dynamic

    path = Path(path)
    target = Path(target) if target is not None else int8_path(path)
    root = logging.getLogger()
    level = root.level
    root.setLevel(logging.ERROR)  # quantize_dynamic logs a generic pre-processing hint on the root logger
    try:
        quantize_dynamic(str(path), str(target), weight_type=QuantType.QInt8, op_types_to_quantize=["MatMul"])
    finally:
        root.setLevel(level)
    return target


def onnx_session(path: str | Path, threads: int | None = None):
    """An ONNX Runtime CPU session on ``path`` (``threads`` intra-op threads; None: ONNX Runtime's choice)."""
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    if threads:
        options.intra_op_num_threads = threads
        options.inter_op_num_threads = 1
    options.log_severity_level = 3  # errors only
    return ort.InferenceSession(str(path), sess_options=options, providers=["CPUExecutionProvider"])
