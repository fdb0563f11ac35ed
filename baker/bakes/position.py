"""The position map (``maps.position``): the high-poly hit point of each texel (object space, mesh
units) normalised to the high-poly's bounding box; position.png / position.exr, with the box in the
file's metadata (``baker:position_min``, ``baker:position_max``, JSON [x, y, z]) so a shader
recovers p = min + pixel * (max - min). The input Substance Painter's position-based smart masks use.

The hits come from the job's shared projection (baker.projection.project(..., hits=True)): the mean
hit point of the texel's hitting sub-samples. Missed texels are filled from neighbours inside the
UV islands, then ``padding`` rings outside (``fill_at_hits``, shared with world_normal and curvature).

Verified (``verify.position``) on the stored map: every covered texel, decoded, must lie on the
high-poly: the p95 of its distance to the surface (libigl's point-mesh distance) over the diagonal.
"""

import json
from typing import Literal

import numpy as np
from pydantic import Field

from baker.options import Strict
from baker.registry import MapImage, MapResult, MapType


class PositionMap(Strict):
    """Object-space hit position normalised to the high-poly's bounding box: position.png/.exr, the
    box (mesh units) in the file's metadata and the report."""

    format: Literal["png16", "exr"] = Field("png16", description="png16: 16-bit RGB; exr: half float.")


class PositionBudgets(Strict):
    """Budgets for the position map."""

    surface_distance_p95: float = Field(0.002, ge=0, description="p95 over covered texels of the decoded position's distance to the high-poly, over its bounding-box diagonal.")


def projection(options):
    return {"hits": True}


def fill_at_hits(values, valid, covered, *, padding, background):
    """A per-texel value known where the projection hit, filled over the whole map.

    values : (H, W, C) or (H, W) float, meaningful where ``valid`` (H, W) bool (the projection's
    hit_valid); covered : (H, W) bool, the UV islands' texels.
    padding : rings of dilation outside the UV islands; background : the value beyond them (scalar
    or (C,)). Returns float32 of the same shape: missed covered texels copy their nearest hit
    neighbour (baker.texels.dilate), then ``padding`` rings; ``background`` elsewhere.
    """
    from baker.texels import dilate  # numba: off the `baker schema` / `baker --help` path

    values = np.asarray(values, np.float32)
    filled_values, filled = dilate(values, valid, pixels=None, within=covered)
    if padding:
        filled_values, filled = dilate(filled_values, filled, pixels=int(padding))
    mask = filled[..., None] if values.ndim == 3 else filled
    return np.where(mask, filled_values, np.asarray(background, np.float32)).astype(np.float32)


def encode_position(points, lo, hi):
    """points (..., 3) mesh units -> (..., 3) float32 in [0, 1] over the box lo..hi ((3,) each);
    a flat axis (lo == hi) encodes as 0."""
    size = np.asarray(hi, np.float64) - np.asarray(lo, np.float64)
    scale = np.where(size > 0, 1.0 / np.where(size > 0, size, 1.0), 0.0)
    return np.clip((np.asarray(points, np.float64) - lo) * scale, 0.0, 1.0).astype(np.float32)


def decode_position(pixels, metadata):
    """(H, W, >=3) stored values and the file's metadata -> (H, W, 3) float64 positions, mesh units."""
    lo = np.array(json.loads(metadata["baker:position_min"]), np.float64)
    hi = np.array(json.loads(metadata["baker:position_max"]), np.float64)
    return lo + np.asarray(pixels, np.float64)[..., :3] * (hi - lo)


def bake(options, state):
    """position.<ext>; metrics box_min, box_max (mesh units), missed_texels."""
    p = state.projection
    lo, hi = state.target.positions.min(axis=0), state.target.positions.max(axis=0)
    encoded = encode_position(p.hit_position, lo, hi)
    pixels = fill_at_hits(encoded, p.hit_valid, p.covered, padding=state.job.padding, background=0.0)
    missed = int((p.covered & ~p.hit_valid).sum())
    metadata = {"baker:map": "position", "baker:position_min": json.dumps(lo.tolist()),
                "baker:position_max": json.dumps(hi.tolist()),
                "baker:encoding": "p = min + pixel * (max - min), object space, mesh units"}
    warnings = (f"position: {missed} texels found no high-poly (filled from neighbours)",) if missed else ()
    return MapResult(MapImage("position", pixels, options.format, metadata),
                     metrics={"box_min": lo.tolist(), "box_max": hi.tolist(), "missed_texels": missed},
                     warnings=warnings)


def verify(options, budgets, ctx):
    import igl  # native code: only when a position map is verified

    pixels, stored = ctx.read_map("position")
    covered = ctx.covered(pixels.shape[:2])
    points = decode_position(pixels, stored)[covered]
    mesh = ctx.high_mesh
    if not len(points):
        return {"surface_distance_p95": 0.0}
    squared, _, _ = igl.point_mesh_squared_distance(points, np.asarray(mesh.positions, np.float64),
                                                    np.ascontiguousarray(mesh.faces, np.int64))
    diagonal = float(np.linalg.norm(np.ptp(mesh.positions, axis=0)))
    return {"surface_distance_p95": float(np.percentile(np.sqrt(squared), 95) / diagonal)}


MAP_TYPE = MapType(name="position", options=PositionMap, budgets=PositionBudgets, projection=projection,
                   bake=bake, verify=verify, channels=3, painter="position")
