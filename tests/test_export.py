"""limo-export: the ONNX graph equals PyTorch within tolerance for any goal count, the check can fail, and
the command writes a model (and its int8 variant) with one clear line on a bad checkpoint."""

from __future__ import annotations

import numpy as np
import onnx
import pytest
import torch
from limo_policy_helpers import save_tiny_checkpoint, tiny_config

from lerobot_limo.cli import export as export_cli
from lerobot_limo.modeling_limo import LimoPolicy
from lerobot_limo.runtime.export import export_onnx, onnx_session, torch_reference_paths, verify_against_torch


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """A tiny policy with ImageNet normalisation (baked into the graph) and its ONNX export."""
    torch.manual_seed(0)
    policy = LimoPolicy(tiny_config(image_normalization="imagenet")).eval()
    path = tmp_path_factory.mktemp("onnx") / "model.onnx"
    report = export_onnx(policy, path, verify_goal_counts=(1, 4))
    return policy, path, report


def test_onnx_equals_pytorch_for_any_goal_count(exported):
    policy, path, report = exported
    assert report.max_abs_error_m < 1e-4

    model = onnx.load(str(path))
    image_input = next(i for i in model.graph.input if i.name == "images")
    dims = [d.dim_value for d in image_input.type.tensor_type.shape.dim]
    assert dims[1:] == [1, 3, *policy.config.image_size]  # static image size, batch free

    session = onnx_session(path, threads=1)
    gen = torch.Generator().manual_seed(5)
    images = torch.rand(2, 1, 3, *policy.config.image_size, generator=gen)  # a batch of two frames
    goals = torch.randn(2, 7, 3, generator=gen) * 3
    got = session.run(None, {"images": images.numpy(), "goals": goals.numpy()})[0]
    expected = torch_reference_paths(policy, images, goals).numpy()
    assert got.shape == (2, 7, 50, 3)
    np.testing.assert_allclose(got, expected, atol=1e-4, rtol=1e-4)


def test_the_export_check_catches_a_different_model(exported):
    _, path, _ = exported
    torch.manual_seed(1)
    other = LimoPolicy(tiny_config(image_normalization="imagenet")).eval()  # other random weights
    with pytest.raises(RuntimeError, match="differs from PyTorch"):
        verify_against_torch(path, other, (1,), atol_m=1e-3)


def test_limo_export_command_writes_fp32_and_int8(tmp_path, capsys):
    checkpoint = save_tiny_checkpoint(tmp_path / "ckpt")
    output = tmp_path / "out" / "model.onnx"
    argv = [f"--policy.path={checkpoint}", f"--output={output}", "--quantize_int8=true"]
    assert export_cli.main(argv) == 0
    assert output.is_file() and (tmp_path / "out" / "model.int8.onnx").is_file()
    assert "ONNX Runtime = PyTorch within" in capsys.readouterr().out
    assert export_cli.main(argv) == 1  # an existing file is not replaced without --overwrite=true
    assert "exists; pass --overwrite=true" in capsys.readouterr().err


def test_limo_export_bad_checkpoint_is_one_line(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    assert export_cli.main([f"--policy.path={tmp_path / 'empty'}", f"--output={tmp_path / 'm.onnx'}"]) == 1
    err = capsys.readouterr().err
    assert "is not a LiMo checkpoint: no config.json" in err and "Traceback" not in err
    assert not (tmp_path / "m.onnx").exists()
