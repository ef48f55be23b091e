"""Which checkpoint ``--policy.path`` names, checked before anything loads it.

Every command that loads a LiMo checkpoint (limo-infer, limo-export, limo-eval) resolves the path here: a
lerobot-train checkpoint folder becomes its ``pretrained_model`` folder, and a config.json whose ``type`` is
not ``limo`` is refused in one line ("not a LiMo checkpoint (type: act)") instead of LeRobot's list of
fields the LiMo config does not know.
"""

from __future__ import annotations

import json
from pathlib import Path

LIMO_TYPE = "limo"
CONFIG_FILE = "config.json"


class CheckpointError(ValueError):
    """``--policy.path`` does not name a readable LiMo checkpoint."""


def _hub_config(repo_id: str) -> Path | None:
    """The hub checkpoint's config.json (cached or downloaded), or None when it cannot be fetched: then the
    loader's own error (offline, no such repo) is the one to report."""
    try:
        from huggingface_hub import hf_hub_download

        return Path(hf_hub_download(repo_id, CONFIG_FILE))
    except Exception:  # offline, unknown repo, invalid id: the loader reports it
        return None


def checkpoint_type(config_file: Path, path: str) -> str | None:
    """The ``type`` recorded in a checkpoint's config.json (None when it names none)."""
    try:
        doc = json.loads(config_file.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as err:
        reason = getattr(err, "strerror", None) or str(err).splitlines()[0]
        raise CheckpointError(
            f"--policy.path={path}: {config_file} is not readable JSON ({reason})"
        ) from None
    if not isinstance(doc, dict):
        raise CheckpointError(f"--policy.path={path}: {config_file} is not a policy config (a JSON object)")
    kind = doc.get("type")
    return None if kind is None else str(kind)


def resolve_checkpoint(path: str | Path) -> str:
    """The pretrained_model folder (or hub repo id) of ``path``, after checking it holds a LiMo config.

    Raises `CheckpointError`: a local path without config.json, unreadable JSON, or another policy type.
    """
    text = str(path)
    folder = Path(text)
    if folder.exists():
        if folder.is_dir() and (folder / "pretrained_model" / CONFIG_FILE).is_file():
            folder = folder / "pretrained_model"  # a lerobot-train checkpoint folder
        config_file = folder / CONFIG_FILE
        if not config_file.is_file():
            raise CheckpointError(
                f"--policy.path={text} is not a LiMo checkpoint: no {CONFIG_FILE} in it (expected a "
                "pretrained_model folder written by lerobot-train, limo-import-official or save_pretrained)"
            )
        resolved = str(folder)
    else:
        config_file = _hub_config(text)
        resolved = text
        if config_file is None:
            return resolved
    kind = checkpoint_type(config_file, text)
    if kind != LIMO_TYPE:
        raise CheckpointError(
            f"--policy.path={text} is not a LiMo checkpoint (type: {kind or 'none given'}); expected a "
            f'config.json with "type": "{LIMO_TYPE}"'
        )
    return resolved
