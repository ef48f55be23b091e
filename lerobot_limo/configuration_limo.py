"""LimoConfig: the LiMo policy's configuration, registered with LeRobot as ``--policy.type=limo``."""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from lerobot.configs import NormalizationMode, PreTrainedConfig
from lerobot.optim import AdamWConfig, LRSchedulerConfig

from lerobot_limo.cpu_features import cpu_bf16_allowed
from lerobot_limo.dataset_schema import (
    ACTION_KEY,
    CAMERAS,
    DEFAULT_IMAGE_HW,
    ELEVATION_SHAPE,
    GOAL_KEY,
    GOAL_SOURCE_KEY,
    NUM_WAYPOINTS,
    SOURCE_NAMES,
    image_key,
)

GOAL_SOURCES = tuple(SOURCE_NAMES[k] for k in sorted(SOURCE_NAMES))  # ("teleop", "geometric")
CAMERA_LAYOUTS = (("front",), ("front", "left", "right"))
IMAGE_NORMALIZATIONS = ("none", "imagenet")
PATH_PRIORS = ("none", "straight_line")
DETOUR_CRITERIA = ("label_offset", "blocked_line")
HYPOTHESIS_SCORE_TARGETS = ("label", "collision_free")
STOPPED_SHORT_ACTIONS = ("keep", "drop", "relabel")


def _source_ids(names: tuple[str, ...]) -> tuple[int, ...]:
    ids = {name: idx for idx, name in SOURCE_NAMES.items()}
    return tuple(ids[s] for s in names)


ELEVATION_CELL_M = 0.04  # the robot-centric map's cells (lerobot_limo.gridmap)


class _OneCycleLR(torch.optim.lr_scheduler.OneCycleLR):
    """OneCycleLR that says clearly why a resumed run cannot change its length."""

    def load_state_dict(self, state_dict: dict) -> None:
        saved, requested = state_dict.get("total_steps"), self.total_steps
        if saved is not None and saved != requested:
            raise ValueError(
                f"the checkpoint's one-cycle schedule spans {saved} steps but this run asks for --steps="
                f"{requested}; a one-cycle schedule is defined over the whole run, so resume with "
                f"--steps={saved} (or start a new run from the weights with --policy.path=...)"
            )
        super().load_state_dict(state_dict)


# A LiMo-specific name: LeRobot's scheduler registry is process-wide, and a generic "one_cycle" would
# claim that name for every policy in the process. Runs saved before the rename say "one_cycle" in their
# train_config.json; change it to "limo_one_cycle" there to resume one (README, "Training").
@LRSchedulerConfig.register_subclass("limo_one_cycle")
@dataclass
class OneCycleSchedulerConfig(LRSchedulerConfig):
    """torch's OneCycleLR, stepped once per batch over the whole run (LeRobot passes ``--steps``).

    The peak learning rate is the optimizer's ``lr`` (``--optimizer.lr``), so the two cannot disagree. Its
    defaults are LiMo's training preset (paper: OneCycleLR, div_factor 100); LimoConfig's
    ``scheduler_*`` fields take their defaults from here.

    Args:
        div_factor: The run starts at ``lr / div_factor``.
        final_div_factor: The run ends at ``lr / (div_factor * final_div_factor)``.
        pct_start: Fraction of the steps spent rising to the peak.
        anneal_strategy: "cos" or "linear".
        cycle_momentum: Also cycle Adam's beta1 inversely to the learning rate (torch's default, which the
            LiMo reference used).
        base_momentum / max_momentum: beta1 range when cycle_momentum is on.
    """

    num_warmup_steps: int | None = None  # unused: the warm-up is pct_start of the run
    div_factor: float = 100.0
    final_div_factor: float = 1e4
    pct_start: float = 0.3
    anneal_strategy: str = "cos"
    cycle_momentum: bool = True
    base_momentum: float = 0.85
    max_momentum: float = 0.95

    # (a comment here keeps draccus' help parser from reading the code below as the field's docstring)
    def build(self, optimizer: torch.optim.Optimizer, num_training_steps: int):
        if num_training_steps < 2:
            raise ValueError(
                f"limo_one_cycle needs at least 2 training steps, got --steps={num_training_steps}"
            )
        return _OneCycleLR(
            optimizer,
            max_lr=[group["lr"] for group in optimizer.param_groups],
            total_steps=num_training_steps,
            pct_start=self.pct_start,
            anneal_strategy=self.anneal_strategy,
            cycle_momentum=self.cycle_momentum,
            base_momentum=self.base_momentum,
            max_momentum=self.max_momentum,
            div_factor=self.div_factor,
            final_div_factor=self.final_div_factor,
        )


