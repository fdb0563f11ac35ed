"""The world-space normal map (``maps.world_normal``): the high-poly's object-space shading normal
at each texel's hit, RGB = (n + 1) / 2; world_normal.png / .exr. The input Substance Painter's
normal-direction smart masks use (its "world space normals").

The normals come from the job's shared projection (baker.projection.project(..., hits=True)): the
mean high-poly shading normal of the texel's hitting sub-samples, renormalised, shaded as the
job's ``high_normals`` / ``sharp_angle`` say (the normal map's options). Missed texels are filled
from neighbours, then ``padding`` rings (baker.bakes.position.fill_at_hits); (0.5, 0.5, 0.5)
beyond. Unlike ``maps.normal`` with ``space: object`` it never bends the low-poly's frame in: it is
the high-poly's own normal, in the mesh's axes.

Verified (``verify.world_normal``): the share of covered texels whose decoded normal is not unit
length (more than the format's quantisation allows) or NaN.
"""

from typing import Literal

import numpy as np
from pydantic import Field

from baker.bakes.position import fill_at_hits
from baker.options import Strict
from baker.registry import MapImage, MapResult, MapType

# decoded |n| may differ from 1 by quantisation: sqrt(3) half-steps of the format (png8: 0.0068)
UNIT_TOLERANCE = {"png8": 2 * np.sqrt(3) / 255, "png16": 2 * np.sqrt(3) / 65535, "exr": 2e-3}


class WorldNormalMap(Strict):
    """Object-space normal of the high-poly at the hit: world_normal.png/.exr, RGB = (n + 1) / 2."""

    format: Literal["png8", "png16", "exr"] = Field("png16", description="8- or 16-bit RGB, or half-float EXR; linear.")


class WorldNormalBudgets(Strict):
    """Budgets for the world-space normal map."""

    invalid_fraction: float = Field(0.001, ge=0, le=1, description="Share of covered texels NaN or whose decoded normal is not unit length.")


def projection(options):
    return {"hits": True}


def bake(options, state):
    """world_normal.<ext>; metrics missed_texels."""
    p = state.projection
    encoded = (p.hit_normal.astype(np.float64) + 1.0) * 0.5
    pixels = fill_at_hits(encoded, p.hit_valid, p.covered, padding=state.job.padding, background=0.5)
    missed = int((p.covered & ~p.hit_valid).sum())
    metadata = {"baker:map": "world_normal", "baker:encoding": "RGB = (n + 1) / 2, object space, linear"}
    warnings = (f"world_normal: {missed} texels found no high-poly (filled from neighbours)",) if missed else ()
    return MapResult(MapImage("world_normal", pixels, options.format, metadata),
                     metrics={"missed_texels": missed}, warnings=warnings)


def verify(options, budgets, ctx):
    return {"invalid_fraction": invalid_fraction(ctx, "world_normal", options.format)}


def invalid_fraction(ctx, name, fmt):
    """Share of the covered texels of the stored unit-vector map ``name`` ((n + 1) / 2 colours in
    format ``fmt``) that are NaN or decode off unit length by more than the format's quantisation."""
    pixels, _ = ctx.read_map(name)
    covered = ctx.covered(pixels.shape[:2])
    n = pixels[covered][:, :3].astype(np.float64) * 2.0 - 1.0
    length = np.linalg.norm(n, axis=1)
    bad = ~np.isfinite(length) | (np.abs(length - 1.0) > UNIT_TOLERANCE[fmt])
    return float(bad.mean()) if len(bad) else 0.0


MAP_TYPE = MapType(name="world_normal", options=WorldNormalMap, budgets=WorldNormalBudgets,
                   projection=projection, bake=bake, verify=verify, channels=3,
                   painter="world_space_normals")
