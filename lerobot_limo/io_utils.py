"""Small file-system helpers shared by every writer: JSON of numpy values, atomic replacement, and the rule
for what an ``--overwrite=true`` flag may delete.

The rule (see the README's bad-input contract): a command replaces a folder only if it is empty or holds
what that kind of command writes (a LeRobot dataset, a demo or evaluation output it made itself); anything
else is refused with an error naming the folder. Replacement goes through a staging folder beside the
target, renamed onto it only when complete, so an interrupted run never leaves a half-written target.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Iterable
from pathlib import Path

import numpy as np

LIMO_META_FILE = "meta/limo.json"
LIMO_FRAMES_FILE = "meta/limo_frames.parquet"  # per frame: episode, source time and image index
LEROBOT_INFO_FILE = "meta/info.json"


def json_default(value):
    """``json.dumps(default=...)`` for numpy scalars and arrays and for paths."""
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating):
        return float(value)
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"cannot write {type(value).__name__} as JSON")


def write_json(path: str | Path, data, indent: int | None = 2) -> None:
    """Write JSON through a temporary file renamed onto ``path`` (readers never see half a file)."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(data, indent=indent, default=json_default))
    os.replace(tmp, path)


def check_overwritable(folder: str | Path, marker_files: Iterable[str] = (LEROBOT_INFO_FILE,)) -> None:
    """Raise ``FileExistsError`` unless ``folder`` may be replaced by ``--overwrite=true``.

    Allowed: a missing or empty folder, or one holding any of ``marker_files`` (relative paths; by default a
    LeRobot dataset's ``meta/info.json``). A file, or a folder with anything else in it, is refused.
    """
    folder = Path(folder)
    if not folder.exists():
        return
    if not folder.is_dir():
        raise FileExistsError(
            f"{folder} is a file, not a folder this command wrote; refusing to overwrite it"
        )
    if not any(folder.iterdir()):
        return
    markers = list(marker_files)
    if any((folder / m).is_file() for m in markers):
        return
    raise FileExistsError(
        f"{folder} exists and does not look like output of this command (none of {markers} in it); "
        "refusing to delete it with --overwrite=true: choose another folder or remove it yourself"
    )


def replace_folder(staging: str | Path, target: str | Path) -> None:
    """Move the complete ``staging`` folder onto ``target``; an old ``target`` is removed only afterwards.

    The old target is first renamed aside, so at every instant either the old or the new folder is in place.
    """
    staging, target = Path(staging), Path(target)
    if target.exists():
        old = target.with_name(f".{target.name}.old")
        if old.exists():
            shutil.rmtree(old)
        os.replace(target, old)
        os.replace(staging, target)
        shutil.rmtree(old)
    else:
        target.parent.mkdir(parents=True, exist_ok=True)
        os.replace(staging, target)
