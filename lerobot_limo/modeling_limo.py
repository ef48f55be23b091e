"""LiMo policy: LimoPolicy (the LeRobot interface) and LimoNet (the network of the paper).

A frame's images are encoded once; every goal slot of the frame is decoded against the same image tokens,
whose cross-attention keys and values are also projected once per frame (see nn/decoder.py). Paths are
(G, num_waypoints, 3) [x, y, yaw] in the robot frame at the image time, metres and radians, raw units.

Output shapes of ``select_action`` / ``predict_action_chunk``: one goal per frame, whatever its layout
((3,) or (1, 3) before the preprocessor, (B, 3) or (B, 1, 3) after it), gives (B, T, 3); a goal set of
G > 1 goals gives (B, G, T, 3). ``predict_goal_set`` always returns (B, G, T, 3). With LeRobot's
``--policy.use_amp=true`` inference runs under bfloat16 autocast on CPU (bf16, else fp16, on CUDA) and
still returns float32 paths.
"""

from __future__ import annotations

import contextlib
import copy
import logging
from contextvars import ContextVar

import torch
from huggingface_hub import ModelCard, ModelCardData
from lerobot.policies.pretrained import PreTrainedPolicy
from torch import Tensor, nn

from lerobot_limo import processor_limo  # noqa: F401  (the steps a saved checkpoint's processors name)
from lerobot_limo.configuration_limo import LimoConfig
from lerobot_limo.cpu_features import cpu_bf16_allowed
from lerobot_limo.dataset_schema import (
    ACTION_KEY,
    ELEVATION_KEY,
    GOAL_KEY,
    GOAL_SOURCE_KEY,
    SOURCE_GEOMETRIC,
    SOURCE_NAMES,
)
from lerobot_limo.metrics import lateral_offsets
from lerobot_limo.nn.backbone import Dinov2PatchEncoder
from lerobot_limo.nn.decoder import WaypointDecoder
from lerobot_limo.se2 import straight_line_path

logger = logging.getLogger(__name__)


@contextlib.contextmanager
def weights_loaded_afterwards():
    """Build LimoPolicy objects whose weights are loaded right after (a checkpoint, the authors' release):
    an empty ``pretrained_backbone`` then does not mean a random backbone, so it stays frozen."""
    token = _LOADING_CHECKPOINT.set(True)
    try:
        yield
    finally:
        _LOADING_CHECKPOINT.reset(token)


# True while from_pretrained builds the policy: its backbone weights then come from the checkpoint.
_LOADING_CHECKPOINT: ContextVar[bool] = ContextVar("limo_loading_checkpoint", default=False)

MODEL_CARD_TEMPLATE = """---
{{ card_data }}
---

# LiMo: goal-conditioned visual local planner

This is a [LiMo](https://arxiv.org/abs/2601.17815) ("Less Is More: Scalable Visual Navigation from Limited
Data") policy for [LeRobot](https://github.com/huggingface/lerobot), packaged by lerobot-limo (the
`lerobot_policy_limo` distribution, a LeRobot policy plugin). From one RGB image and a goal pose it
predicts a {{ num_waypoints }}-waypoint path towards the goal, as a local planner for a legged or wheeled
robot.
{% if origin %}
{{ origin }}
{% endif %}
## Inputs and outputs

| key | shape | meaning |
|---|---|---|
{% for camera in cameras %}| `observation.images.{{ camera }}` | (3, H, W) | RGB in [0, 1] (uint8 accepted), resized to {{ image_size[0] }} x {{ image_size[1] }} by the preprocessor; normalisation: {{ image_normalization }} |
{% endfor %}| `observation.goal` | (3,) or (G, 3) | goal(s) [x, y, yaw] in the robot frame at the image time: x forward, y left, yaw counter-clockwise; metres, radians |
| output path | (50, 3) for one goal, (G, 50, 3) for G > 1 goals, per frame | waypoints [x, y, yaw], same frame and units, 0.1 s apart (5 s) |

Paths are in raw units (no action normalisation). A set of goals costs little more than one: the image is
encoded once and every goal is decoded against the same tokens.

## Model

A frozen DINOv2 encoder ({{ backbone }}; LayerNorms trainable), learned row and column position embeddings{% if cameras|length > 1 %},
a view embedding per camera{% endif %}, goal-conditioned waypoint queries, a {{ n_decoder_layers }}-layer
transformer decoder and a shared linear head{% if num_path_hypotheses > 1 %} proposing {{ num_path_hypotheses }} paths per
goal with a score each (trained winner-takes-all; the best-scored path is returned){% endif %} ({{ total_params }} parameters, {{ trainable_params }} trainable).
Trained goal sources: {{ train_goal_sources }}.
{% if training %}
Training: {{ training.steps }} steps, batch size {{ training.batch_size }}, {{ training.optimizer }}
(peak lr {{ training.lr }}), one-cycle schedule{% if dataset_repo_id %}, on
[{{ dataset_repo_id }}](https://huggingface.co/datasets/{{ dataset_repo_id }}){% endif %}.
{% endif %}
## How to run

```python
import torch
import lerobot_policy_limo  # registers LiMo with LeRobot (policy type, processor steps)
from lerobot.policies.factory import make_pre_post_processors
from lerobot_limo.modeling_limo import LimoPolicy

policy = LimoPolicy.from_pretrained("{{ repo_id }}")
preprocess, postprocess = make_pre_post_processors(policy.config, pretrained_path="{{ repo_id }}")
observation = {
{% for camera in cameras %}    "observation.images.{{ camera }}": image_{{ camera }},  # (3, H, W) float in [0, 1] or uint8
{% endfor %}    "observation.goal": torch.tensor([[3.0, 0.5, 0.0], [2.0, -1.0, -0.5]]),  # (G, 3) or (3,)
}
paths = postprocess(policy.select_action(preprocess(observation)))  # (1, G, 50, 3); one goal: (1, 50, 3)
```

Fine-tune it (with lerobot-limo installed, no extra flag needed) with
`lerobot-train --policy.path={{ repo_id }} --dataset.repo_id=<a LiMo dataset>`.

## Citation

```bibtex
@article{inglin2026limo,
  title   = {Less Is More: Scalable Visual Navigation from Limited Data},
  author  = {Inglin and Frey and Chen and Hutter},
  journal = {arXiv preprint arXiv:2601.17815},
  year    = {2026}
}
```
"""


