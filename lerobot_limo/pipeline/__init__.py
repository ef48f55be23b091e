"""Pipelines that join the data layer and planning (layer 4): :mod:`.convert` (``limo-convert``)."""
