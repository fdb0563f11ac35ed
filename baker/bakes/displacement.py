"""The displacement map (``maps.displacement``): the projection's signed distances in mesh units,
unnormalised, float32 EXR (a shader displaces P' = P + d N); the same rays and checks as the
height map (baker.bakes.height)."""

import numpy as np

from baker.bakes.height import HeightBudgets, distance_checks
from baker.options import Strict
from baker.registry import MapImage, MapResult, MapType


class DisplacementMap(Strict):
    """The same signed distance in mesh units, unnormalised: displacement.exr (float32)."""


def projection(options):
    return {"distance": True}


def bake(options, state):
    """displacement.exr; metrics min, max over the covered texels (mesh units)."""
    distance, covered = state.projection.distance, state.projection.covered
    metadata = {"baker:map": "displacement", "baker:units": "mesh units, positive outward along the low-poly normal"}
    values = distance[covered]
    metrics = {"min": float(values.min()), "max": float(values.max())} if len(values) else {}
    return MapResult(MapImage("displacement", distance, "exr32", metadata), metrics=metrics)


def verify(options, budgets, ctx):
    pixels, _ = ctx.read_map("displacement")
    return distance_checks(pixels[..., 0].astype(np.float64), ctx)


MAP_TYPE = MapType(name="displacement", options=DisplacementMap, budgets=HeightBudgets, projection=projection,
                   bake=bake, verify=verify)