def limo_model_card(
    config: LimoConfig,
    parameter_counts: tuple[int, int],
    repo_id: str | None = None,
    dataset_repo_id: str | None = None,
    training: dict | None = None,
    origin: str | None = None,
    license: str | None = None,
    tags: list[str] | None = None,
) -> ModelCard:
    """The hub model card of a LiMo checkpoint: what it is, inputs/outputs with units, how to run it."""
    card_data = ModelCardData(
        license=license or "apache-2.0",
        library_name="lerobot",
        pipeline_tag="robotics",
        tags=sorted(set(tags or []) | {"robotics", "lerobot", "limo", "navigation", "visual-navigation"}),
        model_name="limo",
        datasets=dataset_repo_id,
    )
    total, trainable = parameter_counts
    return ModelCard.from_template(
        card_data,
        template_str=MODEL_CARD_TEMPLATE,
        repo_id=repo_id or "<user>/<limo-checkpoint>",
        dataset_repo_id=dataset_repo_id,
        training=training,
        origin=origin,
        cameras=list(config.cameras),
        image_size=list(config.image_size),
        image_normalization="ImageNet mean/std" if config.image_normalization == "imagenet" else "none",
        num_waypoints=config.num_waypoints,
        n_decoder_layers=config.n_decoder_layers,
        num_path_hypotheses=config.num_path_hypotheses,
        backbone=(
            "ViT-S/14"
            if (config.backbone_hidden_size, config.backbone_num_layers, config.backbone_patch_size)
            == (384, 12, 14)
            else f"{config.backbone_num_layers} blocks of width {config.backbone_hidden_size}, "
            f"patch {config.backbone_patch_size}"
        ),
        train_goal_sources=", ".join(config.train_goal_sources),
        total_params=f"{total / 1e6:.2f} M",
        trainable_params=f"{trainable / 1e6:.2f} M",
    )


def smooth_time_embedding_(weight: Tensor) -> Tensor:
    """Initialise the learned waypoint-time embedding ``(T, D)`` with sinusoids of time, in place.

    The embedding stays learned (paper III-D; a checkpoint overwrites it). With nn.Embedding's independent
    N(0, 1) rows, neighbouring waypoints start with unrelated queries and a briefly trained decoder keeps
    part of that noise as waypoint jitter. Sinusoids with geometrically spaced frequencies, from 1/8 cycle
    to T/4 cycles over the horizon (half the Nyquist rate, so every waypoint is still told apart), make
    neighbouring queries similar from the first step; their RMS is 1, as N(0, 1)'s. Measured in
    benchmarks/RESULTS.md ("path length").
    """
    steps, dim = weight.shape
    pairs = (dim + 1) // 2
    t = torch.arange(steps, dtype=torch.float64)[:, None] / max(steps - 1, 1)
    low, high = 0.125, max(steps / 4, 0.25)
    cycles = low * (high / low) ** (torch.arange(pairs, dtype=torch.float64)[None] / max(pairs - 1, 1))
    angle = 2 * torch.pi * t * cycles
    table = (2**0.5) * torch.cat([torch.sin(angle), torch.cos(angle)], dim=1)[:, :dim]
    with torch.no_grad():
        weight.copy_(table.to(weight.dtype))
    return weight


