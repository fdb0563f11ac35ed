"""The ambient-occlusion map (``maps.ao``): AO of the high-poly at each texel's projection hit (its
own one-ray-a-texel projection, by the job's ray rule or cage), or of the low-poly's own surface
without a high-poly; ao.png, 1 = unoccluded, the GLB material's occlusionTexture. The estimator,
its sampling schemes and seeding are in baker.occlusion.

Verified (``verify.ao``) on the stored map: NaN and out-of-range texels, and the noise: the same
bake with seed + 1, RMS difference / sqrt 2.
"""

from typing import Literal

import numpy as np
from pydantic import Field

from baker.groups import hit_groups
from baker.options import Distance, Strict
from baker.registry import MapImage, MapResult, MapType
from baker.verify import rebake_noise


class AOMap(Strict):
    """Ambient occlusion of the high-poly (the low-poly itself without a high) at each texel: ao.png,
    1 = unoccluded; the GLB's occlusionTexture."""

    samples: int = Field(64, ge=1, le=65536, description="Cosine-weighted hemisphere rays per texel.")
    distance: Distance = Field(Distance("10%"), description="Longest occlusion ray: mesh units, or % of the high-poly's diagonal.")
    method: Literal["sobol", "r2", "jittered", "random"] = Field(
        "sobol", description="Sample pattern: sobol (Owen-scrambled, default), r2 lattice, jittered grid, random.")
    format: Literal["png8", "png16"] = Field("png8", description="8- or 16-bit grey, linear.")


class AOBudgets(Strict):
    """Budgets for ambient-occlusion maps."""

    nan_fraction: float = Field(0.0, ge=0, le=1, description="Share of covered texels that are NaN.")
    out_of_range_fraction: float = Field(0.0, ge=0, le=1, description="Share of covered texels outside [0, 1].")
    noise_rmse: float = Field(0.03, ge=0, description="Per-texel noise: RMS difference to a bake with seed + 1, divided by sqrt 2.")


def ao_texels(options, job, *, low, high, rays, caster, distance, shading, seed, progress=None, groups=None):
    """The AO map (H, W) float32 and its metrics: at each texel's hit on ``high`` (one hit a texel,
    by the job's rule or cage, shaded as ``shading`` (baker.mesh.Shading) says), or on ``low``
    itself when ``high`` is None. Shared by the bake and verify's seed + 1 re-bake.

    low : dict positions, faces, normals, uv (tangents unused); high : baker.mesh.Mesh or None;
    rays : how the projection casts (baker.projection.project's front, back, cage_positions,
    cage_faces, rule; the bake's BakeState.rays); caster : EmbreeCaster over the occluder (high,
    else the low-poly); distances in mesh units.
    groups : the bake groups (baker.groups.GroupMatch) with caster a GroupedCaster over them, or
    None: a low part's projection rays see its group's high parts only, and so do the occlusion
    rays from the hit.
    """
    # the compiled (numba) kernels: loaded here, off the `baker schema` / `baker --help` path
    from baker.occlusion import bake_ao_at_hits, bake_ao_map
    from baker.projection import project, shaded

    width, height = job.width_height
    if high is None:
        ao, _, metrics = bake_ao_map(low, None, height=height, width=width, samples=options.samples,
                                     distance=distance, seed=seed, padding=job.padding, method=options.method,
                                     caster=caster, progress=progress)
        return ao, metrics
    high, high_normals = shaded(high, shading)
    hits = project(low, high, height=height, width=width, supersample=1, **rays, padding=0, hits=True,
                   hit_faces=groups is not None, high_normals=high_normals, caster=caster, progress=progress,
                   low_groups=None if groups is None else groups.low)
    ao, metrics = bake_ao_at_hits(hits, caster, samples=options.samples, distance=distance, seed=seed,
                                  method=options.method, padding=job.padding, groups=hit_groups(hits.hit_face, groups))
    metrics["projection_miss_fraction"] = hits.metrics["miss_fraction"]
    return ao, metrics


def bake(options, state):
    grouped = state.groups is not None
    ao, metrics = ao_texels(options, state.job, low=state.low, high=state.high, rays=state.rays,
                            caster=state.group_caster if grouped else state.caster,
                            distance=options.distance.resolve(state.diagonal), shading=state.shading,
                            seed=state.job.seed, progress=state.progress, groups=state.groups)
    warnings = (f"ao: {metrics['missed_texels']} texels found no high-poly (filled from neighbours)",) \
        if metrics.get("missed_texels") else ()
    metadata = {"baker:map": "ao", "baker:samples": options.samples, "baker:distance": metrics["distance"],
                "baker:method": options.method, "baker:encoding": "1 = unoccluded, linear"}
    return MapResult(MapImage("ao", ao, options.format, metadata), metrics=metrics, warnings=warnings,
                     slot="occlusionTexture")


def verify(options, budgets, ctx):
    """Range and NaN of the stored AO, and its noise: the same bake with seed + 1 (the bake's own
    distances, from report.json), RMS difference / sqrt 2."""
    stored, _ = ctx.read_map("ao")
    ao = stored[..., 0].astype(np.float64)
    low = ctx.low
    covered = ctx.covered(ao.shape)
    values = ao[covered]
    metrics = {"nan_fraction": float((~np.isfinite(values)).mean()) if len(values) else 0.0,
               "out_of_range_fraction": float(((values < 0) | (values > 1)).mean()) if len(values) else 0.0}
    from baker.raycast import EmbreeCaster  # numba kernels: off the config-loading path

    high = ctx.high
    positions, faces = (high.positions, high.faces) if high is not None else (low["positions"], low["faces"])
    caster = ctx.group_caster if ctx.groups is not None else EmbreeCaster(positions, faces)
    if ctx.job.casts_from_cage:  # the GLB does not keep the map back to the cage's vertices
        ctx.note("ao noise: the seed + 1 re-bake projects by ray.rule, not the cage")
    baked = ctx.report
    other, _ = ao_texels(options, ctx.job, low=low, high=high, rays=ctx.rays, caster=caster,
                         distance=baked["metrics"]["ao"]["distance"],
                         shading=ctx.shading, seed=ctx.job.seed + 1, groups=ctx.groups)
    metrics["noise_rmse"] = rebake_noise(ao, other, covered, options.format)
    return metrics


MAP_TYPE = MapType(name="ao", options=AOMap, budgets=AOBudgets, bake=bake, verify=verify,
                   painter="ambient_occlusion")
