"""limo-import-official: the reference checkpoint layout maps onto LimoPolicy, and the imported policy
computes what the reference network computes.

The reference network is re-implemented here independently, in the torch-hub DINOv2 layout the released
weights use (fused qkv, ls1/ls2 layer scales, scale-factor position interpolation) and with torch's own
nn.TransformerDecoder, and fed random weights with exactly the keys and shapes of the released file
(tests/data/official_limo_state_dict.json).
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
import torch
from lerobot.policies.factory import make_pre_post_processors
from safetensors.torch import save_file
from torch import nn
from torch.nn import functional as F

from lerobot_limo.cli.import_official import main as import_main
from lerobot_limo.cli.import_official import reference_policy_config
from lerobot_limo.modeling_limo import LimoPolicy
from lerobot_limo.nn.reference_checkpoint import (
    CheckpointMismatchError,
    check_reference_state_dict,
    expected_reference_shapes,
    policy_to_reference_state_dict,
)

SHAPES_FILE = Path(__file__).resolve().parent / "data" / "official_limo_state_dict.json"
DIM, HEADS, BLOCKS, GRID = 384, 6, 12, 37


@pytest.fixture(scope="module")
def reference_shapes() -> dict[str, tuple[int, ...]]:
    return {k: tuple(v) for k, v in json.loads(SHAPES_FILE.read_text()).items()}


def random_reference_state(shapes, seed: int = 0, side_cameras: bool = False) -> dict[str, torch.Tensor]:
    gen = torch.Generator().manual_seed(seed)
    shapes = dict(shapes)
    if side_cameras:
        shapes["view_embed.weight"] = (3, DIM)
    state = {}
    for key, shape in shapes.items():
        noise = torch.randn(shape, generator=gen)
        if re.search(r"norm\d?\.weight$", key):
            state[key] = 1 + 0.1 * noise
        elif key.endswith("gamma"):
            state[key] = 0.1 + 0.05 * noise
        elif key.endswith(("embed.weight", "pos_embed", "cls_token")):
            state[key] = 0.5 * noise
        else:
            state[key] = 0.05 * noise
    return state


def reference_patch_tokens(sd: dict[str, torch.Tensor], images: torch.Tensor) -> torch.Tensor:
    """torch-hub DINOv2 forward_features(...)["x_norm_patchtokens"], written out."""
    p = "backbone."
    x = F.conv2d(images, sd[p + "patch_embed.proj.weight"], sd[p + "patch_embed.proj.bias"], stride=14)
    batch, _, h, w = x.shape
    x = torch.cat([sd[p + "cls_token"].expand(batch, -1, -1), x.flatten(2).transpose(1, 2)], dim=1)
    pos = sd[p + "pos_embed"]
    grid = pos[:, 1:].reshape(1, GRID, GRID, DIM).permute(0, 3, 1, 2)
    grid = F.interpolate(
        grid, scale_factor=((h + 0.1) / GRID, (w + 0.1) / GRID), mode="bicubic", antialias=False
    )
    x = x + torch.cat([pos[:, :1], grid.permute(0, 2, 3, 1).reshape(1, h * w, DIM)], dim=1)
    tokens = x.shape[1]
    for i in range(BLOCKS):
        b = f"{p}blocks.{i}."
        y = F.layer_norm(x, (DIM,), sd[b + "norm1.weight"], sd[b + "norm1.bias"], eps=1e-6)
        qkv = F.linear(y, sd[b + "attn.qkv.weight"], sd[b + "attn.qkv.bias"])
        q, k, v = qkv.reshape(batch, tokens, 3, HEADS, DIM // HEADS).permute(2, 0, 3, 1, 4)
        attention = ((q * (DIM // HEADS) ** -0.5) @ k.transpose(-2, -1)).softmax(dim=-1)
        y = (attention @ v).transpose(1, 2).reshape(batch, tokens, DIM)
        x = x + sd[b + "ls1.gamma"] * F.linear(y, sd[b + "attn.proj.weight"], sd[b + "attn.proj.bias"])
        y = F.layer_norm(x, (DIM,), sd[b + "norm2.weight"], sd[b + "norm2.bias"], eps=1e-6)
        y = F.linear(
            F.gelu(F.linear(y, sd[b + "mlp.fc1.weight"], sd[b + "mlp.fc1.bias"])),
            sd[b + "mlp.fc2.weight"],
            sd[b + "mlp.fc2.bias"],
        )
        x = x + sd[b + "ls2.gamma"] * y
    x = F.layer_norm(x, (DIM,), sd[p + "norm.weight"], sd[p + "norm.bias"], eps=1e-6)
    return x[:, 1:]


def reference_memory(sd: dict[str, torch.Tensor], views: list[torch.Tensor]) -> torch.Tensor:
    """The reference decoder memory: per view patch tokens + row/col (+ view) embeddings, concatenated."""
    pos = (sd["row_embed.weight"][:, None] + sd["col_embed.weight"][None]).reshape(-1, DIM)
    memory = []
    for view_id, images in enumerate(views):
        tokens = reference_patch_tokens(sd, images) + pos
        if "view_embed.weight" in sd:
            tokens = tokens + sd["view_embed.weight"][view_id]
        memory.append(tokens)
    return torch.cat(memory, dim=1)


def reference_decode(sd: dict[str, torch.Tensor], memory: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
    """The reference LimoNet head for one goal per frame: memory (B, N, D), goal (B, 3) -> (B, 50, 3)."""
    decoder = nn.TransformerDecoder(nn.TransformerDecoderLayer(DIM, HEADS, 1536, batch_first=True), 4).eval()
    decoder.load_state_dict({k[len("decoder.") :]: v for k, v in sd.items() if k.startswith("decoder.")})
    queries = (
        sd["time_embed.weight"][None] + F.linear(goal, sd["goal_proj.weight"], sd["goal_proj.bias"])[:, None]
    )
    out = decoder(tgt=queries, memory=memory)
    return F.linear(out, sd["out_proj.weight"], sd["out_proj.bias"])


@pytest.fixture(scope="module")
def default_policy_state():
    return LimoPolicy(reference_policy_config({})).state_dict()


def _import(tmp_path: Path, state: dict[str, torch.Tensor], name: str = "ref") -> Path:
    checkpoint = tmp_path / f"{name}.safetensors"
    save_file(state, str(checkpoint))
    output_dir = tmp_path / f"{name}_pretrained_model"
    import_main([f"--checkpoint={checkpoint}", f"--output_dir={output_dir}"])
    return output_dir


def test_mapping_covers_exactly_the_released_layout(reference_shapes, default_policy_state):
    expected = expected_reference_shapes(default_policy_state)
    assert len(reference_shapes) == 254
    assert expected == reference_shapes


@pytest.mark.parametrize("side_cameras", [False, True])
def test_imported_policy_equals_reference_network(tmp_path, reference_shapes, side_cameras):
    state = random_reference_state(reference_shapes, seed=1, side_cameras=side_cameras)
    output_dir = _import(tmp_path, state)
    assert {"config.json", "model.safetensors", "README.md"} <= {p.name for p in output_dir.iterdir()}
    policy = LimoPolicy.from_pretrained(output_dir)
    assert policy.config.image_normalization == "none" and policy.config.image_size == (308, 476)
    cameras = ("front", "left", "right") if side_cameras else ("front",)
    assert policy.config.cameras == cameras
    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(output_dir))

    gen = torch.Generator().manual_seed(2)
    views = [torch.rand(1, 3, 308, 476, generator=gen) for _ in cameras]  # reference input: [0, 1], 308 x 476
    goals = torch.tensor([[3.0, 0.5, 0.2], [1.5, -2.0, -1.0]])
    observation = {f"observation.images.{cam}": view[0] for cam, view in zip(cameras, views, strict=True)}
    paths = post(policy.select_action(pre({**observation, "observation.goal": goals})))
    assert paths.shape == (1, 2, 50, 3)
    with torch.no_grad():
        # The reference runs one goal per forward pass; its image encoding does not depend on the goal.
        memory = reference_memory(state, views)
        for g in range(len(goals)):
            expected = reference_decode(state, memory, goals[g : g + 1])
            torch.testing.assert_close(paths[:, g], expected, atol=2e-4, rtol=1e-4)

    # Round trip: the policy's weights in the reference layout are the checkpoint's, bit for bit.
    back = policy_to_reference_state_dict(policy.state_dict())
    assert back.keys() == state.keys()
    for key, tensor in state.items():
        assert torch.equal(back[key], tensor), key


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda sd: sd.pop("backbone.blocks.3.ls1.gamma"), r"missing keys: backbone\.blocks\.3\.ls1\.gamma"),
        (
            lambda sd: sd.update({"backbone.blocks.12.norm1.weight": torch.ones(384)}),
            r"unknown keys: backbone\.blocks\.12",
        ),
        (lambda sd: sd.update({"head.weight": torch.ones(3)}), r"unknown keys: head\.weight"),
        (
            lambda sd: sd.update({"row_embed.weight": torch.ones(20, 384)}),
            r"row_embed\.weight: \(20, 384\) \(expected \(22, 384\)\)",
        ),
        (
            lambda sd: sd.update({"backbone.blocks.0.attn.qkv.weight": torch.ones(384, 384)}),
            r"attn\.qkv\.weight: \(384, 384\)",
        ),
    ],
)
def test_bad_checkpoints_are_refused(reference_shapes, default_policy_state, edit, message):
    state = {k: torch.empty(v) for k, v in reference_shapes.items()}
    edit(state)
    with pytest.raises(CheckpointMismatchError, match=message):
        check_reference_state_dict(state, default_policy_state, source="bad.safetensors")


def test_cli_refuses_bad_files(tmp_path, reference_shapes, capsys):
    def refused(argv, pattern):
        # The command exits 1 with one "limo-import-official: error: ..." line naming the problem.
        assert import_main(argv) == 1
        err = capsys.readouterr().err
        assert err.startswith("limo-import-official: error: ") and re.search(pattern, err), err

    garbage = tmp_path / "garbage.safetensors"
    garbage.write_bytes(b"not a safetensors file")
    refused([f"--checkpoint={garbage}", f"--output_dir={tmp_path / 'out1'}"], "not a readable safetensors")
    wrong = {k: torch.zeros(v) for k, v in reference_shapes.items() if not k.startswith("decoder.layers.3.")}
    save_file(wrong, str(tmp_path / "three_layers.safetensors"))
    refused(
        [f"--checkpoint={tmp_path / 'three_layers.safetensors'}", f"--output_dir={tmp_path / 'out2'}"],
        r"three_layers\.safetensors.*missing keys: decoder\.layers\.3",
    )
    assert not (tmp_path / "out2").exists()  # nothing written for a refused checkpoint
    (tmp_path / "busy").mkdir()
    (tmp_path / "busy" / "keep.txt").write_text("user data")
    refused([f"--checkpoint={garbage}", f"--output_dir={tmp_path / 'busy'}"], "overwrite")
    assert (tmp_path / "busy" / "keep.txt").read_text() == "user data"
    refused(
        [f"--checkpoint={tmp_path / 'missing.safetensors'}", f"--output_dir={tmp_path / 'out3'}"],
        "missing.safetensors",
    )
