"""The thickness map (``maps.thickness``): how deep the high-poly runs under each texel's hit, along
cosine-distributed rays into the surface (about the inverted normal), normalised by ``distance``;
thickness.png, 1 = thick (at least ``distance`` deep), 0 = paper-thin. Subsurface scattering and
translucency masks read it.

ESTIMATOR. From the hit point p (one projection ray a texel, by the job's ray rule or cage, like
``maps.ao``) with the high-poly's shading normal n, ray i leaves p - offset n along the direction
w_i drawn cosine-weighted about -n (cos theta_i = w_i . -n) and exits the solid after t_i. Its
depth along the normal is min(t_i cos theta_i, distance) (distance when it finds no exit within
distance / cos theta_i), and the texel stores

    thickness = mean_i(depth_i) / distance.

The depth, not the chord t_i, is averaged: in a slab of thickness T every ray's depth is exactly T
(t_i = T / cos theta_i), so a slab reads T / distance away from its edges with no noise, while the
cosine-weighted mean chord is 2T with infinite variance (E[1/cos^2] diverges at grazing rays). In
a sphere of radius r the chord is 2 r cos theta, the depth 2 r cos^2 theta, and its cosine-weighted
mean r: a sphere reads r / distance.

The rays' unit-square samples and their seeds are baker.occlusion's (sample_unit_square over
point_keys(seed, texel id)), so reruns are bit-identical and do not depend on chunking or threads.
Rays that start on an open high-poly and escape count as thick.

Verified (``verify.thickness``) on the stored map, as ``maps.ao``: NaN and out-of-range texels, and
the noise: the same bake with seed + 1, RMS difference / sqrt 2 (docs/mesh_maps.md: the budget).
"""

from types import SimpleNamespace
from typing import Literal

import numpy as np
from pydantic import Field

from baker.bakes.position import fill_at_hits
from baker.options import Distance, PositiveDistance, Strict
from baker.registry import MapImage, MapResult, MapType
from baker.verify import rebake_noise

RAYS_PER_CHUNK = 1 << 16  # rays per worker task (points x samples); results do not depend on it


class ThicknessMap(Strict):
    """Depth of the high-poly under each texel along cosine rays into the surface, over
    ``distance``: thickness.png, 1 = thick."""

    samples: int = Field(64, ge=1, le=65536, description="Cosine-weighted rays into the surface per texel.")
    distance: PositiveDistance = Field(Distance("10%"), description="Depth that reads 1 (deeper is clipped): mesh units, or % of the high-poly's diagonal.")
    method: Literal["sobol", "r2", "jittered", "random"] = Field(
        "sobol", description="Sample pattern, as maps.ao.method.")
    format: Literal["png8", "png16"] = Field("png16", description="8- or 16-bit grey, linear.")


class ThicknessBudgets(Strict):
    """Budgets for thickness maps."""

    nan_fraction: float = Field(0.0, ge=0, le=1, description="Share of covered texels that are NaN.")
    out_of_range_fraction: float = Field(0.0, ge=0, le=1, description="Share of covered texels outside [0, 1].")
    noise_rmse: float = Field(0.02, ge=0, description=(
        "Per-texel noise: RMS difference to a bake with seed + 1, divided by sqrt 2 (in units of distance)."))


