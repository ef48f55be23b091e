"""Fuzz: bags with bytes flipped or removed never end in an untyped Python error or in silent loss.

For each format (ROS 1, ROS 2 sqlite3, ROS 2 mcap) one small bag is damaged at a fixed, seeded set of offsets
(biased towards the file's start and end, where headers, indexes and summaries live). Each damaged bag is
read the way limo-convert reads it (topic list, pose track, camera intrinsics, the record stream, image and
map decoding). Allowed outcomes: a :class:`MissionError` (one clear line for the user), or a complete read,
or a read that says what it dropped or lost (the reader's log, undecodable images). Never another exception
type, never fewer frames than the bag holds with nothing said. A few damaged bags also go through the CLI.
"""

from __future__ import annotations

import numpy as np
import pytest
from bad_input_testing import FORMATS, convert_args, mapping, small_recording, write_bag, write_yaml

from converters.generic_bags import BagMission
from converters.mission import ImageRecord, MissionError, UndecodableMessage, decode_image
from converters.topic_config import TopicConfig
from lerobot_limo.cli import convert as cli

SEED = 14
OFFSETS_PER_BAG = 16


def _data_file(bag):
    return bag if bag.is_file() else next(f for f in bag.iterdir() if f.suffix in (".db3", ".mcap"))


def _offsets(size: int, rng: np.random.Generator) -> list[int]:
    head = rng.integers(0, min(size, 4096), OFFSETS_PER_BAG // 4)
    tail = rng.integers(max(size - 8192, 0), size, OFFSETS_PER_BAG // 4)
    middle = rng.integers(0, size, OFFSETS_PER_BAG // 2)
    return sorted({int(o) for o in np.concatenate([head, tail, middle])})


def _damaged(raw: bytes, offset: int, mode: str, rng: np.random.Generator) -> bytes:
    out = bytearray(raw)
    if mode == "flip":
        n = int(rng.integers(1, 9))
        out[offset : offset + n] = bytes(b ^ int(rng.integers(1, 256)) for b in out[offset : offset + n])
    else:  # "remove"
        del out[offset : offset + int(rng.integers(1, 65))]
    return bytes(out)


def _read_like_convert(bag, topics) -> tuple[int, bool]:
    """Front frames a conversion would get, and whether anything was reported dropped or lost."""
    mission = BagMission(bag, topics)
    mission.pose_track()
    mission.camera_info("front")
    frames, said = 0, False
    for rec in mission.records(("front",), True):
        if isinstance(rec, ImageRecord):
            try:
                decode_image(rec.payload, (32, 48))
                frames += 1
            except ValueError:
                said = True  # the writer drops and counts it ("undecodable image")
        else:
            try:
                rec.get()
            except UndecodableMessage:
                said = True  # the writer counts the frame's map as unknown
    return frames, said or bool(mission.read_log.counts)


@pytest.mark.parametrize("fmt", FORMATS)
def test_damaged_bags_fail_cleanly_or_say_what_was_lost(tmp_path, fmt):
    rng = np.random.default_rng([SEED, FORMATS.index(fmt)])
    bag = write_bag(tmp_path / "bags", fmt, small_recording(duration_s=2.0, map_hz=1.0))
    topics = TopicConfig.from_dict(mapping(), "fuzz.yaml")
    data = _data_file(bag)
    raw = data.read_bytes()
    frames_in_bag, _ = _read_like_convert(bag, topics)
    assert frames_in_bag == 20
    outcomes = {"error": 0, "complete": 0, "reported": 0}
    for offset in _offsets(len(raw), rng):
        for mode in ("flip", "remove"):
            data.write_bytes(_damaged(raw, offset, mode, rng))
            where = f"{fmt} {mode} at byte {offset}"
            try:
                frames, said = _read_like_convert(bag, topics)
            except MissionError as err:
                assert str(err), where
                outcomes["error"] += 1
                continue
            except Exception as err:  # the contract: never an untyped error
                pytest.fail(f"{where}: {type(err).__name__}: {err}")
            if frames == frames_in_bag and not said:
                outcomes["complete"] += 1
            else:
                assert said, f"{where}: {frames} of {frames_in_bag} frames and nothing said"
                outcomes["reported"] += 1
    data.write_bytes(raw)
    assert outcomes["error"] > 0 and outcomes["complete"] > 0  # the offsets reach both kinds of damage


@pytest.mark.parametrize("fmt", FORMATS)
def test_damaged_bag_through_the_cli(tmp_path, capsys, fmt):
    """Whole conversions of a few damaged bags: exit 1 with one error line, or exit 0 saying any loss."""
    rng = np.random.default_rng([SEED, 100 + FORMATS.index(fmt)])
    bag = write_bag(tmp_path / "bags", fmt, small_recording(duration_s=2.0, map_hz=1.0))
    topics = write_yaml(tmp_path / "topics.yaml", mapping())
    data = _data_file(bag)
    raw = data.read_bytes()
    for k, offset in enumerate(rng.integers(len(raw) // 4, len(raw), 2)):
        data.write_bytes(_damaged(raw, int(offset), ("flip", "remove")[k], rng))
        root = tmp_path / f"ds{k}"
        code = cli.main(convert_args(bag, topics, root, "--source.keep_readable=true"))
        out, err = capsys.readouterr()
        assert code in (0, 1)
        if code == 1:
            assert err.startswith("limo-convert: error: ") and not root.exists()
            continue
        kept = int(out.split("kept ")[1].split(",")[0])
        if kept < 20:
            assert "dropped" in out or "note" in out
