"""`--env.type=limo_nav`: the closed-loop navigation environment's LeRobot EnvConfig (docs/DESIGN.md 5, 7).

This module only declares the config (cheap to import, so the plugin can register it at start-up); the
environment itself (renderer, world generator) is imported when `create_envs` builds it.

Observation keys and what LeRobot's eval loop makes of them (`lerobot.envs.utils.preprocess_observation`):

==============  ==========================  ============================================================
env key         policy key                  content
==============  ==========================  ============================================================
pixels/front    observation.images.front    front fisheye image at the robot's pose, (H, W, 3) uint8 RGB
pixels/left     observation.images.left     left and right fisheye images, with ``cameras`` naming them
pixels/right    observation.images.right
agent_pos       observation.state           robot pose in the world [x, y, yaw]
goal            observation.goal            goal in the current robot frame [x, y, yaw], every step
elevation       observation.elevation       true robot-centric height map (200, 200), with_elevation
==============  ==========================  ============================================================

The action is the policy's SE(2) path (50 waypoints, robot frame) flattened to 150 numbers (LeRobot's eval
loop wants (batch, dim) actions; the env processor flattens LimoPolicy's (batch, 50, 3) paths).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from draccus.utils import DecodingError
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig

from lerobot_limo.control.follower import FollowerConfig
from lerobot_limo.dataset_schema import (
    ACTION_KEY,
    CAMERAS,
    DEFAULT_IMAGE_HW,
    ELEVATION_KEY,
    ELEVATION_SHAPE,
    GOAL_KEY,
    NUM_WAYPOINTS,
    STATE_KEY,
    image_key,
)
from lerobot_limo.planning.config import PlannerConfig
from lerobot_limo.planning.goals import GoalDistribution
from lerobot_limo.sim.world import DIFFICULTIES

MIN_WORLD_SIZE_M = 16.0  # sim.world's interior walls are 8-16 m long (at most half the world's side)


class ConfigFlagError(DecodingError):
    """A bad ``--env.*`` (or baseline ``--policy.*``) value: the message names the flag and its range.

    It is draccus' DecodingError on purpose: draccus wraps a ValueError raised while building a config into
    "Couldn't instantiate class ..." (the real message only in the traceback above it), while LeRobot's CLI
    (lerobot-eval, lerobot-train) prints a DecodingError as one line, ``error: <message>``, and exits 1.
    It is not a ValueError: catch ``ConfigFlagError`` (or draccus' ``ParsingError``) in code.
    """

    def __init__(self, message: str):
        super().__init__((), message)


def _finite(value) -> bool:
    return isinstance(value, int | float) and math.isfinite(value)


def check_eval_flags(args: list[str] | None = None) -> None:
    """``--eval.n_episodes`` / ``--eval.batch_size`` on the command line (lerobot-eval, lerobot-train):
    LeRobot itself only fails later, deep in make_env, with "`n_envs` must be at least 1". Read with
    LeRobot's own ``parse_arg`` (as its EvalPipelineConfig reads ``--policy.path``)."""
    from lerobot.configs.parser import parse_arg

    for flag, low in (("eval.n_episodes", 1), ("eval.batch_size", 0)):
        raw = parse_arg(flag, args)
        if raw is None:
            continue
        try:
            value = int(raw)
        except ValueError:
            continue  # not an integer: draccus reports it with the field's name
        if value < low:
            what = "episodes to run" if low else "environments per batch (0: automatic)"
            raise ConfigFlagError(f"--{flag}={raw}: must be an integer >= {low} ({what})")


@EnvConfig.register_subclass("limo_nav")
@dataclass
class LimoNavConfig(EnvConfig):
    """Closed-loop goal navigation on the synthetic worlds (the world generator and renderer of limo-synth).

    Each episode: a world (new per episode unless ``world_seed`` is set), a collision-free start pose and a
    goal drawn like the paper's evaluation goals (the D_GEO Gaussian in the start frame, docs/DESIGN.md 4),
    kept only if it is reachable on the world's true map. Each step the policy's path is tracked for one
    replanning period by the lookahead follower; the episode ends at success (within ``success_radius_m``
    of the goal), collision (the footprint over an obstacle of the true map) or after ``episode_time_s``.
    The reward is the episode's SPL term at its end (l / max(p, l) on success, else 0), so LeRobot's
    ``avg_sum_reward`` is the closed-loop SPL as a fraction.

    Args:
        task: gymnasium id of the environment (informational).
        fps: replanning rate in Hz (paper: 6); one env step is one period. Also the video frame rate.
        episode_time_s: time limit of an episode (s).
        control_hz: rate of the follower and of the collision and success checks within a step.
        image_height / image_width: size of each rendered image (LiMo's input: 308 x 476).
        cameras: the cameras rendered: ``[front]``, or ``[front,left,right]`` for side-camera checkpoints
            (GrandTour's left and right HDR cameras, looking sideways).
        difficulty: world preset: "open" (flat, no obstacles), "mixed" (default) or "cluttered".
        world_size_m: side of the square world (m).
        world_seed: None draws a new world per episode from the episode seed; an int keeps that world and
            draws only start and goal per episode.
        success_radius_m: success when the robot is this close to the goal (max of Euclidean and
            geodesic distance, as the open-loop metrics).
        goal: the Gaussian of the goal [x, y, yaw] in the start frame, ``--env.goal.mean`` and
            ``--env.goal.std`` (the labeller's D_GEO goal distribution and its defaults).
        min_goal_distance_m: goals closer than this (success at the start) are redrawn.
        goal_clearance_m: the goal must lie this far from any obstacle.
        start_clearance_m: the start pose must lie this far from any obstacle (footprint half-diagonal:
            0.61 m).
        with_elevation: add the true robot-centric elevation map (for privileged baselines such as
            limo_planner).
        bird_view: videos show a bird's-eye panel (map, path, goal, footprint) beside the camera view.
        follower: the lookahead path follower's limits and gains.
    """

    task: str | None = "LimoNav-v0"
    fps: int = 6
    episode_time_s: float = 30.0
    control_hz: float = 30.0
    image_height: int = DEFAULT_IMAGE_HW[0]
    image_width: int = DEFAULT_IMAGE_HW[1]
    cameras: list[str] = field(default_factory=lambda: ["front"])
    difficulty: str = "mixed"
    world_size_m: float = 24.0
    world_seed: int | None = None
    success_radius_m: float = PlannerConfig.success_radius_m
    goal: GoalDistribution = field(default_factory=GoalDistribution)
    min_goal_distance_m: float = 1.5
    goal_clearance_m: float = 0.4
    start_clearance_m: float = 0.7
    with_elevation: bool = True
    bird_view: bool = True
    follower: FollowerConfig = field(default_factory=FollowerConfig)
    features: dict[str, PolicyFeature] = field(default_factory=dict)
    features_map: dict[str, str] = field(default_factory=dict)

    def __post_init__(self):
        self.cameras = list(self.cameras)
        self.validate()
        check_eval_flags()
        h, w = self.image_height, self.image_width
        self.features = {ACTION_KEY: PolicyFeature(type=FeatureType.ACTION, shape=(NUM_WAYPOINTS, 3))}
        self.features_map = {ACTION_KEY: ACTION_KEY}
        for camera in self.cameras:
            self.features[f"pixels/{camera}"] = PolicyFeature(type=FeatureType.VISUAL, shape=(h, w, 3))
            self.features_map[f"pixels/{camera}"] = image_key(camera)
        self.features["agent_pos"] = PolicyFeature(type=FeatureType.STATE, shape=(3,))
        self.features["goal"] = PolicyFeature(type=FeatureType.STATE, shape=(3,))
        self.features_map.update({"agent_pos": STATE_KEY, "goal": GOAL_KEY})
        if self.with_elevation:
            self.features["elevation"] = PolicyFeature(type=FeatureType.ENV, shape=ELEVATION_SHAPE)
            self.features_map["elevation"] = ELEVATION_KEY

    def validate(self) -> None:
        """Raise `ConfigFlagError` naming the first bad ``--env.*`` value and its valid range."""
        if self.difficulty not in DIFFICULTIES:
            raise ConfigFlagError(
                f"--env.difficulty={self.difficulty!r}: expected one of {', '.join(DIFFICULTIES)}"
            )
        if not _finite(self.fps) or self.fps < 1:
            raise ConfigFlagError(
                f"--env.fps={self.fps}: the replanning rate must be an integer >= 1 Hz (paper: 6)"
            )
        if not _finite(self.control_hz) or self.control_hz < self.fps:
            raise ConfigFlagError(
                f"--env.control_hz={self.control_hz}: must be >= --env.fps={self.fps} (the follower runs at least "
                "once per replanning step)"
            )
        if not _finite(self.episode_time_s) or self.episode_time_s * self.fps < 1:
            raise ConfigFlagError(
                f"--env.episode_time_s={self.episode_time_s}: must be at least one step, >= 1/fps = "
                f"{1 / self.fps:.3g} s (default 30)"
            )
        if self.image_height < 16 or self.image_width < 16:
            raise ConfigFlagError(
                f"--env.image_height={self.image_height} --env.image_width={self.image_width}: both must be >= 16 "
                "pixels (LiMo's input: 308 x 476)"
            )
        mean, std = self.goal.mean, self.goal.std
        if len(mean) != 3 or not all(_finite(v) for v in mean):
            raise ConfigFlagError(f"--env.goal.mean={mean}: expected 3 finite numbers [x, y, yaw]")
        if len(std) != 3 or not all(_finite(v) and v >= 0 for v in std):
            raise ConfigFlagError(f"--env.goal.std={std}: expected 3 numbers >= 0 [x, y, yaw]")
        if "front" not in self.cameras or any(c not in CAMERAS for c in self.cameras):
            raise ConfigFlagError(
                f"--env.cameras={self.cameras}: expected front and any of {CAMERAS}, e.g. [front,left,right]"
            )
        if len(set(self.cameras)) != len(self.cameras):
            raise ConfigFlagError(f"--env.cameras={self.cameras} names a camera twice")
        if not _finite(self.world_size_m) or self.world_size_m < MIN_WORLD_SIZE_M:
            raise ConfigFlagError(
                f"--env.world_size_m={self.world_size_m}: must be >= {MIN_WORLD_SIZE_M:g} m (the worlds' interior "
                "walls are 8 m or longer; default 24)"
            )
        for name in ("success_radius_m", "min_goal_distance_m", "goal_clearance_m", "start_clearance_m"):
            value = getattr(self, name)
            if not _finite(value) or value < 0 or (name == "success_radius_m" and value == 0):
                raise ConfigFlagError(
                    f"--env.{name}={value}: must be a finite number {'> 0' if name == 'success_radius_m' else '>= 0'} m"
                )

    @property
    def episode_length(self) -> int:
        """Steps of an episode at the time limit."""
        return max(1, round(self.episode_time_s * self.fps))

    @property
    def gym_kwargs(self) -> dict:
        return {"config": self}

    def create_envs(self, n_envs: int, use_async_envs: bool = False):
        """``{"limo_nav": {0: vector env}}`` of `n_envs` environments, each frozen after its episode ends
        and wrapped in the recorder of closed-loop metrics (see `lerobot_limo.envs.recorder`)."""
        from lerobot_limo.envs.recorder import make_vector_env

        return {self.type: {0: make_vector_env(self, n_envs, use_async_envs)}}

    def get_env_processors(self):
        """Identity on observations; the action processor flattens (B, 50, 3) paths to (B, 150)."""
        from lerobot.processor import PolicyProcessorPipeline

        from lerobot_limo.envs.processors import FlattenPathActionStep

        return PolicyProcessorPipeline(steps=[]), PolicyProcessorPipeline(steps=[FlattenPathActionStep()])
