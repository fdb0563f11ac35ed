"""The cone map (``maps.cone``): a relief-mapping texture, R = depth and G = cone ratio, for cone
step mapping (Dummer's conservative cones) or relaxed cone stepping (Policarpo & Oliveira, GPU Gems
3 ch. 18); cone.png / cone.exr. The cones themselves, their proofs and the marching methods are in
baker.relief.

The height comes from the job's own height map (the same shared projection and the same
normalisation as maps.height, baker.bakes.height.encode_height, with maps.height.range when that
is given), or from an image (``height: file.png``: its first channel, 1 = highest, with its range
from ``range`` or the file's baker:height_min / baker:height_max).

Stored: R = depth = 1 - height (0 = the top of the range, 1 = its bottom), quantised first, and
the cones are computed from the stored depth, so a shader reads exactly the field they bound.
G = sqrt(min(c / max(W, H), 1)), c the cone ratio in texels of horizontal distance per unit of
depth (so G^2 is the ratio in uv units per unit of depth, as Policarpo's shaders read it), rounded
down to the storage grid so decoding never widens a cone. B = 0. The cone at a point is
{|q - p|_uv <= G^2 (depth(p) - z)}: apex on the surface, opening upwards. The surface is the
bilinear interpolation of the texel centres; the cone ratio is read with nearest filtering.

Verified (``verify.cone``): on a fixed sample of 4096 view rays (45, 70 and 85 degrees from the
normal over a relief 5% of the map's width deep, seeded), the map's own stepping (conservative:
cone steps; relaxed: relaxed steps + binary search) against the exact first hit on the bilinear
surface: the share of rays that stood above the surface beyond the first hit (tunnelled).
"""

from typing import Literal

import numpy as np
from pydantic import Field, field_validator

from baker.errors import BakerError
from baker.options import Strict
from baker.registry import MapImage, MapResult, MapType

VERIFY_RAYS = 4096
VERIFY_ANGLES = (45.0, 70.0, 85.0)
VERIFY_DEPTH = 0.05  # relief depth of the verify rays, a fraction of the map's largest side
VERIFY_FETCHES = {"conservative": 256, "relaxed": 64}


class ConeMap(Strict):
    """Relief-mapping cone map: R = depth (0 = top), G = sqrt(cone ratio in uv per unit depth)."""

    kind: Literal["relaxed", "conservative"] = Field(
        "conservative", description="relaxed (Policarpo & Oliveira: wider cones, rays may enter the surface once; a binary search finishes) or conservative (Dummer: cones hold no surface; rays never pass the first hit).")
    format: Literal["png16", "exr"] = Field("png16", description="png16: 16-bit RGB; exr: half float RGB.")
    tiling: Literal["clamp", "wrap"] = Field(
        "clamp", description="What lies beyond the map's edges: clamp (the edge texels continue: a UV atlas) or wrap (the map tiles).")
    height: str | None = Field(
        None, description="A height image (its first channel, 1 = highest), relative to the YAML file; default: the job's own height map.")
    range: tuple[float, float] | None = Field(
        None, description="With height: the image's range [lo, hi] in mesh units (default: its baker:height_min / baker:height_max metadata, if any).")

    @field_validator("range")
    @classmethod
    def _ordered(cls, value):
        if value is not None and not value[0] < value[1]:
            raise ValueError(f"{list(value)}: lo must be below hi")
        return value

    def input_files(self) -> dict[str, str]:
        return {"height": self.height} if self.height else {}


class ConeBudgets(Strict):
    """Budgets for cone maps."""

    tunnel_fraction: float = Field(0.0, ge=0, le=1, description=(
        "Share of the verify rays whose stepping stood above the surface beyond the exact first hit (crossed a feature)."))


def projection(options):
    return {} if options.height else {"distance": True}