@PreTrainedConfig.register_subclass("limo")
@dataclass
class LimoConfig(PreTrainedConfig):
    """Configuration of LiMo ("Less Is More"), a goal-conditioned local path planner from one RGB image.

    Given the front camera image (optionally also left and right) and a set of goals [x, y, yaw] in the
    robot frame at the image time, LiMo predicts for every goal a path of ``num_waypoints`` waypoints
    [x, y, yaw] (metres, radians, robot frame, 0.1 s apart). Defaults reproduce the paper: a frozen DINOv2
    ViT-S/14 whose LayerNorms stay trainable, row+column position embeddings on the 22 x 34 patch grid,
    goal-conditioned time queries and a 4-layer transformer decoder (31.57 M parameters, 9.53 M trainable).

    Inputs and outputs (LiMo dataset schema, see lerobot_limo.dataset_schema):
        - ``observation.images.<camera>`` for each camera in ``cameras``: RGB, float in [0, 1] (uint8 is
          accepted and divided by 255), any size: the preprocessor resizes to ``image_size``.
        - ``observation.goal``: (G, 3) goal slots, or a single (3,) goal at inference.
        - ``observation.goal_source``: (G,) 0 teleop, 1 geometric, -1 empty; training only.
        - ``action``: (G, 50, 3) target paths, raw units (no normalisation: the reference trains on metres
          and radians directly, and the predicted path is used as is).

    Normalisation: every feature type maps to IDENTITY. Images are normalised by LiMo's own preprocessor
    step according to ``image_normalization``, so lerobot-train's ``--dataset.use_imagenet_stats`` (which
    only swaps the stats used by MEAN_STD image normalisation) has no effect on LiMo. Goals, goal sources
    and paths stay in raw units (an empty slot's source -1 must survive preprocessing).

    Args:
        cameras: Cameras fed to the encoder: ("front",) or ("front", "left", "right"). With three cameras a
            learned view embedding is added to each view's tokens (the paper's side-camera variant).
        image_size: (height, width) the images are resized to before the backbone. Both must be multiples
            of ``backbone_patch_size``; the default 308 x 476 gives a 22 x 34 patch grid.
        image_normalization: "none" feeds RGB in [0, 1] as the reference implementation and its released
            weights do; "imagenet" applies ImageNet mean/std, the statistics DINOv2 was pretrained with.
        num_waypoints: Waypoints per path (50 = 5 s at 0.1 s); must match the dataset's action shape.
        train_goal_sources: Goal-slot sources that contribute to the training loss: ("teleop",) trains on
            D_TEL, ("teleop", "geometric") on D_AUG, ("geometric",) on D_GEO only.
        train_geometric_goals_per_frame: Train on at most the first K geometric slots of each frame (None:
            all of them); the paper's ablation of SPL against geometric paths per frame (figure 6).
        path_velocity_loss_weight: Weight of a second L2 term on the waypoint-to-waypoint steps (first
            differences of the path) beside the paper's L2 on the waypoints. It vanishes where the paths
            match, so it does not move the optimum, but it penalises waypoint jitter that the plain L2 barely
            sees: with short training, jitter made predicted paths 2-3x longer than needed and cost SPL
            (benchmarks/RESULTS.md, "path length"). 0 gives the paper's loss exactly.
        path_prior: "none" (the paper): the head's output is the path. "straight_line" (this project's, not
            the paper's): the head predicts the offset from the straight-line baseline's path towards the goal
            (paper IV-C, at most ``path_prior_max_length_m`` long), so an untrained network already drives
            straight at the goal and training only has to learn where to leave that line; it adds no weights.
            Measured on small synthetic data in benchmarks/RESULTS.md ("Paper effect"). The released weights
            were trained without it.
        path_prior_max_length_m: length cap of the straight-line prior (the baseline's 5 m).
        obstacle_loss_weight: Weight of a training term (this project's, not the paper's) that penalises
            predicted waypoints within ``obstacle_margin_m`` of an obstacle of the frame's own elevation map
            (``observation.elevation``, the planner's obstacle cells), with a gradient pointing away from it
            (lerobot_limo/obstacle_loss.py). 0 (default) gives the paper's loss; > 0 needs the elevation maps
            in the training batches.
        obstacle_margin_m: Clearance below which a waypoint is penalised (the ANYmal footprint's half width
            is about 0.3 m).
        obstacle_map_loss_weight: Weight of an auxiliary training term (this project's, not the paper's): a
            small head reads the image tokens and predicts which cells of a coarse grid ahead of the robot
            (x 0 to 4 m, y -4 to 4 m) hold an obstacle of the frame's own elevation map (binary cross-entropy
            against the planner's obstacle cells, obstacle cells weighted as the free ones of the batch;
            lerobot_limo/obstacle_loss.py). It teaches a backbone
            trained from scratch where the obstacles are in the image directly, not only through the few
            labelled paths that bend around them. The head is used in training only (inference, export and
            the released weights never see it); 0 (default) gives the paper's loss and no head; > 0 needs
            the elevation maps in the training batches.
        detour_loss_weight: Extra weight (this project's, not the paper's) of the goal slots whose label
            detours: leaves the straight line from the robot to the goal by more than ``detour_threshold_m``
            somewhere. A slot's loss counts ``1 + detour_loss_weight`` times (a weighted mean over the
            batch's slots), so the few paths that bend around an obstacle weigh more against the many that
            run straight, which an L2 loss otherwise shrinks towards the straight line (benchmarks/RESULTS.md,
            "Paper effect": the policy's detours were half as wide as its labels'). 0 (default) gives the
            paper's loss; it needs no elevation maps.
        detour_threshold_m: Lateral offset of a label from the straight line above which it detours.
        detour_criterion: Which slots ``detour_loss_weight`` weighs more. "label_offset": the label leaves
            the straight line by more than ``detour_threshold_m`` (needs no maps; also counts heading goals
            and curved teleop paths). "blocked_line": the straight path robot -> goal collides on the frame's
            elevation map (``observation.elevation``), the slots where going straight fails.
        obstacle_map_cell_m: Side of the head's grid cells: a whole number of the map's 0.04 m cells that
            divides its 4 m (0.4 m: a 10 x 20 grid).
        num_path_hypotheses: Paths the network proposes per goal (this project's, not the paper's, which
            predicts one). With K > 1 the head gives K paths and a score for each; training fits only the
            best one to the label (winner takes all) and teaches the scores to pick it, and inference
            returns the best-scored path. An L2 loss on one path averages the labels it cannot tell apart:
            half the detours around a box go left, half go right, and their mean runs through it
            (benchmarks/RESULTS.md, "Paper effect": the detours were half as wide as the labels'). 1
            (default) is the paper's head and the released weights' layout.
        hypothesis_score_loss_weight: Weight of the scores' cross-entropy against the best hypothesis, next
            to the path loss of each supervised slot.
        hypothesis_score_target: Which hypothesis the scores learn to pick. "label": the one fitted to the
            label (the winner). "collision_free": the best-fitting among those whose path keeps the robot's
            footprint off the obstacle cells of the frame's elevation map (``observation.elevation``, the
            evaluation's collision test; where all collide, the winner): the paths still learn from the
            label, the pick learns to avoid boxes. Needs the maps in the training batches.
        hypothesis_relaxation: Share of a slot's path loss spread over the hypotheses that did not win
            (relaxed winner-takes-all), so that none is left untrained from a bad start. In [0, 1).
        stopped_short_labels: What training does with a label that stops short (this project's, not the
            paper's, which keeps every label): its last waypoint lies more than ``stopped_short_radius_m``
            from a goal within ``stopped_short_goal_range_m`` of the robot, a goal the 50 waypoints could
            have reached. Two kinds exist: geometric plans MPPI did not finish at the labelling budget, and
            teleop slots whose goal the operator reached after more than 5 s (the paper's teleop label is
            then the first 5 s of the drive), slower than the planner's labels towards goals as far. A
            policy that averages them under-travels to far goals and stops just outside the success radius;
            relabelling halves those short paths, and on the synthetic worlds they then collide instead
            (benchmarks/RESULTS.md, "Paper effect"). "keep" (default): the paper's training. "drop": the
            slot is not supervised. "relabel": hindsight, the slot's goal becomes the label's own last pose,
            so the path is a label for where it went. Needs no elevation maps.
        stopped_short_sources: The goal sources (``train_goal_sources``' names) whose labels
            ``stopped_short_labels`` checks.
        stopped_short_radius_m: Distance of a label's last waypoint to its goal above which it stopped short
            (the evaluation's success radius, 1 m).
        stopped_short_goal_range_m: Goals farther than this from the robot (Euclidean, m) are never counted
            as stopped short: the labeller's 50 waypoints of 0.1 s at up to 1 m/s cover about 4.7 m, and a
            label towards a goal beyond the horizon's reach ends short of it by definition.
        pretrained_backbone: Hugging Face hub id or local directory of the DINOv2 weights (transformers
            format), loaded when the policy is built from scratch. Empty string: same architecture with
            random weights, nothing downloaded (tests, demos, or when weights come from a LiMo checkpoint).
        freeze_backbone: Freeze the DINOv2 weights (paper: yes).
        train_backbone_layer_norms: Keep every backbone LayerNorm trainable while frozen (paper: yes).
        backbone_hidden_size / backbone_num_layers / backbone_num_heads / backbone_mlp_ratio /
        backbone_patch_size / backbone_image_size: DINOv2 architecture (defaults ViT-S/14 pretrained at
            518 px, i.e. a 37 x 37 position-embedding grid). They must match ``pretrained_backbone`` when
            one is given; set them small for tests. ``backbone_hidden_size`` is also the decoder width.
        n_decoder_layers: Transformer decoder layers (post-norm, ReLU, like torch's TransformerDecoderLayer).
        n_heads: Attention heads in the decoder.
        dim_feedforward: Decoder feed-forward width.
        dropout: Decoder dropout (attention weights, feed-forward and residual branches).
        optimizer_lr: Peak learning rate of the one-cycle schedule (AdamW).
        optimizer_betas / optimizer_eps / optimizer_weight_decay: AdamW settings (torch defaults, as the
            reference).
        optimizer_grad_clip_norm: Gradient clipping norm; 0 disables clipping (the reference does not clip).
        scheduler_div_factor: One-cycle start factor: the run starts at ``optimizer_lr / div_factor``.
        scheduler_final_div_factor: The run ends at ``optimizer_lr / (div_factor * final_div_factor)``.
        scheduler_pct_start: Fraction of the run spent warming up (0.3: the first 30 percent).
        use_amp: (LeRobot's own field) reduced precision: at inference select_action runs under bfloat16
            autocast on CPU (bf16, else fp16, on CUDA) and returns float32 paths; lerobot-train trains with
            Accelerate's mixed precision. Paths stay within a few cm of fp32 (benchmarks/RESULTS.md). On a
            CPU without native bf16 (no amx_bf16 / avx512_bf16) it falls back to fp32 with one warning, since
            emulated bf16 is slower there; LIMO_CPU_BF16=force keeps bf16 (lerobot_limo/cpu_features.py).
    """

    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            "VISUAL": NormalizationMode.IDENTITY,
            "STATE": NormalizationMode.IDENTITY,
            "ACTION": NormalizationMode.IDENTITY,
        }
    )

    # Inputs.
    cameras: tuple[str, ...] = ("front",)
    image_size: tuple[int, int] = DEFAULT_IMAGE_HW
    image_normalization: str = "none"
    num_waypoints: int = NUM_WAYPOINTS
    train_goal_sources: tuple[str, ...] = ("teleop", "geometric")
    train_geometric_goals_per_frame: int | None = None
    path_velocity_loss_weight: float = 10.0
    path_prior: str = "none"
    path_prior_max_length_m: float = 5.0
    obstacle_loss_weight: float = 0.0
    obstacle_margin_m: float = 0.5
    obstacle_map_loss_weight: float = 0.0
    obstacle_map_cell_m: float = 0.4
    detour_loss_weight: float = 0.0
    detour_threshold_m: float = 0.3
    detour_criterion: str = "label_offset"
    num_path_hypotheses: int = 1
    hypothesis_score_loss_weight: float = 0.1
    hypothesis_score_target: str = "label"
    hypothesis_relaxation: float = 0.05
    stopped_short_labels: str = "keep"
    stopped_short_sources: tuple[str, ...] = ("teleop", "geometric")
    stopped_short_radius_m: float = 1.0
    stopped_short_goal_range_m: float = 4.5

    # Backbone (DINOv2 through transformers).
    pretrained_backbone: str = "facebook/dinov2-small"
    freeze_backbone: bool = True
    train_backbone_layer_norms: bool = True
    backbone_hidden_size: int = 384
    backbone_num_layers: int = 12
    backbone_num_heads: int = 6
    backbone_mlp_ratio: int = 4
    backbone_patch_size: int = 14
    backbone_image_size: int = 518

    # Waypoint decoder.
    n_decoder_layers: int = 4
    n_heads: int = 6
    dim_feedforward: int = 1536
    dropout: float = 0.1

    # Training preset (paper: AdamW, OneCycleLR max_lr 1e-4, div_factor 100, stepped per batch).
    optimizer_lr: float = 1e-4
    optimizer_betas: tuple[float, float] = (0.9, 0.999)
    optimizer_eps: float = 1e-8
    optimizer_weight_decay: float = 1e-2
    optimizer_grad_clip_norm: float = 0.0
    scheduler_div_factor: float = OneCycleSchedulerConfig.div_factor
    scheduler_final_div_factor: float = OneCycleSchedulerConfig.final_div_factor
    scheduler_pct_start: float = OneCycleSchedulerConfig.pct_start

    # Validation: a bad value is a ValueError naming the field and what was expected.
    def __post_init__(self):
        super().__post_init__()
        if self.use_amp and self.device == "cpu" and not cpu_bf16_allowed("--policy.use_amp=true"):
            self.use_amp = False  # emulated bf16 is slower than fp32 (lerobot_limo/cpu_features.py)
        self.cameras = tuple(self.cameras)
        self.image_size = tuple(self.image_size)
        self.train_goal_sources = tuple(self.train_goal_sources)
        if self.cameras not in CAMERA_LAYOUTS:
            raise ValueError(
                f"cameras={self.cameras!r} is not supported; expected one of {CAMERA_LAYOUTS} "
                f"(cameras known to the dataset schema: {CAMERAS})"
            )
        if len(self.image_size) != 2 or any(s <= 0 or s % self.backbone_patch_size for s in self.image_size):
            raise ValueError(
                f"image_size={self.image_size!r} must be (height, width), both positive multiples of "
                f"backbone_patch_size={self.backbone_patch_size} (the paper uses {DEFAULT_IMAGE_HW})"
            )
        if self.image_normalization not in IMAGE_NORMALIZATIONS:
            raise ValueError(
                f"image_normalization={self.image_normalization!r}; expected one of {IMAGE_NORMALIZATIONS}"
            )
        if not self.train_goal_sources or any(s not in GOAL_SOURCES for s in self.train_goal_sources):
            raise ValueError(
                f"train_goal_sources={self.train_goal_sources!r}; expected a non-empty subset of {GOAL_SOURCES} "
                "(('teleop',) trains on D_TEL, ('teleop', 'geometric') on D_AUG)"
            )
        if self.train_geometric_goals_per_frame is not None and self.train_geometric_goals_per_frame < 0:
            raise ValueError(
                f"train_geometric_goals_per_frame must be >= 0 or None (all), got "
                f"{self.train_geometric_goals_per_frame}"
            )
        if self.path_velocity_loss_weight < 0:
            raise ValueError(f"path_velocity_loss_weight must be >= 0, got {self.path_velocity_loss_weight}")
        if self.path_prior not in PATH_PRIORS:
            raise ValueError(f"path_prior={self.path_prior!r}; expected one of {PATH_PRIORS}")
        if not self.path_prior_max_length_m > 0:  # NaN is refused too
            raise ValueError(
                f"path_prior_max_length_m must be > 0 m (the baseline's: 5), got {self.path_prior_max_length_m}"
            )
        if not self.obstacle_loss_weight >= 0:  # NaN is refused too
            raise ValueError(f"obstacle_loss_weight must be >= 0, got {self.obstacle_loss_weight}")
        if not self.obstacle_margin_m > 0:
            raise ValueError(f"obstacle_margin_m must be > 0 m, got {self.obstacle_margin_m}")
        if not self.obstacle_map_loss_weight >= 0:
            raise ValueError(f"obstacle_map_loss_weight must be >= 0, got {self.obstacle_map_loss_weight}")
        _ = self.obstacle_map_grid  # raises on a bad obstacle_map_cell_m
        if not self.detour_loss_weight >= 0:
            raise ValueError(f"detour_loss_weight must be >= 0, got {self.detour_loss_weight}")
        if not self.detour_threshold_m > 0:
            raise ValueError(f"detour_threshold_m must be > 0 m, got {self.detour_threshold_m}")
        if self.detour_criterion not in DETOUR_CRITERIA:
            raise ValueError(
                f"detour_criterion must be one of {DETOUR_CRITERIA}, got {self.detour_criterion!r}"
            )
        if self.num_path_hypotheses < 1:
            raise ValueError(
                f"num_path_hypotheses must be >= 1 (1: the paper's single path), got {self.num_path_hypotheses}"
            )
        if not self.hypothesis_score_loss_weight >= 0:
            raise ValueError(
                f"hypothesis_score_loss_weight must be >= 0, got {self.hypothesis_score_loss_weight}"
            )
        if self.hypothesis_score_target not in HYPOTHESIS_SCORE_TARGETS:
            raise ValueError(
                f"hypothesis_score_target must be one of {HYPOTHESIS_SCORE_TARGETS}, got "
                f"{self.hypothesis_score_target!r}"
            )
        if not 0.0 <= self.hypothesis_relaxation < 1.0:
            raise ValueError(f"hypothesis_relaxation must be in [0, 1), got {self.hypothesis_relaxation}")
        if self.stopped_short_labels not in STOPPED_SHORT_ACTIONS:
            raise ValueError(
                f"stopped_short_labels must be one of {STOPPED_SHORT_ACTIONS}, got {self.stopped_short_labels!r}"
            )
        self.stopped_short_sources = tuple(self.stopped_short_sources)
        if not self.stopped_short_sources or any(s not in GOAL_SOURCES for s in self.stopped_short_sources):
            raise ValueError(
                f"stopped_short_sources={self.stopped_short_sources!r}; expected a non-empty subset of "
                f"{GOAL_SOURCES}"
            )
        if not self.stopped_short_radius_m > 0:
            raise ValueError(f"stopped_short_radius_m must be > 0 m, got {self.stopped_short_radius_m}")
        if not self.stopped_short_goal_range_m > 0:
            raise ValueError(
                f"stopped_short_goal_range_m must be > 0 m, got {self.stopped_short_goal_range_m}"
            )
        if self.num_waypoints < 1:
            raise ValueError(f"num_waypoints must be >= 1, got {self.num_waypoints}")
        if self.backbone_hidden_size % self.backbone_num_heads:
            raise ValueError(
                f"backbone_hidden_size={self.backbone_hidden_size} is not divisible by "
                f"backbone_num_heads={self.backbone_num_heads}"
            )
        if self.backbone_hidden_size % self.n_heads:
            raise ValueError(
                f"the decoder width (backbone_hidden_size={self.backbone_hidden_size}) is not divisible by "
                f"n_heads={self.n_heads}"
            )
        if self.backbone_image_size % self.backbone_patch_size:
            raise ValueError(
                f"backbone_image_size={self.backbone_image_size} must be a multiple of "
                f"backbone_patch_size={self.backbone_patch_size}"
            )
        for name in ("backbone_num_layers", "backbone_mlp_ratio", "n_decoder_layers", "dim_feedforward"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"dropout must be in [0, 1), got {self.dropout}")
        for feature_type, mode in self.normalization_mapping.items():
            if NormalizationMode(mode) is not NormalizationMode.IDENTITY:
                raise ValueError(
                    f"normalization_mapping[{feature_type!r}]={mode}: LiMo keeps goals, goal sources and paths "
                    "in raw units and normalises images itself; use --policy.image_normalization instead"
                )

    # Geometry derived from the config.
    @property
    def patch_grid(self) -> tuple[int, int]:
        return (
            self.image_size[0] // self.backbone_patch_size,
            self.image_size[1] // self.backbone_patch_size,
        )

    @property
    def obstacle_map_grid(self) -> tuple[int, int, int]:
        """(rows, cols, map cells per grid cell) of the obstacle-map head's grid: the front half of the
        elevation map (x 0 to 4 m, all of y) in cells of ``obstacle_map_cell_m``."""
        front_cells, side_cells = ELEVATION_SHAPE[0] // 2, ELEVATION_SHAPE[1]
        block = round(self.obstacle_map_cell_m / ELEVATION_CELL_M)
        if (
            block < 1
            or abs(block * ELEVATION_CELL_M - self.obstacle_map_cell_m) > 1e-6
            or front_cells % block
        ):
            raise ValueError(
                f"obstacle_map_cell_m={self.obstacle_map_cell_m} must be a whole number of the elevation map's "
                f"{ELEVATION_CELL_M} m cells that divides its {front_cells * ELEVATION_CELL_M:g} m "
                f"(e.g. 0.2, 0.4, 0.8)"
            )
        return front_cells // block, side_cells // block, block

    @property
    def image_keys(self) -> tuple[str, ...]:
        return tuple(image_key(cam) for cam in self.cameras)

    @property
    def train_source_ids(self) -> tuple[int, ...]:
        return _source_ids(self.train_goal_sources)

    @property
    def stopped_short_source_ids(self) -> tuple[int, ...]:
        return _source_ids(self.stopped_short_sources)

    def get_optimizer_preset(self) -> AdamWConfig:
        return AdamWConfig(
            lr=self.optimizer_lr,
            betas=self.optimizer_betas,
            eps=self.optimizer_eps,
            weight_decay=self.optimizer_weight_decay,
            grad_clip_norm=self.optimizer_grad_clip_norm,
        )

    def get_scheduler_preset(self) -> OneCycleSchedulerConfig:
        return OneCycleSchedulerConfig(
            div_factor=self.scheduler_div_factor,
            final_div_factor=self.scheduler_final_div_factor,
            pct_start=self.scheduler_pct_start,
        )

    def validate_features(self) -> None:
        """Check the dataset/env features against what LiMo needs; raises ValueError naming the feature."""
        inputs = self.input_features or {}
        for key in self.image_keys:
            if key not in inputs:
                raise ValueError(
                    f"LiMo with cameras={self.cameras} needs the input feature {key!r}; got {sorted(inputs)}"
                )
            if inputs[key].shape[0] != 3:
                raise ValueError(f"{key} must be an RGB image (3, H, W), got shape {inputs[key].shape}")
        if GOAL_KEY not in inputs:
            raise ValueError(f"LiMo needs the input feature {GOAL_KEY!r} (G, 3); got {sorted(inputs)}")
        goal_shape = tuple(inputs[GOAL_KEY].shape)
        if goal_shape[-1] != 3 or len(goal_shape) not in (1, 2):
            raise ValueError(f"{GOAL_KEY} must have shape (G, 3) or (3,), got {goal_shape}")
        if self.output_features and ACTION_KEY in self.output_features:
            action_shape = tuple(self.output_features[ACTION_KEY].shape)
            expected_tail = (self.num_waypoints, 3)
            if action_shape[-2:] != expected_tail:
                raise ValueError(
                    f"{ACTION_KEY} must have shape (G, {self.num_waypoints}, 3) (num_waypoints="
                    f"{self.num_waypoints}), got {action_shape}"
                )
            if len(goal_shape) == 2 and len(action_shape) == 3 and action_shape[0] != goal_shape[0]:
                raise ValueError(
                    f"{ACTION_KEY} has {action_shape[0]} goal slots but {GOAL_KEY} has {goal_shape[0]}"
                )
            if len(goal_shape) == 2 and GOAL_SOURCE_KEY not in inputs:
                raise ValueError(
                    f"training on goal slots needs {GOAL_SOURCE_KEY!r} (G,); got {sorted(inputs)}"
                )

    @property
    def observation_delta_indices(self) -> None:
        return None  # one frame carries its whole path: no temporal stacking

    @property
    def action_delta_indices(self) -> None:
        return None

    @property
    def reward_delta_indices(self) -> None:
        return None
