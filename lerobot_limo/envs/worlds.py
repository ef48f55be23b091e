"""The environment's view of the world generator and renderer (the same ones limo-synth uses)."""

from __future__ import annotations

from converters.synthetic import HeightfieldRenderer, SyntheticWorld, grandtour_camera
from converters.synthetic import make_world as _make_world


def make_world(seed: int, size_m: float, difficulty: str) -> SyntheticWorld:
    """A seeded world of the given difficulty preset."""
    if difficulty != "mixed":
        raise NotImplementedError(f"difficulty {difficulty!r} needs the world presets")
    return _make_world(seed, size_m=size_m)


def make_renderer(world: SyntheticWorld, image_hw: tuple[int, int]) -> HeightfieldRenderer:
    """The front fisheye camera's renderer at ``image_hw``."""
    return HeightfieldRenderer(world, grandtour_camera("hdr_front", image_hw))


def extent(world: SyntheticWorld) -> tuple[float, float, float, float]:
    return world.extent
