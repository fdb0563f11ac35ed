"""The bent normal map (``maps.bent_normal``): the mean unoccluded direction above the high-poly at
each texel's hit, in the normal map's tangent space (or object space); bent_normal.png / .exr,
RGB = (n + 1) / 2. Engines use it for directional occlusion of ambient light and specular occlusion.

ESTIMATOR. From the hit point p (one projection ray a texel, as ``maps.ao`` and ``maps.thickness``:
baker.bakes.thickness.surface_hits) with the high-poly's shading normal n, ``samples`` rays leave
p + offset n uniformly distributed over the hemisphere about n (z = 1 - u1, so each direction has
the same weight), each tested for occlusion within ``distance``. The bent normal is the
normalised sum of the unoccluded directions, the mean unoccluded direction (Landis 2002); where
every ray is blocked it is n. Uniform, not cosine, rays: the mean over the open directions is then
the bent normal's closed form, n on an open plane, and 45 degrees between floor and wall in a
90-degree corner (cosine-weighted rays, as AO's, would tilt it by atan(2 / pi) = 32.5 degrees
there), so these rays are the bent normal's own, not AO's.

TANGENT SPACE. At each texel centre the low-poly's frame is the normal map's (baker.shading:
N the interpolated normal, T its interpolated tangent made orthogonal to N, B = w N x T), and
the stored colour is encode_normals((b . T, b . B, b . N)) with the job's convention (directx flips
green); the inverse of baker.shading.shading_normals' decoding.
Verified (``verify.bent_normal``): the share of covered texels that do not decode to unit length.
Seeds: baker.occlusion's point_keys(seed, texel id) and sample_unit_square: bit-identical reruns.
"""

from typing import Literal

import numpy as np
from pydantic import Field

from baker.bakes.position import fill_at_hits
from baker.bakes.world_normal import invalid_fraction
from baker.options import Distance, PositiveDistance, Strict
from baker.registry import MapImage, MapResult, MapType

RAYS_PER_CHUNK = 1 << 16  # rays per worker task (points x samples); results do not depend on it


class BentNormalMap(Strict):
    """Mean unoccluded direction above the high-poly: bent_normal.png/.exr, RGB = (n + 1) / 2, in
    tangent space (as the normal map) or object space."""

    samples: int = Field(64, ge=1, le=65536, description="Uniform hemisphere rays per texel.")
    distance: PositiveDistance = Field(Distance("10%"), description="Longest occlusion ray: mesh units, or % of the high-poly's diagonal.")
    method: Literal["sobol", "r2", "jittered", "random"] = Field("sobol", description="Sample pattern, as maps.ao.method.")
    space: Literal["tangent", "object"] = Field("tangent", description="tangent: the low-poly's frames, as a tangent-space normal map; object: mesh axes.")
    convention: Literal["opengl", "directx"] = Field("opengl", description="Tangent space: opengl (green = +v) or directx (green flipped).")
    format: Literal["png8", "png16", "exr"] = Field("png16", description="8- or 16-bit RGB, or half-float EXR; linear.")