class ObstacleMapHead(nn.Module):
    """Decoder memory (B, N, D) -> obstacle logits (B, rows, cols) of a coarse grid ahead of the robot.

    One learned query per grid cell attends to the image tokens (`LimoConfig.obstacle_map_loss_weight`);
    a training aid only, the paths never read it.
    """

    def __init__(self, dim: int, num_heads: int, grid: tuple[int, int]):
        super().__init__()
        self.grid = grid
        self.queries = nn.Parameter(torch.randn(grid[0] * grid[1], dim) * 0.02)
        self.attention = nn.MultiheadAttention(dim, num_heads, batch_first=True)
        self.norm = nn.LayerNorm(dim)
        self.logit = nn.Linear(dim, 1)

    def forward(self, memory: Tensor) -> Tensor:
        queries = self.queries[None].expand(memory.shape[0], -1, -1)
        features, _ = self.attention(queries, memory, memory, need_weights=False)
        return self.logit(self.norm(queries + features)).squeeze(-1).unflatten(1, self.grid)


def select_hypothesis(values: Tensor, index: Tensor) -> Tensor:
    """Per goal slot one hypothesis of ``values`` (B, S, K, ...) by ``index`` (B, S) -> (B, S, ...); with one
    hypothesis (the paper's head) simply that one, no gather."""
    if values.shape[2] == 1:
        return values[:, :, 0]
    trailing = values.shape[3:]
    index = index.reshape(*index.shape, 1, *(1,) * len(trailing)).expand(*index.shape, 1, *trailing)
    return values.gather(2, index)[:, :, 0]


class LimoNet(nn.Module):
    """Images (B, V, 3, H, W) + goals (B, G, 3) -> paths (B, G, T, 3).

    Encoder: DINOv2 patch tokens + learned row and column embeddings (+ a view embedding with several
    cameras), all views concatenated as the decoder memory. Queries: a learned embedding per waypoint
    index plus the projected goal. Decoder: post-norm transformer layers; head: one shared Linear(D, 3),
    added to the straight-line path towards the goal with ``path_prior="straight_line"``.
    """

    def __init__(self, config: LimoConfig):
        super().__init__()
        dim = config.backbone_hidden_size
        grid_h, grid_w = config.patch_grid
        self.backbone = Dinov2PatchEncoder(config)
        self._freeze_backbone(config)
        self.row_embed = nn.Embedding(grid_h, dim)
        self.col_embed = nn.Embedding(grid_w, dim)
        self.view_embed = nn.Embedding(len(config.cameras), dim) if len(config.cameras) > 1 else None
        self.goal_proj = nn.Linear(3, dim)
        self.time_embed = nn.Embedding(config.num_waypoints, dim)
        smooth_time_embedding_(self.time_embed.weight)
        self.decoder = WaypointDecoder(
            config.n_decoder_layers, dim, config.n_heads, config.dim_feedforward, config.dropout
        )
        self.num_hypotheses = config.num_path_hypotheses
        # K = 1 keeps the reference layout (one Linear(D, 3)); K > 1: K paths per query and a score each.
        self.out_proj = nn.Linear(dim, 3 * self.num_hypotheses)
        self.hypothesis_score = nn.Linear(dim, self.num_hypotheses) if self.num_hypotheses > 1 else None
        self.obstacle_head = (
            ObstacleMapHead(dim, config.n_heads, config.obstacle_map_grid[:2])
            if config.obstacle_map_loss_weight > 0
            else None
        )
        self.num_waypoints = config.num_waypoints
        self.prior_max_length_m = (
            config.path_prior_max_length_m if config.path_prior == "straight_line" else None
        )

    def _freeze_backbone(self, config: LimoConfig) -> None:
        if not config.freeze_backbone:
            return
        self.backbone.requires_grad_(False)
        if config.train_backbone_layer_norms:
            for module in self.backbone.modules():
                if isinstance(module, nn.LayerNorm):
                    module.requires_grad_(True)

    def encode(self, images: Tensor, backbone_positions: Tensor | None = None) -> Tensor:
        """Images (B, V, 3, H, W) -> decoder memory (B, V * N, D), N = patch tokens per view.

        ``backbone_positions``: the DINOv2 position embeddings for this image size, precomputed (export).
        """
        batch, views = images.shape[:2]
        # All views through the shared encoder at once.
        tokens = self.backbone(images.flatten(0, 1), backbone_positions)
        position = (self.row_embed.weight[:, None, :] + self.col_embed.weight[None, :, :]).flatten(0, 1)
        if position.shape[0] != tokens.shape[1]:
            raise ValueError(
                f"the backbone gave {tokens.shape[1]} patch tokens but the position embeddings cover "
                f"{self.row_embed.num_embeddings} x {self.col_embed.num_embeddings}: image size mismatch"
            )
        tokens = (tokens + position).unflatten(0, (batch, views))
        if self.view_embed is not None:
            tokens = tokens + self.view_embed.weight[:views, None, :]
        return tokens.flatten(1, 2)

    def decode_hypotheses(self, memory: Tensor, goals: Tensor) -> tuple[Tensor, Tensor | None]:
        """Memory (B, N, D) of each frame + its goals (B, G, 3) -> every hypothesis' path (B, G, K, T, 3)
        and their scores (B, G, K) (logits; None with one hypothesis)."""
        queries = self.time_embed.weight[None, None] + self.goal_proj(goals)[:, :, None]
        features = self.decoder(queries, self.decoder.project_memory(memory))  # (B, G, T, D)
        paths = self.out_proj(features).unflatten(-1, (self.num_hypotheses, 3)).transpose(-3, -2)
        if self.prior_max_length_m is not None:  # LimoConfig.path_prior: the head gives the offset
            prior = straight_line_path(goals, self.num_waypoints, self.prior_max_length_m)
            paths = paths + prior[:, :, None].to(paths.dtype)
        # A path's score reads all of its waypoint features: the mean over the path.
        scores = None if self.hypothesis_score is None else self.hypothesis_score(features.mean(dim=-2))
        return paths, scores

    def decode(self, memory: Tensor, goals: Tensor) -> Tensor:
        """Memory (B, N, D) of each frame + its goals (B, G, 3) -> paths (B, G, T, 3): the best-scored
        hypothesis with several."""
        paths, scores = self.decode_hypotheses(memory, goals)
        return paths[:, :, 0] if scores is None else select_hypothesis(paths, scores.argmax(dim=-1))

    def forward(self, images: Tensor, goals: Tensor) -> Tensor:
        return self.decode(self.encode(images), goals)


