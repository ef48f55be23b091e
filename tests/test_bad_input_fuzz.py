"""Fuzz test of the newer commands' bad-input contract (README "Bad-input contract"): random damage to
checkpoints, goal strings, image folders and datasets, run through limo-infer, limo-export and limo-eval.

Each run must end in one of two ways: exit 0 with its outputs written (a correct result), or exit 1 with
exactly one line ``<command>: error: ...`` and no traceback. A fixed seed keeps the damage reproducible.
"""

from __future__ import annotations

import json
import re
import shutil

import cv2
import numpy as np
import pytest
from bad_input_testing import convert_args, mapping, write_bag, write_yaml
from limo_policy_helpers import save_tiny_checkpoint

from lerobot_limo.cli import convert as convert_cli
from lerobot_limo.cli import eval as eval_cli
from lerobot_limo.cli import export as export_cli
from lerobot_limo.cli import infer

SEED = 20
VALID_GOALS = ["[[4,1,0],[3,-2,0.5]]", '{"a.png": [[2, 0, 0]], "b.png": [1, 1, 0.2]}', "[3, 0, 0]"]
GOAL_CHARS = list("[]{},:.-+eE0123456789 \"'aNnIfy")


def _check_contract(code, err: str, command: str, outputs_exist: bool) -> str:
    """Assert the contract; returns "ok" or the error line."""
    assert "Traceback" not in err, err[-3000:]
    if code == 0:
        assert outputs_exist, f"{command} exited 0 without its outputs"
        return "ok"
    assert code == 1, (code, err[-2000:])
    lines = [line for line in re.split(r"[\r\n]+", err) if line.strip()]
    errors = [line for line in lines if line.startswith(f"{command}: error: ")]
    assert len(errors) == 1 and lines[-1] == errors[0], err[-2000:]  # progress bars may come before it
    return errors[0]


def _damage_bytes(rng, raw: bytes) -> bytes:
    kind = rng.integers(4)
    if kind == 0 or len(raw) < 4:
        return raw[: int(rng.integers(0, max(1, len(raw))))]  # truncated
    data = bytearray(raw)
    if kind == 1:
        for pos in rng.integers(0, len(data), size=int(rng.integers(1, 16))):
            data[pos] = int(rng.integers(256))  # flipped bytes
        return bytes(data)
    if kind == 2:
        start = int(rng.integers(0, len(data)))
        data[start : start + int(rng.integers(1, 64))] = bytes(int(rng.integers(1, 64)))  # a zeroed run
        return bytes(data)
    return bytes(rng.integers(0, 256, size=len(data), dtype=np.uint8))  # all noise


def _damage_config(rng, doc: dict) -> dict:
    doc = json.loads(json.dumps(doc))
    key = sorted(doc)[int(rng.integers(len(doc)))]
    choice = rng.integers(5)
    if choice == 0:
        doc.pop(key)
    elif choice == 1:
        doc[key] = None
    elif choice == 2:
        doc[key] = "nonsense"
    elif choice == 3:
        doc[key] = -7
    else:
        doc["type"] = ["act", "diffusion", "", "LIMO", 3][int(rng.integers(5))]
    return doc


@pytest.fixture(scope="module")
def material(tmp_path_factory):
    base = tmp_path_factory.mktemp("fuzz")
    checkpoint = save_tiny_checkpoint(base / "pretrained_model")
    images = base / "images"
    images.mkdir()
    rng = np.random.default_rng(0)
    for name in ("a.png", "b.png"):
        cv2.imwrite(str(images / name), rng.integers(0, 256, (60, 90, 3), dtype=np.uint8))
    bag = write_bag(base / "bags", "ros1")
    topics = write_yaml(base / "topics.yaml", mapping())
    dataset = base / "dataset"
    assert convert_cli.main(convert_args(bag, topics, dataset)) == 0
    return {"base": base, "checkpoint": checkpoint, "images": images, "dataset": dataset}


def _infer(capsys, checkpoint, images, goals, out, *more):
    code = infer.main(
        [
            f"--policy.path={checkpoint}",
            f"--images={images}",
            f"--goals={goals}",
            f"--output_dir={out}",
            "--pictures=false",
            *more,
        ]
    )
    return code, capsys.readouterr().err


