"""Terrain builders (trimesh meshes for viewing/export) and what the simulator adds for each.

``make_terrain(name, {"key": "value"})`` builds one; ``TERRAINS`` lists them. See ``base.Terrain``
for the interface the simulator uses.
"""

from .base import Terrain
from .registry import TERRAINS, make_terrain, parse_set_options
from .training_mix import TrainingMix

__all__ = ["TERRAINS", "Terrain", "TrainingMix", "make_terrain", "parse_set_options"]
