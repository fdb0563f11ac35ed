"""The map types a bake job can produce, one module each; MAP_TYPES is the table the config,
pipeline, verify, chart and report read (docs/architecture.md: how to add one).

Modules named in the environment variable BAKER_MAP_TYPES (comma-separated, importable) are
imported after the built-in ones; each calls ``register`` with its MapType. The variable reaches
the job processes ``baker run`` spawns, so a studio's own map types bake and verify like these.
"""

import importlib
import os

from baker.bakes import (ao, bent_normal, cone, curvature, displacement, height, id_map, normal, position, thickness,
                         transfer, world_normal)
from baker.registry import MapType

MAP_TYPES: dict[str, MapType] = {}


def register(map_type: MapType):
    """Add a map type to the table (its name must be new)."""
    if map_type.name in MAP_TYPES:
        raise ValueError(f"map type {map_type.name!r} is already registered")
    MAP_TYPES[map_type.name] = map_type


for _module in (normal, height, displacement, ao, cone, world_normal, position, curvature, thickness, bent_normal,
                id_map, transfer):
    register(_module.MAP_TYPE)
for _name in filter(None, (part.strip() for part in os.environ.get("BAKER_MAP_TYPES", "").split(","))):
    importlib.import_module(_name)
