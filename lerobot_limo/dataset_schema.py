"""The LiMo LeRobotDataset schema (version 1, see docs in README): feature names, shapes and helpers.

One frame is one kept camera frame carrying a fixed-size set of G goal slots. Slot 0 holds the teleop
sample, slots 1..K geometric (planner) goals. Converters, the labeller, the policy and the evaluation all
read these names from here.
"""

from __future__ import annotations

import numpy as np

SCHEMA_VERSION = 1

NUM_WAYPOINTS = 50
WAYPOINT_DT_S = 0.1
ELEVATION_SHAPE = (200, 200)

# Goal slot sources (observation.goal_source).
SOURCE_EMPTY = -1
SOURCE_TELEOP = 0
SOURCE_GEOMETRIC = 1
SOURCE_NAMES = {SOURCE_TELEOP: "teleop", SOURCE_GEOMETRIC: "geometric"}

TELEOP_SLOT = 0

IMAGE_KEY_PREFIX = "observation.images."
STATE_KEY = "observation.state"
GOAL_KEY = "observation.goal"
GOAL_SOURCE_KEY = "observation.goal_source"
ELEVATION_KEY = "observation.elevation"
ACTION_KEY = "action"

CAMERAS = ("front", "left", "right")
DEFAULT_IMAGE_HW = (308, 476)
DEFAULT_TASK = "navigate to the goal"


def image_key(camera: str) -> str:
    if camera not in CAMERAS:
        raise ValueError(f"unknown camera {camera!r}; expected one of {CAMERAS}")
    return IMAGE_KEY_PREFIX + camera


def limo_features(
    num_goal_slots: int,
    image_hw: tuple[int, int] = DEFAULT_IMAGE_HW,
    cameras: tuple[str, ...] = ("front",),
    with_elevation: bool = True,
    use_videos: bool = True,
) -> dict[str, dict]:
    """LeRobotDataset ``features`` for a LiMo dataset with ``num_goal_slots`` goal slots per frame."""
    if num_goal_slots < 1:
        raise ValueError(f"num_goal_slots must be >= 1 (slot 0 is teleop), got {num_goal_slots}")
    h, w = image_hw
    features: dict[str, dict] = {}
    for cam in cameras:
        features[image_key(cam)] = {
            "dtype": "video" if use_videos else "image",
            "shape": (h, w, 3),
            "names": ["height", "width", "channels"],
        }
    features[STATE_KEY] = {"dtype": "float32", "shape": (3,), "names": ["x", "y", "yaw"]}
    features[GOAL_KEY] = {"dtype": "float32", "shape": (num_goal_slots, 3), "names": ["slot", "xyyaw"]}
    features[GOAL_SOURCE_KEY] = {"dtype": "int64", "shape": (num_goal_slots,), "names": ["slot"]}
    features[ACTION_KEY] = {
        "dtype": "float32",
        "shape": (num_goal_slots, NUM_WAYPOINTS, 3),
        "names": ["slot", "waypoint", "xyyaw"],
    }
    if with_elevation:
        features[ELEVATION_KEY] = {"dtype": "float32", "shape": ELEVATION_SHAPE, "names": ["x_idx", "y_idx"]}
    return features


def empty_goal_slots(num_goal_slots: int) -> dict[str, np.ndarray]:
    """Goal, source and path arrays for one frame with every slot empty (zeros, source -1)."""
    return {
        GOAL_KEY: np.zeros((num_goal_slots, 3), dtype=np.float32),
        GOAL_SOURCE_KEY: np.full((num_goal_slots,), SOURCE_EMPTY, dtype=np.int64),
        ACTION_KEY: np.zeros((num_goal_slots, NUM_WAYPOINTS, 3), dtype=np.float32),
    }