def bake(options, state):
    """cone.<ext>; metrics: kind, the ratio's median and zero-ratio share (uv units per unit depth)."""
    from baker import relief  # numba: off the `baker schema` / `baker --help` path

    heights, (lo, hi) = _heights(options, state)
    depth = quantise(1.0 - heights, options.format)
    ratios = relief.cone_ratios(depth, kind=options.kind, tiling=options.tiling)
    green = relief.encode_ratios(ratios, depth.shape, fmt=options.format)
    pixels = np.stack([depth.astype(np.float32), green, np.zeros_like(green)], axis=2)
    ratio_uv = green.astype(np.float64) ** 2
    metadata = {"baker:map": "cone", "baker:kind": options.kind, "baker:tiling": options.tiling,
                "baker:r": "depth = 1 - height: 0 = top surface, 1 = bottom (bilinear surface of the texel centres)",
                "baker:g": "sqrt(cone ratio), ratio = uv distance per unit depth, capped at 1, rounded down; read nearest",
                "baker:cone": "apex on the surface at depth(p), opening upwards: |q - p|_uv <= ratio (depth(p) - z)"}
    if lo is not None:
        metadata.update({"baker:height_min": lo, "baker:height_max": hi,
                         "baker:depth_scale": hi - lo, "baker:depth_units": "mesh units per unit depth"})
    metrics = {"kind": options.kind, "ratio_median": float(np.median(ratio_uv)),
               "zero_ratio_fraction": float(np.mean(ratio_uv == 0.0))}
    return MapResult(MapImage("cone", pixels, options.format, metadata), metrics=metrics)


def _heights(options, state):
    """((H, W) float64 height in [0, 1], 1 = highest, (lo, hi) mesh units or (None, None))."""
    from baker.bakes.height import encode_height
    from baker.io.images import read_image, read_metadata

    if options.height is None:
        height_map = state.job.maps.height
        projection = state.projection
        pixels, (lo, hi), _ = encode_height(projection.distance, projection.covered,
                                            range=height_map.range if height_map is not None else None)
        return pixels.astype(np.float64), (lo, hi)
    path = state.run.inputs["maps.cone.height"]
    pixels = read_image(path)[..., 0].astype(np.float64)
    if not np.all(np.isfinite(pixels)) or pixels.min() < 0.0 or pixels.max() > 1.0:
        raise BakerError(f"{path}: maps.cone.height must hold heights in [0, 1] (found "
                         f"{np.nanmin(pixels):g}..{np.nanmax(pixels):g})")
    if options.range is not None:
        return pixels, tuple(options.range)
    stored = read_metadata(path)
    if "baker:height_min" in stored and "baker:height_max" in stored:
        return pixels, (float(stored["baker:height_min"]), float(stored["baker:height_max"]))
    return pixels, (None, None)


def quantise(depth, fmt):
    """Depth as the file stores it (png16: k / 65535; exr: half floats), float64."""
    if fmt == "png16":
        return np.rint(np.clip(depth, 0.0, 1.0) * 65535.0) / 65535.0
    return np.clip(depth, 0.0, 1.0).astype(np.float16).astype(np.float64)


def verify(options, budgets, ctx):
    """The no-tunnelling check on the stored map (module docstring)."""
    pixels, _ = ctx.read_map("cone")
    return tunnel_check(pixels[..., 0].astype(np.float64), pixels[..., 1], kind=options.kind, tiling=options.tiling)


def tunnel_check(depth, green, *, kind, tiling, seed=0):
    """Metrics of the map's own stepping over the verify rays: tunnel_fraction, tunnelled_rays,
    rays, mean_error_texels (3D distance to the exact hit, depth scaled to texels).

    depth : (H, W) float64 stored depth; green : (H, W) stored G channel.
    """
    from baker import relief  # numba: off the `baker schema` / `baker --help` path

    ratios = relief.decode_ratios(green, depth.shape)
    depth_texels = VERIFY_DEPTH * max(depth.shape)
    per_angle = VERIFY_RAYS // len(VERIFY_ANGLES)
    rays = np.concatenate([relief.view_rays(depth.shape, count=per_angle, angle_deg=angle, depth_texels=depth_texels,
                                            seed=seed + k) for k, angle in enumerate(VERIFY_ANGLES)])
    reference = relief.first_hits(depth, rays, tiling=tiling)
    method = "cone" if kind == "conservative" else "relaxed"
    found, above = relief.march(method, depth, rays, fetches=VERIFY_FETCHES[kind], ratios=ratios, tiling=tiling)
    crossed = relief.tunnelled(above, reference)
    scale = np.hypot(np.hypot(rays[:, 2], rays[:, 3]), depth_texels)
    return {"tunnel_fraction": float(crossed.mean()), "tunnelled_rays": int(crossed.sum()), "rays": len(rays),
            "mean_error_texels": float(np.mean(np.abs(found - reference) * scale))}


MAP_TYPE = MapType(name="cone", options=ConeMap, budgets=ConeBudgets, projection=projection, bake=bake, verify=verify,
                   relief="cone", channels=3)