class LimoPolicy(PreTrainedPolicy):
    """LiMo as a LeRobot policy: ``forward`` trains on goal slots, ``select_action`` plans paths."""

    config_class = LimoConfig
    name = "limo"

    def __init__(self, config: LimoConfig, dataset_stats=None, dataset_meta=None, **kwargs):
        super().__init__(config)
        config.validate_features()
        self.config = config
        self.model = LimoNet(config)
        if config.freeze_backbone and not config.pretrained_backbone and not _LOADING_CHECKPOINT.get():
            self._unfreeze_random_backbone()

    def _unfreeze_random_backbone(self) -> None:
        """A random backbone (no ``pretrained_backbone``, not loaded from a checkpoint) is never trained
        frozen: frozen, it would never learn. It is unfrozen with a warning (README "Bad-input contract")."""
        frozen = sum(p.numel() for p in self.model.backbone.parameters() if not p.requires_grad)
        logger.warning(
            "--policy.freeze_backbone=true with a random backbone (--policy.pretrained_backbone is empty and no "
            "checkpoint is loaded): frozen, its %d random weights would never learn, so the backbone is "
            "trained; give --policy.pretrained_backbone=facebook/dinov2-small to freeze pretrained weights as "
            "the paper does, or --policy.freeze_backbone=false",
            frozen,
        )
        self.model.backbone.requires_grad_(True)
        mask_token = getattr(self.model.backbone.dinov2.embeddings, "mask_token", None)
        if mask_token is not None:  # DINOv2's masked-patch token: LiMo never masks, it gets no gradient
            mask_token.requires_grad_(False)
        self.config.freeze_backbone = False  # the saved config says what was trained

    @classmethod
    def from_pretrained(cls, pretrained_name_or_path, *, config: LimoConfig | None = None, **kwargs):
        """Load a LiMo checkpoint (hub repo id or local pretrained_model folder).

        The checkpoint holds the backbone weights, so the DINOv2 weights named in ``pretrained_backbone``
        are not downloaded again, and loading is strict: a key missing from or unknown to the checkpoint
        is an error rather than a silently random layer.
        """
        hub_kwargs = {
            k: kwargs[k]
            for k in ("force_download", "proxies", "token", "cache_dir", "local_files_only", "revision")
            if k in kwargs
        }
        if config is None:
            config = LimoConfig.from_pretrained(pretrained_name_or_path, **hub_kwargs)
        kwargs.setdefault("strict", True)
        backbone_source = config.pretrained_backbone
        config.pretrained_backbone = ""  # same architecture, weights come from the checkpoint
        try:
            with weights_loaded_afterwards():  # the backbone's weights come from the checkpoint
                policy = super().from_pretrained(pretrained_name_or_path, config=config, **kwargs)
        finally:
            config.pretrained_backbone = backbone_source
        return policy

    def parameter_counts(self) -> tuple[int, int]:
        params = list(self.parameters())
        return sum(p.numel() for p in params), sum(p.numel() for p in params if p.requires_grad)

    def generate_model_card(
        self, dataset_repo_id, model_type, license, tags, cfg=None, dataset_meta=None
    ) -> ModelCard:
        """LiMo's own model card (used by lerobot-train's push to the hub)."""
        training = None
        if cfg is not None:
            optimizer = getattr(cfg, "optimizer", None)
            training = {
                "steps": cfg.steps,
                "batch_size": cfg.batch_size,
                "optimizer": getattr(optimizer, "type", "adamw"),
                "lr": getattr(optimizer, "lr", self.config.optimizer_lr),
            }
        return limo_model_card(
            self.config,
            self.parameter_counts(),
            repo_id=self.config.repo_id,
            dataset_repo_id=dataset_repo_id,
            training=training,
            license=license,
            tags=tags,
        )

    def get_optim_params(self) -> list[nn.Parameter]:
        return [p for p in self.parameters() if p.requires_grad]

    def reset(self) -> None:
        """Nothing to reset: LiMo replans from the current observation at every call."""

    def _stack_images(self, batch: dict[str, Tensor]) -> Tensor:
        views = []
        for key in self.config.image_keys:
            if key not in batch:
                raise KeyError(f"LiMo needs {key!r} in the batch (cameras={self.config.cameras})")
            image = batch[key]
            if image.dim() != 4 or tuple(image.shape[1:]) != (3, *self.config.image_size):
                raise ValueError(
                    f"{key} has shape {tuple(image.shape)}, expected (B, 3, {self.config.image_size[0]}, "
                    f"{self.config.image_size[1]}): run the LiMo preprocessor (make_pre_post_processors)"
                )
            views.append(image)
        return torch.stack(views, dim=1)

    def amp_dtype(self, device: torch.device | str) -> torch.dtype | None:
        """The reduced precision of ``--policy.use_amp=true`` at inference on ``device``, None without it.

        CPU: bfloat16 (AMX / AVX-512 bf16 make DINOv2 about 2.5x faster than fp32); None, with one warning,
        on a CPU without native bf16, where emulated bf16 would be slower than fp32. CUDA: bfloat16 where
        the GPU has it, else float16. Training is unaffected: lerobot-train wraps ``forward`` in its own
        autocast (Accelerate mixed precision) when use_amp is set.
        """
        device = torch.device(device)
        if not self.config.use_amp or device.type not in ("cpu", "cuda"):
            return None
        if device.type == "cpu" and not cpu_bf16_allowed("--policy.use_amp=true"):
            self.config.use_amp = False  # what runs is fp32: reports read this flag
            return None
        if device.type == "cuda" and not torch.cuda.is_bf16_supported():
            return torch.float16
        return torch.bfloat16

    def _inference_network(self, dtype: torch.dtype | None) -> LimoNet:
        """The network that runs inference: ``self.model``, or under use_amp a copy with its weights in
        ``dtype``. Autocast alone would cast every weight on every call, which on a CPU costs about as
        much as the bf16 compute itself; the copy is rebuilt whenever a weight of ``self.model`` changes
        (in-place updates bump a tensor's version: optimizer steps, load_state_dict) or moves."""
        if dtype is None:
            return self.model
        params = list(self.model.parameters()) + list(self.model.buffers())
        key = (dtype, params[0].device, tuple((id(p), p._version) for p in params))
        cached = self.__dict__.get("_amp_network")
        if cached is None or cached[0] != key:
            # Normal tensors even when called under inference_mode, so their versions can be tracked.
            with torch.inference_mode(False), torch.no_grad():
                network = copy.deepcopy(self.model).to(dtype).eval()
            self.__dict__["_amp_network"] = cached = (key, network)  # not a submodule: no state_dict entry
        return cached[1]

    @torch.no_grad()
    def predict_goal_set(self, batch: dict[str, Tensor]) -> Tensor:
        """Paths (B, G, T, 3) float32 for goals (B, 3) or (B, G, 3), whatever G is (G = 1 for (B, 3))."""
        goals = batch[GOAL_KEY]
        if goals.dim() not in (2, 3) or goals.shape[-1] != 3:
            raise ValueError(f"{GOAL_KEY} must be (B, 3) or (B, G, 3), got {tuple(goals.shape)}")
        images = self._stack_images(batch)
        goals = goals[:, None] if goals.dim() == 2 else goals
        dtype = self.amp_dtype(images.device)
        if dtype is None:
            return self.model(images, goals).float()
        network = self.model if self.training else self._inference_network(dtype)
        # autocast keeps the precision-sensitive ops (norms, softmax) in float32 around the bf16 matmuls.
        with torch.autocast(device_type=images.device.type, dtype=dtype):
            return network(images, goals).float()

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        """Paths for the goals in the batch, float32 (also under ``use_amp``).

        One goal per frame, however laid out ((B, 3) or (B, 1, 3)) -> (B, T, 3); a goal set of G > 1 goals
        per frame (B, G, 3) -> (B, G, T, 3). ``predict_goal_set`` always keeps the goal axis.
        """
        paths = self.predict_goal_set(batch)
        return paths[:, 0] if paths.shape[1] == 1 else paths

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        """The path(s) to follow now, shaped as ``predict_action_chunk``. A local planner replans every
        call: no action queue."""
        return self.predict_action_chunk(batch)

    def _map_term(self, batch: dict[str, Tensor], weight_name: str, slot: str, build):
        """The helper of a training term on the frame's elevation map (``weight_name`` > 0), built once by
        ``build()`` and kept under ``slot`` (not a submodule: nothing in the state_dict; it caches each
        frame's grids). The batch must hold the maps."""
        if ELEVATION_KEY not in batch:
            raise ValueError(
                f"--policy.{weight_name}={getattr(self.config, weight_name)} needs the elevation maps "
                f"{ELEVATION_KEY!r} (B, 200, 200) in the training batch; the batch has {sorted(batch)}"
            )
        term = self.__dict__.get(slot)
        if term is None:
            term = self.__dict__[slot] = build()
        return term

    def _clearance_penalty(self, batch: dict[str, Tensor]):
        """The obstacle term of ``obstacle_loss_weight``."""
        from lerobot_limo.obstacle_loss import ClearancePenalty

        return self._map_term(
            batch,
            "obstacle_loss_weight",
            "_clearance",
            lambda: ClearancePenalty(self.config.obstacle_margin_m),
        )

    def _obstacle_map_target(self, batch: dict[str, Tensor]):
        """The targets of ``obstacle_map_loss_weight``'s head."""
        from lerobot_limo.obstacle_loss import ObstacleMapTarget

        block = self.config.obstacle_map_grid[2]
        return self._map_term(
            batch, "obstacle_map_loss_weight", "_obstacle_map", lambda: ObstacleMapTarget(block)
        )

    def _detours(self, batch: dict[str, Tensor], goals: Tensor, targets: Tensor) -> Tensor:
        """(B, S) float: 1 for the slots ``detour_loss_weight`` weighs more (``detour_criterion``), else 0:
        the label leaves the straight line robot -> goal by more than ``detour_threshold_m``, or that
        straight line collides on the frame's elevation map."""
        if self.config.detour_criterion == "blocked_line":
            from lerobot_limo.obstacle_loss import BlockedStraightLine

            blocked_line = self._map_term(
                batch,
                "detour_loss_weight",
                "_blocked_line",
                lambda: BlockedStraightLine(self.config.num_waypoints),
            )
            return blocked_line(goals, batch[ELEVATION_KEY], batch.get("index")).to(targets.dtype)
        offset = lateral_offsets(targets, goals).abs().amax(dim=-1)
        return (offset > self.config.detour_threshold_m).to(targets.dtype)

    def _stopped_short(self, goals: Tensor, sources: Tensor, targets: Tensor, selected: Tensor) -> Tensor:
        """(B, S) bool: the selected slots of ``stopped_short_sources`` whose label ends more than
        ``stopped_short_radius_m`` from a goal within ``stopped_short_goal_range_m`` of the robot."""
        end_error = (targets[..., -1, :2] - goals[..., :2]).norm(dim=-1)
        in_range = goals[..., :2].norm(dim=-1) <= self.config.stopped_short_goal_range_m
        # Unselected slots may hold NaN, which compares False: only selected slots can be flagged.
        short = (end_error > self.config.stopped_short_radius_m) & in_range
        checked = torch.isin(
            sources, torch.tensor(self.config.stopped_short_source_ids, device=sources.device)
        )
        return short & selected & checked

    def _path_collisions(self, batch: dict[str, Tensor]):
        """The collision test of ``hypothesis_score_target="collision_free"``."""
        from lerobot_limo.obstacle_loss import PathCollisions

        return self._map_term(batch, "hypothesis_score_target", "_collision_test", PathCollisions)

    def _winner_takes_all(
        self, fit_loss: Tensor, scores: Tensor, pick: Tensor | None = None
    ) -> tuple[Tensor, Tensor, Tensor]:
        """Per slot (B, S) from every hypothesis' fit to its label (B, S, K) and their scores (B, S, K): the
        slot loss (the best hypothesis' fit, ``hypothesis_relaxation`` of it spread over the others, plus
        the weighted score cross-entropy towards ``pick``, by default that best one), the score
        cross-entropy alone and the best hypothesis' index."""
        num_hypotheses = fit_loss.shape[-1]
        best = fit_loss.detach().argmin(dim=-1)
        pick = best if pick is None else pick
        winner = nn.functional.one_hot(best, num_hypotheses).to(fit_loss.dtype)
        relax = self.config.hypothesis_relaxation
        share = winner * (1 - relax) + (1 - winner) * (relax / (num_hypotheses - 1))
        score_loss = nn.functional.cross_entropy(
            scores.flatten(0, 1).float(), pick.flatten(), reduction="none"
        ).view_as(best)
        slot_loss = (fit_loss * share).sum(dim=-1) + self.config.hypothesis_score_loss_weight * score_loss
        return slot_loss, score_loss, best

    def forward(self, batch: dict[str, Tensor], reduction: str = "mean") -> tuple[Tensor, dict]:
        """L2 loss over the goal slots whose source is in ``train_goal_sources``; empty slots never count.

        Per slot: the mean squared waypoint error (paper III-D) plus ``path_velocity_loss_weight`` times the
        mean squared error of the waypoint-to-waypoint steps (see `LimoConfig`). With
        ``train_geometric_goals_per_frame`` only the first K geometric slots of a frame count. With
        ``num_path_hypotheses`` > 1 that is each hypothesis' fit, and a slot's loss is the winner's
        (``_winner_takes_all``); the logged path terms are the winner's, plus the scores' cross-entropy
        (``loss_hypothesis_score``), how often the best-scored hypothesis is the one they learn to pick
        and, with ``hypothesis_score_target="collision_free"``, the share of hypotheses that collide. With
        ``stopped_short_labels`` "drop" or "relabel" the labels that stop short of a goal in range are left
        out, or get their own last pose as goal, first (``stopped_short_share`` of the supervised labels).

        Returns the loss (scalar, or per frame (B,) with reduction="none") and logged floats: the waypoint
        L2 of each selected source the slot layout can hold (``loss_<source>``, 0 when the batch has none),
        the step term (``loss_velocity``), the mean final-waypoint xy error in metres and the mean number of
        supervised slots per frame; the keys never depend on the batch (see below).
        """
        goals, sources, targets = batch[GOAL_KEY], batch[GOAL_SOURCE_KEY], batch[ACTION_KEY]
        if goals.dim() == 2:  # one goal per frame
            goals, targets = goals[:, None], targets[:, None]
        # LeRobot stores a (1,) feature as a scalar, so one-slot (teleop-only) datasets give sources (B,).
        sources = sources.reshape(goals.shape[:-1])
        num_slots = goals.shape[1]
        selected = torch.isin(sources, torch.tensor(self.config.train_source_ids, device=sources.device))
        if self.config.train_geometric_goals_per_frame is not None:
            geometric = sources == SOURCE_GEOMETRIC
            rank = geometric.long().cumsum(dim=1)  # 1 for a frame's first geometric slot, 2 for the next...
            selected = selected & (~geometric | (rank <= self.config.train_geometric_goals_per_frame))
        stopped_short = None
        if self.config.stopped_short_labels != "keep":
            stopped_short = self._stopped_short(goals, sources, targets, selected)
            short_share = stopped_short.sum() / selected.sum().clamp(min=1)
            if self.config.stopped_short_labels == "drop":
                selected = selected & ~stopped_short
            else:  # hindsight: the label is a path to where it ended
                goals = torch.where(stopped_short[..., None], targets[..., -1, :], goals)

        # Decode only as many slots per frame as the fullest frame supervises: selected slots first.
        num_kept = max(int(selected.sum(dim=1).max()), 1)
        order = torch.argsort((~selected).to(torch.int8), dim=1, stable=True)[:, :num_kept]
        goals = goals.gather(1, order[..., None].expand(-1, -1, 3))
        targets = targets.gather(1, order[..., None, None].expand(-1, -1, *targets.shape[2:]))
        sources, selected = sources.gather(1, order), selected.gather(1, order)
        # Unsupervised slots may hold anything (even NaN); keep them out of the graph entirely.
        targets = torch.where(selected[..., None, None], targets, 0.0)

        memory = self.model.encode(self._stack_images(batch))
        hypotheses, scores = self.model.decode_hypotheses(memory, goals)  # (B, S, K, T, 3), (B, S, K)
        labels = targets[:, :, None]
        waypoint_loss = (hypotheses - labels).square().mean(dim=(-1, -2))  # (B, S, K)
        fit_loss = waypoint_loss
        weight = self.config.path_velocity_loss_weight
        if weight > 0 and hypotheses.shape[-2] > 1:
            step_error = torch.diff(hypotheses, dim=-2) - torch.diff(labels, dim=-2)
            velocity_loss = step_error.square().mean(dim=(-1, -2))
            fit_loss = waypoint_loss + weight * velocity_loss
        if scores is None:
            best = torch.zeros(fit_loss.shape[:2], dtype=torch.long, device=fit_loss.device)
            slot_loss = fit_loss[..., 0]
        else:
            pick = None
            if self.config.hypothesis_score_target == "collision_free":
                collides = self._path_collisions(batch)(hypotheses, batch[ELEVATION_KEY], batch.get("index"))
                # The best fit among the collision-free hypotheses; where all collide, the best fit.
                pick = (fit_loss.detach() + 1e6 * collides.to(fit_loss.dtype)).argmin(dim=-1)
            slot_loss, score_loss, best = self._winner_takes_all(fit_loss, scores, pick)
            pick = best if pick is None else pick
        # The logged terms and the map terms are those of the hypothesis fitted to the label.
        paths = select_hypothesis(hypotheses, best)
        waypoint_loss = select_hypothesis(waypoint_loss, best)
        if weight > 0 and hypotheses.shape[-2] > 1:
            velocity_loss = select_hypothesis(velocity_loss, best)
        if self.config.obstacle_loss_weight > 0:
            obstacle_loss = self._clearance_penalty(batch)(paths, batch[ELEVATION_KEY], batch.get("index"))
            slot_loss = slot_loss + self.config.obstacle_loss_weight * obstacle_loss
        slot_weight = selected.to(slot_loss.dtype)
        if self.config.detour_loss_weight > 0:
            detours = self._detours(batch, goals, targets)
            slot_weight = slot_weight * (1 + self.config.detour_loss_weight * detours)
        slot_loss = torch.where(selected, slot_loss, 0.0) * slot_weight
        slot_count = selected.sum(dim=1)
        if reduction == "none":
            loss = slot_loss.sum(dim=1) / slot_weight.sum(dim=1).clamp(min=1)
        elif reduction == "mean":
            loss = slot_loss.sum() / slot_weight.sum().clamp(min=1)
        else:
            raise ValueError(f"reduction must be 'mean' or 'none', got {reduction!r}")
        if self.model.obstacle_head is not None:  # per frame, whatever its slots
            from lerobot_limo.obstacle_loss import balanced_obstacle_bce

            target = self._obstacle_map_target(batch)(batch[ELEVATION_KEY], batch.get("index"))
            map_loss = balanced_obstacle_bce(self.model.obstacle_head(memory), target)
            weighted = self.config.obstacle_map_loss_weight * map_loss
            loss = loss + (weighted if reduction == "none" else weighted.mean())

        # The same keys on every step and every process: lerobot-train registers a meter per key and reduces
        # them across processes under accelerate, so a key one rank lacks deadlocks the others. A source that
        # the slot layout can hold (geometric needs slots 1..K) but this batch lacks logs 0.
        logs: dict[str, float] = {"supervised_slots_per_frame": slot_count.float().mean().item()}
        if stopped_short is not None:  # the share of the batch's supervised labels that stopped short
            logs["stopped_short_share"] = short_share.item()
        any_selected = bool(selected.any())
        with torch.no_grad():
            for source_id in self.config.train_source_ids:
                if source_id == SOURCE_GEOMETRIC and num_slots < 2:
                    continue
                in_source = selected & (sources == source_id)
                value = waypoint_loss[in_source].mean().item() if in_source.any() else 0.0
                logs[f"loss_{SOURCE_NAMES[source_id]}"] = value
            if weight > 0 and paths.shape[-2] > 1:
                logs["loss_velocity"] = velocity_loss[selected].mean().item() if any_selected else 0.0
            if self.config.obstacle_loss_weight > 0:
                logs["loss_obstacle"] = obstacle_loss[selected].mean().item() if any_selected else 0.0
            if self.model.obstacle_head is not None:
                logs["loss_obstacle_map"] = map_loss.mean().item()
            if scores is not None:
                logs["loss_hypothesis_score"] = score_loss[selected].mean().item() if any_selected else 0.0
                picked = scores.argmax(dim=-1) == pick
                logs["hypothesis_pick_accuracy"] = (
                    picked[selected].float().mean().item() if any_selected else 0.0
                )
                if self.config.hypothesis_score_target == "collision_free":
                    share = collides[selected].float().mean().item() if any_selected else 0.0
                    logs["hypothesis_collision_share"] = share
            if self.config.detour_loss_weight > 0:
                logs["detour_slot_share"] = detours[selected].mean().item() if any_selected else 0.0
            final_error = (paths[..., -1, :2] - targets[..., -1, :2]).norm(dim=-1)
            logs["final_waypoint_error_m"] = final_error[selected].mean().item() if any_selected else 0.0
        return loss, logs
