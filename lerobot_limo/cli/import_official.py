"""limo-import-official: the released LiMo reference weights -> a LeRobot pretrained_model folder.

    limo-import-official --output_dir=outputs/limo_official
    limo-import-official --checkpoint=path/to/limo_trained_on_D_aug.safetensors --output_dir=... \\
        --push_to_hub=true --repo_id=<user>/limo-d-aug

The folder holds config.json, model.safetensors, the pre/post-processor pipelines and a model card, and
loads with ``LimoPolicy.from_pretrained`` and ``make_pre_post_processors(..., pretrained_path=...)``. The
imported policy reproduces the reference network: RGB in [0, 1] without mean/std normalisation, resized to
308 x 476, torch-hub position-embedding interpolation. The side-camera checkpoint (with ``view_embed``) is
recognised and imported with cameras front, left and right.
"""

from __future__ import annotations

import logging
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from lerobot_limo.cli.common import parse_config

if TYPE_CHECKING:
    import torch

OFFICIAL_REPO_ID = "yv1es/less-is-more"
OFFICIAL_FILENAME = "limo_trained_on_D_aug.safetensors"


@dataclass
class ImportOfficialConfig:
    """Args:
    checkpoint: A local .safetensors file, or a hub model repo id holding ``filename``.
    filename: File to fetch when ``checkpoint`` is a hub repo id.
    revision: Hub revision of ``checkpoint`` (branch, tag or commit).
    output_dir: Where to write the pretrained_model folder (must not exist, or be empty, unless overwrite).
    overwrite: Replace the files of an existing output_dir.
    push_to_hub: Also upload the folder to the hub as ``repo_id``.
    repo_id: Hub model repo to push to (required with push_to_hub).
    private: Create the hub repo as private.
    """

    checkpoint: str = OFFICIAL_REPO_ID
    filename: str = OFFICIAL_FILENAME
    revision: str | None = None
    output_dir: Path = Path("outputs/limo_official/pretrained_model")
    overwrite: bool = False
    push_to_hub: bool = False
    repo_id: str | None = None
    private: bool = False


def resolve_checkpoint(cfg: ImportOfficialConfig) -> Path:
    local = Path(cfg.checkpoint).expanduser()
    if local.is_file():
        return local
    if local.suffix == ".safetensors" or local.exists():
        raise FileNotFoundError(f"--checkpoint={cfg.checkpoint}: not a .safetensors file")
    from huggingface_hub import hf_hub_download

    logging.info("Fetching %s from the hub repo %s", cfg.filename, cfg.checkpoint)
    return Path(hf_hub_download(repo_id=cfg.checkpoint, filename=cfg.filename, revision=cfg.revision))


def load_reference_state_dict(path: Path) -> dict[str, torch.Tensor]:
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    try:
        return load_file(str(path))
    except (SafetensorError, OSError) as error:
        raise ValueError(f"{path} is not a readable safetensors checkpoint: {error}") from error


def reference_policy_config(reference_state: dict[str, torch.Tensor]):
    """The LimoConfig of the reference network: paper architecture, reference preprocessing, and the
    camera layout found in the checkpoint (``view_embed`` = the side-camera model)."""
    from lerobot.configs import FeatureType, PolicyFeature

    from lerobot_limo.configuration_limo import LimoConfig

    cameras = ("front", "left", "right") if "view_embed.weight" in reference_state else ("front",)
    config = LimoConfig(
        cameras=cameras,
        image_normalization="none",  # the reference feeds RGB in [0, 1] as is
        pretrained_backbone="",  # the backbone weights are part of the checkpoint
        device="cpu",
    )
    config.input_features = {
        key: PolicyFeature(type=FeatureType.VISUAL, shape=(3, *config.image_size))
        for key in config.image_keys
    }
    config.input_features["observation.goal"] = PolicyFeature(type=FeatureType.STATE, shape=(3,))
    config.output_features = {
        "action": PolicyFeature(type=FeatureType.ACTION, shape=(config.num_waypoints, 3)),
    }
    return config


def import_official(cfg: ImportOfficialConfig) -> Path:
    """Convert the checkpoint and write the pretrained_model folder; returns its path."""
    from lerobot_limo.modeling_limo import LimoPolicy, limo_model_card, weights_loaded_afterwards
    from lerobot_limo.nn.reference_checkpoint import reference_to_policy_state_dict
    from lerobot_limo.processor_limo import make_limo_pre_post_processors

    output_dir = Path(cfg.output_dir)
    if output_dir.exists() and any(output_dir.iterdir()) and not cfg.overwrite:
        raise FileExistsError(f"--output_dir={output_dir} is not empty; pass --overwrite=true to replace it")
    if cfg.push_to_hub and not cfg.repo_id:
        raise ValueError("--push_to_hub=true needs --repo_id=<user>/<name>")

    path = resolve_checkpoint(cfg)
    reference_state = load_reference_state_dict(path)
    config = reference_policy_config(reference_state)
    config.repo_id = cfg.repo_id
    with weights_loaded_afterwards():  # the release's backbone weights are loaded below: keep it frozen
        policy = LimoPolicy(config)
    mapped = reference_to_policy_state_dict(reference_state, policy.state_dict(), source=str(path))
    policy.load_state_dict(mapped, strict=True)
    policy.eval()

    output_dir.mkdir(parents=True, exist_ok=True)
    policy.save_pretrained(output_dir)
    preprocessor, postprocessor = make_limo_pre_post_processors(config)
    preprocessor.save_pretrained(output_dir)
    postprocessor.save_pretrained(output_dir)
    origin = f"Weights imported with `limo-import-official` from the LiMo authors' release ({path.name}"
    if not Path(cfg.checkpoint).is_file():
        origin += f", hub repo `{cfg.checkpoint}`"
    origin += ")"
    if "d_aug" in path.name.lower():
        origin += ", trained by the authors on D_AUG (teleoperation + geometric goals) of GrandTour"
    origin += "."
    card = limo_model_card(config, policy.parameter_counts(), repo_id=cfg.repo_id, origin=origin)
    card.save(str(output_dir / "README.md"))
    logging.info("Wrote the LiMo policy (%s) to %s", ", ".join(config.cameras), output_dir)

    if cfg.push_to_hub:
        from huggingface_hub import HfApi

        api = HfApi()
        repo_id = api.create_repo(repo_id=cfg.repo_id, private=cfg.private, exist_ok=True).repo_id
        info = api.upload_folder(
            repo_id=repo_id,
            folder_path=output_dir,
            commit_message=f"LiMo reference weights imported from {path.name}",
        )
        logging.info("Pushed to %s", info.repo_url.url)
    return output_dir


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(message)s")
    cfg = parse_config(ImportOfficialConfig, argv, "limo-import-official")
    if cfg is None:
        return 1
    try:
        output_dir = import_official(cfg)
    except (FileExistsError, FileNotFoundError, KeyError, ValueError, RuntimeError) as err:
        print(f"limo-import-official: error: {err}", file=sys.stderr)
        return 1
    print(f"LiMo pretrained_model folder: {output_dir}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
