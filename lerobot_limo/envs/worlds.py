"""The environment's view of the simulator: the world generator and renderer limo-synth uses."""

from __future__ import annotations

from lerobot_limo.sim.render import HeightfieldRenderer
from lerobot_limo.sim.robot import grandtour_camera, grandtour_camera_name
from lerobot_limo.sim.world import SyntheticWorld, WorldConfig
from lerobot_limo.sim.world import make_world as _make_world


def make_world(seed: int, size_m: float, difficulty: str) -> SyntheticWorld:
    """A seeded world of the given difficulty preset (`lerobot_limo.sim.world.WorldConfig`)."""
    return _make_world(seed, WorldConfig(size_m=size_m, difficulty=difficulty))


def make_renderer(
    world: SyntheticWorld, image_hw: tuple[int, int], camera: str = "front"
) -> HeightfieldRenderer:
    """The renderer of a camera (``front``, ``left``, ``right``: GrandTour's HDR cameras) at ``image_hw``."""
    return HeightfieldRenderer(world, grandtour_camera(grandtour_camera_name(camera), image_hw))


def extent(world: SyntheticWorld) -> tuple[float, float, float, float]:
    return world.extent