def bent_normals_at(points, normals, caster, *, samples, distance, seed, texel_ids, method="sobol", offset=None,
                    threads=None, groups=None):
    """Bent normals at surface points (see ESTIMATOR).

    points, normals : (T, 3) float, points on the surface and its unit normals.
    caster : baker.raycast.EmbreeCaster over the occluders; samples : N; distance : > 0 mesh units;
    seed, texel_ids (T,) int >= 0: a point's rays depend only on (seed, its id). groups : optional
    (T,) int, each point's bake group, with ``caster`` a baker.raycast.GroupedCaster: a point's rays
    are occluded by its group's faces only.
    Returns bent (T, 3) float64 unit vectors and open_fraction (T,) float64 (unoccluded rays / N).
    """
    from baker.conventions import orthonormal_basis
    from baker.occlusion import point_keys, sample_unit_square, self_intersection_offset
    from baker.parallel import map_chunks

    points = np.asarray(points, np.float64).reshape(-1, 3)
    normals = np.asarray(normals, np.float64).reshape(-1, 3)
    if not distance > 0:
        raise ValueError(f"bent_normal: distance must be > 0 mesh units (got {distance})")
    if offset is None:
        offset = self_intersection_offset(caster.vertices, points)
    keys = point_keys(seed, np.asarray(texel_ids, np.int64))
    groups = None if groups is None else np.asarray(groups, np.int32).reshape(-1)
    bent = np.empty_like(points)
    open_fraction = np.empty(len(points))
    step = max(1, RAYS_PER_CHUNK // samples)
    slices = [slice(a, min(a + step, len(points))) for a in range(0, len(points), step)]

    def run(s):
        p = len(points[s])
        # 1. uniform directions over the hemisphere about n: z = 1 - u1, in the point's frame
        u1, u2 = sample_unit_square(method, keys[s], samples)  # (P, S) each
        z = 1.0 - u1.astype(np.float64)
        r, phi = np.sqrt(np.maximum(1.0 - z * z, 0.0)), u2.astype(np.float64) * (2.0 * np.pi)
        n = normals[s]
        t, b = orthonormal_basis(n)
        directions = (r * np.cos(phi))[..., None] * t[:, None] + (r * np.sin(phi))[..., None] * b[:, None] \
            + z[..., None] * n[:, None]
        # 2. an occlusion test per ray, from just above the surface (float32 at the Embree boundary,
        #    traced in this worker thread)
        origins = np.repeat((points[s] + offset * n).astype(np.float32), samples, axis=0)
        tfar = np.full(p * samples, distance, np.float32)
        rays = (origins, np.ascontiguousarray(directions.reshape(-1, 3), np.float32), tfar)
        if groups is None:
            occluded = caster.occluded_raw(*rays).reshape(p, samples)
        else:  # bake groups: each point's rays in its group's scene
            occluded = caster.occluded_raw(*rays, np.repeat(groups[s], samples)).reshape(p, samples)
        # 3. the normalised sum of the open directions; n where none is open
        total = np.einsum("ps,psc->pc", (~occluded).astype(np.float64), directions)
        length = np.linalg.norm(total, axis=1, keepdims=True)
        bent[s] = np.where(length > 1e-12, total / np.maximum(length, 1e-300), n)
        open_fraction[s] = 1.0 - occluded.mean(axis=1)

    for _ in map_chunks(run, slices, threads=threads):
        pass
    return bent, open_fraction


def to_tangent_space(low, face, bary, vectors):
    """Object-space unit ``vectors`` (N, 3) at the low-poly's (face (N,), bary (N, 2)) -> (N, 3)
    in its tangent frames (the inverse of baker.shading.shading_normals' frame)."""
    from baker.shading import lerp, unit

    n = unit(lerp(low["normals"], low["faces"], face, bary))
    t = lerp(low["tangents"][:, :3], low["faces"], face, bary)
    t = unit(t - (t * n).sum(1, keepdims=True) * n)
    b = low["tangents"][low["faces"][face, 0], 3:4] * np.cross(n, t)
    return np.stack([(vectors * t).sum(1), (vectors * b).sum(1), (vectors * n).sum(1)], axis=1)


def bake(options, state):
    """bent_normal.<ext>; metrics samples, distance, rays, open_fraction (mean), missed_texels."""
    from baker.bakes.thickness import surface_hits
    from baker.conventions import encode_normals
    from baker.texels import texel_faces

    job = state.job
    width, height = job.width_height
    distance = options.distance.resolve(state.diagonal)
    hits, caster, groups = surface_hits(state)
    face, bary = texel_faces(state.low["uv"], state.low["faces"], height, width)
    valid = hits.hit_valid & (face >= 0)
    rows, cols = np.nonzero(valid)
    bent, open_fraction = bent_normals_at(hits.hit_position[valid], hits.hit_normal[valid], caster,
                                          samples=options.samples, distance=distance, seed=job.seed,
                                          texel_ids=rows * width + cols, method=options.method,
                                          groups=None if groups is None else groups[valid])
    if options.space == "tangent":
        bent = to_tangent_space(state.low, face[valid], bary[valid], bent)
    image = np.zeros((height, width, 3), np.float32)
    image[valid] = encode_normals(bent, convention=options.convention if options.space == "tangent" else "opengl")
    flat = (0.5, 0.5, 1.0) if options.space == "tangent" else (0.5, 0.5, 0.5)
    pixels = fill_at_hits(image, valid, hits.covered, padding=job.padding, background=flat)
    missed = int((hits.covered & ~valid).sum())
    metrics = {"samples": int(options.samples), "method": options.method, "distance": float(distance),
               "rays": int(len(rows)) * int(options.samples), "missed_texels": missed,
               "open_fraction": float(open_fraction.mean()) if len(rows) else 0.0}
    metadata = {"baker:map": "bent_normal", "baker:space": options.space, "baker:convention": options.convention,
                "baker:samples": options.samples, "baker:distance": float(distance),
                "baker:encoding": "RGB = (n + 1) / 2, the mean unoccluded direction (uniform hemisphere rays), linear"}
    warnings = (f"bent_normal: {missed} texels found no high-poly (filled from neighbours)",) if missed else ()
    return MapResult(MapImage("bent_normal", pixels, options.format, metadata), metrics=metrics, warnings=warnings)


class BentNormalBudgets(Strict):
    """Budgets for the bent normal map."""

    invalid_fraction: float = Field(0.001, ge=0, le=1, description="Share of covered texels NaN or whose decoded vector is not unit length.")


def verify(options, budgets, ctx):
    return {"invalid_fraction": invalid_fraction(ctx, "bent_normal", options.format)}


MAP_TYPE = MapType(name="bent_normal", options=BentNormalMap, budgets=BentNormalBudgets, bake=bake, verify=verify,
                   channels=3, painter="bent_normals_base")