def thickness_at(points, normals, caster, *, samples, distance, seed, texel_ids, method="sobol", offset=None,
                 threads=None, groups=None):
    """Thickness at surface points (see ESTIMATOR).

    points, normals : (T, 3) float, points on the surface and its outward unit normals.
    caster : baker.raycast.EmbreeCaster over the high-poly. samples : N rays a point; distance :
    > 0 mesh units; seed, texel_ids (T,) int >= 0: a point's rays depend only on (seed, its id).
    groups : optional (T,) int, each point's bake group, with ``caster`` a
    baker.raycast.GroupedCaster: a point's rays see its group's faces only.
    Returns (T,) float64 in [0, 1].
    """
    from baker.conventions import orthonormal_basis
    from baker.occlusion import point_keys, sample_unit_square, self_intersection_offset
    from baker.parallel import map_chunks

    points = np.asarray(points, np.float64).reshape(-1, 3)
    normals = np.asarray(normals, np.float64).reshape(-1, 3)
    if not distance > 0 or not np.isfinite(distance):
        raise ValueError(f"thickness: distance must be > 0 mesh units (got {distance})")
    if offset is None:
        offset = self_intersection_offset(caster.vertices, points)
    keys = point_keys(seed, np.asarray(texel_ids, np.int64))
    groups = None if groups is None else np.asarray(groups, np.int32).reshape(-1)
    out = np.zeros(len(points), np.float64)
    step = max(1, RAYS_PER_CHUNK // samples)
    slices = [slice(a, min(a + step, len(points))) for a in range(0, len(points), step)]

    def run(s):
        p = len(points[s])
        # 1. cosine-weighted directions about the inverted normal (axis a = -n), in its frame
        u1, u2 = sample_unit_square(method, keys[s], samples)  # (P, S) each
        r, phi = np.sqrt(u1.astype(np.float64)), u2.astype(np.float64) * (2.0 * np.pi)
        cos = np.sqrt(np.maximum(1.0 - u1.astype(np.float64), 0.0))
        axis = -normals[s]
        t, b = orthonormal_basis(axis)
        directions = (r * np.cos(phi))[..., None] * t[:, None] + (r * np.sin(phi))[..., None] * b[:, None] \
            + cos[..., None] * axis[:, None]
        # 2. from just inside the surface, far enough to reach ``distance`` deep (float32 at the
        #    Embree boundary, traced in this worker thread)
        origins = np.repeat((points[s] + offset * axis).astype(np.float32), samples, axis=0)
        tfar = (distance / np.maximum(cos, 1e-6)).astype(np.float32).ravel()
        directions = np.ascontiguousarray(directions.reshape(-1, 3), np.float32)
        if groups is None:
            face, t, _, _ = caster.intersect_raw(origins, directions, tfar)
        else:  # bake groups: each point's rays in its group's scene
            face, t, _, _ = caster.intersect_raw(origins, directions, tfar, np.repeat(groups[s], samples))
        # 3. each ray's depth below p along the normal (the origin lies offset deeper), capped at
        #    distance; misses are as deep as distance
        hit = (face >= 0).reshape(p, samples)
        depth = np.where(hit, offset + t.reshape(p, samples).astype(np.float64) * cos, distance)
        out[s] = np.minimum(depth, distance).mean(axis=1) / distance

    for _ in map_chunks(run, slices, threads=threads):
        pass
    return out


def surface_hits(state):
    """One projection ray a texel (its centre, cast as the job's other projections: ``state.rays``,
    and shaded as they are), so each hit lies on the high-poly and rays can leave it. Returns
    project's Projection with hits, the caster for the rays that leave the hits (with bake groups
    their GroupedCaster) and each texel's bake group ((H, W) int32 from its hit, -1 none; None
    without groups). Shared with baker.bakes.bent_normal."""
    from baker.groups import hit_groups
    from baker.projection import project, shaded  # numba kernels: off the `baker schema` path

    job, groups = state.job, state.groups
    width, height = job.width_height
    target, high_normals = shaded(state.target, state.shading)
    caster = state.caster if groups is None else state.group_caster
    hits = project(state.low, target, height=height, width=width, supersample=1, **state.rays, padding=0, hits=True,
                   hit_faces=groups is not None, high_normals=high_normals, caster=caster, progress=state.progress,
                   low_groups=None if groups is None else groups.low)
    return hits, caster, hit_groups(hits.hit_face, groups)


def thickness_texels(options, state):
    """(thickness (H, W) float32, filled and padded, 1 beyond; metrics)."""
    job = state.job
    width, height = job.width_height
    distance = options.distance.resolve(state.diagonal)
    hits, caster, groups = surface_hits(state)
    valid, covered = hits.hit_valid, hits.covered
    rows, cols = np.nonzero(valid)
    values = thickness_at(hits.hit_position[valid], hits.hit_normal[valid], caster, samples=options.samples,
                          distance=distance, seed=job.seed, texel_ids=rows * width + cols, method=options.method,
                          groups=None if groups is None else groups[valid])
    image = np.ones((height, width), np.float32)
    image[valid] = values
    image = fill_at_hits(image, valid, covered, padding=job.padding, background=1.0)
    metrics = {"samples": int(options.samples), "method": options.method, "distance": float(distance),
               "rays": int(len(values)) * int(options.samples), "missed_texels": int((covered & ~valid).sum()),
               "mean": float(values.mean()) if len(values) else 0.0}
    return image, metrics


def bake(options, state):
    image, metrics = thickness_texels(options, state)
    warnings = (f"thickness: {metrics['missed_texels']} texels found no high-poly (filled from neighbours)",) \
        if metrics["missed_texels"] else ()
    metadata = {"baker:map": "thickness", "baker:samples": options.samples, "baker:distance": metrics["distance"],
                "baker:method": options.method,
                "baker:encoding": "mean depth along the inward normal / distance (mesh units), 1 = thick, linear"}
    return MapResult(MapImage("thickness", image, options.format, metadata), metrics=metrics, warnings=warnings)


def verify(options, budgets, ctx):
    """Range and NaN of the stored thickness, and its noise: the same bake with seed + 1 (the bake's
    ray distances from report.json, the projection by ray.rule), RMS difference / sqrt 2."""
    from baker.raycast import EmbreeCaster  # numba kernels: off the config-loading path

    stored, _ = ctx.read_map("thickness")
    thickness = stored[..., 0].astype(np.float64)
    covered = ctx.covered(thickness.shape)
    values = thickness[covered]
    metrics = {"nan_fraction": float((~np.isfinite(values)).mean()) if len(values) else 0.0,
               "out_of_range_fraction": float(((values < 0) | (values > 1)).mean()) if len(values) else 0.0}
    if ctx.job.casts_from_cage:  # the GLB does not keep the map back to the cage's vertices
        ctx.note("thickness noise: the seed + 1 re-bake projects by ray.rule, not the cage")
    target = ctx.high_mesh
    state = SimpleNamespace(job=ctx.job.model_copy(update={"seed": ctx.job.seed + 1}), low=ctx.low, target=target,
                            shading=ctx.shading, diagonal=target.diagonal, rays=ctx.rays, groups=ctx.groups,
                            group_caster=ctx.group_caster, progress=None,
                            caster=EmbreeCaster(target.positions, target.faces) if ctx.groups is None else None)
    other, _ = thickness_texels(options, state)
    metrics["noise_rmse"] = rebake_noise(thickness, other, covered, options.format)
    return metrics


MAP_TYPE = MapType(name="thickness", options=ThicknessMap, budgets=ThicknessBudgets, bake=bake, verify=verify,
                   painter="thickness")