def test_fuzz_goal_strings(material, tmp_path, capsys):
    rng = np.random.default_rng(SEED)
    outcomes = []
    for trial in range(16):
        text = list(VALID_GOALS[trial % len(VALID_GOALS)])
        for _ in range(int(rng.integers(1, 4))):
            op, pos = rng.integers(3), int(rng.integers(len(text)))
            if op == 0 and len(text) > 1:
                del text[pos]
            elif op == 1:
                text.insert(pos, GOAL_CHARS[int(rng.integers(len(GOAL_CHARS)))])
            else:
                text[pos] = GOAL_CHARS[int(rng.integers(len(GOAL_CHARS)))]
        out = tmp_path / f"goals_{trial}"
        code, err = _infer(capsys, material["checkpoint"], material["images"], "".join(text), out)
        outcomes.append(_check_contract(code, err, "limo-infer", (out / "paths.json").is_file()))
    assert "ok" in outcomes and len(set(outcomes)) > 2, outcomes  # both answers, several distinct errors


def test_fuzz_image_folders(material, tmp_path, capsys):
    rng = np.random.default_rng(SEED + 1)
    good = [(material["images"] / n).read_bytes() for n in ("a.png", "b.png")]
    jpeg = cv2.imencode(".jpg", np.zeros((40, 60, 3), np.uint8))[1].tobytes()
    outcomes = []
    for trial in range(8):
        folder = tmp_path / f"images_{trial}"
        folder.mkdir()
        for k in range(int(rng.integers(1, 4))):
            suffix = [".png", ".jpg", ".jpeg", ".PNG", ".bmp"][int(rng.integers(5))]
            raw = [good[0], good[1], jpeg][int(rng.integers(3))]
            (folder / f"img{k % 2}{suffix}").write_bytes(
                _damage_bytes(rng, raw) if rng.random() < 0.7 else raw
            )
        if rng.random() < 0.3:
            (folder / "dir.png").mkdir()  # a folder named like an image
        out = tmp_path / f"images_out_{trial}"
        code, err = _infer(capsys, material["checkpoint"], folder, "[2,0,0]", out)
        outcomes.append(_check_contract(code, err, "limo-infer", (out / "paths.json").is_file()))
    assert "ok" in outcomes and len(set(outcomes)) > 1, outcomes


def _damaged_checkpoint(rng, source, target):
    shutil.copytree(source, target)
    files = sorted(p for p in target.iterdir() if p.is_file())
    victim = files[int(rng.integers(len(files)))]
    if victim.name == "config.json" and rng.random() < 0.6:
        victim.write_text(json.dumps(_damage_config(rng, json.loads(victim.read_text()))))
    elif rng.random() < 0.15:
        victim.unlink()
    else:
        victim.write_bytes(_damage_bytes(rng, victim.read_bytes()))
    return target


def test_fuzz_checkpoints(material, tmp_path, capsys):
    rng = np.random.default_rng(SEED + 2)
    outcomes = []
    for trial in range(10):
        checkpoint = _damaged_checkpoint(rng, material["checkpoint"], tmp_path / f"ckpt_{trial}")
        out = tmp_path / f"ckpt_out_{trial}"
        code, err = _infer(capsys, checkpoint, material["images"], "[2,0,0]", out)
        outcomes.append(_check_contract(code, err, "limo-infer", (out / "paths.json").is_file()))
    assert len(set(outcomes)) > 2, outcomes
    for trial in range(2):  # limo-export loads the same way; it is slower, so fewer trials
        checkpoint = _damaged_checkpoint(rng, material["checkpoint"], tmp_path / f"ckpt_export_{trial}")
        onnx = tmp_path / f"model_{trial}.onnx"
        code = export_cli.main([f"--policy.path={checkpoint}", f"--output={onnx}"])
        _check_contract(code, capsys.readouterr().err, "limo-export", onnx.is_file())
        assert not list(tmp_path.glob(".*.partial"))


def test_fuzz_datasets(material, tmp_path, capsys):
    rng = np.random.default_rng(SEED + 3)
    source = material["dataset"]
    outcomes = []
    for trial in range(3):  # each limo-eval run opens a LeRobotDataset (seconds): few trials
        dataset = tmp_path / f"dataset_{trial}"
        shutil.copytree(source, dataset)
        files = sorted(p for p in dataset.rglob("*") if p.is_file())
        victim = files[int(rng.integers(len(files)))]
        if rng.random() < 0.2:
            victim.unlink()
        else:
            victim.write_bytes(_damage_bytes(rng, victim.read_bytes()))
        out = tmp_path / f"eval_{trial}"
        code = eval_cli.main(
            [f"--root={dataset}", f"--output_dir={out}", "--methods=straight_line", "--progress=false"]
        )
        err = capsys.readouterr().err
        outcomes.append(_check_contract(code, err, "limo-eval", (out / "results.json").is_file()))
    assert len(set(outcomes)) > 1, outcomes
