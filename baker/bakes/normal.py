"""High -> low normal maps (tangent or object space): texel samples, projection rays, encoding.

A bake, step by step (per tile of texels, tiles in parallel):
1. Rasterise the low-poly's UVs (baker.texels): every texel's S x S sub-samples -> (face, barycentrics).
2. Interpolate the low-poly at each sample: position P, normal N and tangent T (unnormalised,
   straight from the vertex attributes, as a vertex shader passes them), handedness w of the face.
3. Cast the projection rays (baker.raycast, Embree) and pick one hit per sample, see RAY RULES.
4. The high-poly's shading normal at the hit: interpolated vertex normals (``high_normals='smooth'``)
   or the hit face's normal (``'face'``).
5. Tangent space: per sample, n = normalize(N), t = normalize(T - (T.n) n), b = w (n x t)
   (Gram-Schmidt of the interpolated, unnormalised vertex frame: what an engine's pixel shader
   rebuilds from the interpolated glTF NORMAL / TANGENT; B = w N x T as in baker.conventions), and
   the high normal h is stored as (h.t, h.b, h.n). Object space stores h itself.
6. Average the sub-samples that hit, renormalise; texels none of whose rays hit are filled from
   neighbouring texels inside the UV islands; then `padding` rings of dilation outside them.
7. Encode RGB = (n + 1)/2 (baker.conventions.encode_normals; 'directx' flips green).

RAY RULES (``rule``; distances in mesh units, the config layer converts % of the diagonal):
- ``'nearest'`` (default): two casts from P along the low's normal, inward (-n) up to ``back``, then
  outward (+n) up to ``front`` (capped at the inward hit's distance, since only a closer outward hit
  can win); the hit closer to P wins (inward on a tie). This is the hit of smallest
  |signed distance| along the normal line: the high-poly surface nearest the low-poly surface, so
  other parts of the high-poly that lie within ``front`` (an ear over a head, a leg beside a belly)
  cannot capture the ray. Measured on the spot pair (front = back = 0.1, 3.8% of its diagonal), see
  docs/normal_bake.md.
- ``'first'``: one cast from P + front*n towards -n up to front + back; the first surface met wins.
  This is what Blender's "extrusion" cage and xNormal do: cheaper (one ray) and fine when the
  distances are small, but a large ``front`` lets outlying parts of the high-poly in.
- With ``cage_positions`` (a cage mesh of the low-poly's topology): one cast from the interpolated
  cage point C towards P (direction normalize(P - C)) up to |P - C| + back, first hit wins (the
  cage is the user's statement of where rays start; ``rule`` is then ignored and must not be set).
"""

import os
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from baker.conventions import encode_normals
from baker.raycast import EmbreeCaster
from baker.texels import UVRasterizer, dilate, tile_grid

SPACES = ("tangent", "object")
CONVENTIONS = ("opengl", "directx")
HIGH_NORMALS = ("smooth", "face")
RULES = ("nearest", "first")
SAMPLES_PER_TILE = 1 << 16  # tile edge = sqrt(this) / supersample texels (small tiles balance workers)


def bake_normal_map(low, high, *, height, width, supersample=2, space="tangent", convention="opengl",
                    front, back, cage_positions=None, high_normals="smooth", padding=16, rule=None,
                    progress=None, threads=None, caster=None, tile=None):
    """Bake a normal map of ``high`` onto the UV layout of ``low``.

    low  : dict of arrays: positions (V, 3), faces (F, 3), normals (V, 3) unit, uv (V, 2) bottom-left
           origin, tangents (V, 4) (xyz unit, w = +-1, B = w N x T; needed for space='tangent').
    high : dict of arrays: positions (Vh, 3), faces (Fh, 3), optional normals (Vh, 3) unit
           (default: angle-weighted smooth normals, baker.mesh.smooth_normals).
    height, width : map size in texels. supersample : S, S x S rays per texel.
    space : 'tangent' | 'object'. convention : 'opengl' | 'directx' (tangent space only).
    front, back : ray distances in mesh units outside / inside the low-poly surface (see RAY RULES).
    cage_positions : optional (V, 3) cage vertex positions, same topology as low.
    high_normals : 'smooth' (interpolated vertex normals) | 'face' (faceted high-polys).
    padding : dilation rings (texels) outside the UV islands; 0 for none.
    rule : 'nearest' (default) | 'first'; see RAY RULES.
    progress : optional callable(done_tiles, total_tiles), called from this thread.
    threads : tile workers (default: one per core); results do not depend on it.
    caster : optional EmbreeCaster already built over high (positions, faces), to share it.
    tile : tile edge in texels (default: 2^16 samples per tile); results do not depend on it.

    Returns
      map     : (H, W, 3) float32 encoded colours in [0, 1] (row 0 = top = v near 1);
      covered : (H, W) bool, texels the UV layout covers (any sub-sample);
      metrics : dict covered_texels, overlapping_texels, overlap_fraction (UV texels claimed twice,
                at any sub-sample), rays (cast into Embree: 2 per sample with 'nearest'),
                sample_rays (covered sub-samples), missed_rays (sub-samples without a hit),
                miss_fraction (missed_rays / sample_rays), missed_texels (covered texels with no
                hit, filled from neighbours), missed_texel_fraction, texels_with_misses (covered
                texels where at least one sub-sample missed), unfilled_texels (covered texels no fill
                reached: only when nothing hit), rays_per_s (rays / wall_s), embree_time_s (time
                inside Embree calls summed over workers), wall_s (including the BVH build when no
                caster is given), threads, supersample, rule ('nearest' | 'first' | 'cage').
    """
    began = time.perf_counter()
    _check_options(space, convention, high_normals, rule, cage_positions, supersample, padding,
                   front, back)
    rule = "cage" if cage_positions is not None else (rule or "nearest")
    s = int(supersample)
    threads = max(1, int(threads or os.cpu_count() or 1))
    tile = int(tile or max(16, int(np.sqrt(SAMPLES_PER_TILE)) // s))

    # 1. tables computed once: the UV raster, the low-poly's attributes, the high's normals, BVH
    raster = UVRasterizer(low["uv"], low["faces"], height, width, supersample=s)
    low_table = _low_face_table(low, cage_positions, raster.bary_maps, need_frame=space == "tangent")
    high_positions = np.asarray(high["positions"], np.float64)
    high_faces = np.asarray(high["faces"], np.int64)
    if high_normals == "face":
        high_table = _high_normal_table(None, _face_normals(high_positions, high_faces), high_faces)
    else:
        high_table = _high_normal_table(_high_vertex_normals(high, high_positions, high_faces), None,
                                        high_faces)
    if caster is None:
        caster = EmbreeCaster(high_positions, high_faces, threads=threads)
    embree_before, rays_before = caster.embree_seconds, caster.rays_cast
    context = dict(raster=raster, low=low_table, caster=caster, rule=rule, front=float(front),
                   back=float(back), space=space, high_normals=high_table)

    # 2. tiles in parallel; each writes its own window of the full-size outputs
    normals = np.zeros((height, width, 3), np.float32)
    hits = np.zeros((height, width), np.int16)
    coverage = np.zeros((height, width), np.float32)
    claims = np.zeros((height, width), np.int16)
    counts = dict(rays=0, missed_rays=0)
    tiles = tile_grid(height, width, tile)

    def store(result):
        (row0, col0, h, w), n, hit_count, cov, claim, rays, missed = result
        window = (slice(row0, row0 + h), slice(col0, col0 + w))
        normals[window], hits[window], coverage[window], claims[window] = n, hit_count, cov, claim
        counts["rays"] += rays
        counts["missed_rays"] += missed

    if threads == 1:
        for k, t in enumerate(tiles):
            store(_bake_tile(t, context))
            if progress:
                progress(k + 1, len(tiles))
    else:
        with ThreadPoolExecutor(max_workers=threads, thread_name_prefix="bake") as pool:
            # bounded look-ahead, so memory stays at a few tiles whatever the map size
            pending = []
            for k, t in enumerate(tiles):
                pending.append(pool.submit(_bake_tile, t, context))
                if len(pending) > 2 * threads:
                    store(pending.pop(0).result())
                    if progress:
                        progress(k + 1 - len(pending), len(tiles))
            for f in pending:
                store(f.result())
            if progress:
                progress(len(tiles), len(tiles))

    # 3. misses: fill from neighbours inside the islands; then pad outside them
    covered = coverage > 0
    valid = hits > 0
    normals, filled = dilate(normals, valid, pixels=None, within=covered)
    missed_texels = int(np.count_nonzero(covered & ~valid))
    texels_with_misses = int(np.count_nonzero(covered & (hits < np.rint(coverage * s * s))))
    unfilled = int(np.count_nonzero(covered & ~filled))
    if padding:
        normals, filled = dilate(normals, filled, pixels=int(padding))

    # 4. renormalise (fills average unit vectors), background = flat, encode
    flat = np.array([0.0, 0.0, 1.0] if space == "tangent" else [0.0, 0.0, 0.0], np.float32)
    length = np.linalg.norm(normals, axis=-1, keepdims=True)
    normals = np.where(filled[..., None] & (length > 0), normals / np.maximum(length, 1e-30), flat)
    encoded = encode_normals(normals, convention=convention if space == "tangent" else "opengl")

    covered_texels = int(np.count_nonzero(covered))
    overlapping = int(np.count_nonzero(claims >= 2))
    wall = time.perf_counter() - began
    metrics = dict(
        covered_texels=covered_texels,
        overlapping_texels=overlapping,
        overlap_fraction=overlapping / covered_texels if covered_texels else 0.0,
        rays=int(caster.rays_cast - rays_before),
        sample_rays=counts["rays"],
        missed_rays=counts["missed_rays"],
        miss_fraction=counts["missed_rays"] / counts["rays"] if counts["rays"] else 0.0,
        missed_texels=missed_texels,
        missed_texel_fraction=missed_texels / covered_texels if covered_texels else 0.0,
        texels_with_misses=texels_with_misses,
        unfilled_texels=unfilled,
        embree_time_s=float(caster.embree_seconds - embree_before),
        wall_s=wall,
        threads=threads,
        supersample=s,
        rule=rule,
    )
    metrics["rays_per_s"] = metrics["rays"] / wall if wall > 0 else 0.0
    return encoded.astype(np.float32), covered, metrics


def _check_options(space, convention, high_normals, rule, cage_positions, supersample, padding,
                   front, back):
    """Every option is read: unknown values and meaningless combinations are errors."""
    for name, value, allowed in (("space", space, SPACES), ("convention", convention, CONVENTIONS),
                                 ("high_normals", high_normals, HIGH_NORMALS)):
        if value not in allowed:
            raise ValueError(f"bake_normal_map: {name} must be one of {', '.join(allowed)} (got {value!r})")
    if rule is not None and rule not in RULES:
        raise ValueError(f"bake_normal_map: rule must be one of {', '.join(RULES)} (got {rule!r})")
    if rule is not None and cage_positions is not None:
        raise ValueError("bake_normal_map: with a cage the first hit from the cage is used; do not set rule")
    if space == "object" and convention == "directx":
        raise ValueError("bake_normal_map: convention 'directx' flips the tangent-space green axis; "
                         "it has no meaning for space='object'")
    if int(supersample) < 1 or int(padding) < 0:
        raise ValueError(f"bake_normal_map: supersample must be >= 1 and padding >= 0 "
                         f"(got {supersample}, {padding})")
    if not (np.isfinite(front) and np.isfinite(back)) or front < 0 or back < 0 or front + back <= 0:
        raise ValueError(f"bake_normal_map: front and back must be finite, >= 0 and not both 0 "
                         f"(got front={front}, back={back})")


def _face_normals(positions, faces):
    """Unit geometric normals (F, 3) of counter-clockwise faces."""
    corners = positions[faces]
    n = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)


def _high_vertex_normals(high, positions, faces):
    """The high-poly's vertex normals (Vh, 3): given ones, else angle-weighted smooth normals."""
    if high.get("normals") is not None:
        return np.asarray(high["normals"], np.float64)
    from baker.mesh import smooth_normals

    return smooth_normals(positions, faces)


def _low_face_table(low, cage_positions, bary_maps, *, need_frame):
    """The low-poly's attributes as per-face affine functions of the sample's pixel position.

    Every interpolated attribute is affine over a face in UV space: with the rasteriser's maps
    (b1, b2) = M[f] (px, py, 1) and corners a0, a1, a2, value = a0 + b1 (a1 - a0) + b2 (a2 - a0)
    = k0 + px kx + py ky. Computed once, so a sample costs 3 gathers and 2 multiply-adds per component.
    Returns dict k0, kx, ky: (C, F) float64 (component-major, so per-sample work is on contiguous
    1-D arrays), rows: position 0:3, normal 3:6, then tangent xyz 6:9 (tangent space), then cage
    (3); layout {name: slice}; sign (F,) float64 handedness w of each face (corner mean, 0 -> +1).
    """
    positions = np.asarray(low["positions"], np.float64)
    faces = np.asarray(low["faces"], np.int64)
    columns = [positions, np.asarray(low["normals"], np.float64)]
    layout = dict(position=slice(0, 3), normal=slice(3, 6))
    sign = np.ones(len(faces))
    if need_frame:
        if low.get("tangents") is None:
            raise ValueError("bake_normal_map: space='tangent' needs low['tangents'] (V, 4)")
        tangents = np.asarray(low["tangents"], np.float64)
        columns.append(tangents[:, :3])
        layout["tangent"] = slice(6, 9)
        sign = np.where(tangents[faces, 3].mean(axis=1) < 0, -1.0, 1.0)
    if cage_positions is not None:
        cage = np.asarray(cage_positions, np.float64)
        if cage.shape != positions.shape:
            raise ValueError(f"bake_normal_map: cage positions {cage.shape} must match the low-poly's "
                             f"{positions.shape} (same topology)")
        start = sum(c.shape[1] for c in columns)
        columns.append(cage)
        layout["cage"] = slice(start, start + 3)
    corners = np.concatenate(columns, axis=1)[faces]  # (F, 3, C)
    d1 = corners[:, 1] - corners[:, 0]
    d2 = corners[:, 2] - corners[:, 0]
    m = bary_maps  # (F, 2, 3): rows b1, b2; columns px, py, 1
    k0 = corners[:, 0] + m[:, 0, 2, None] * d1 + m[:, 1, 2, None] * d2
    kx = m[:, 0, 0, None] * d1 + m[:, 1, 0, None] * d2
    ky = m[:, 0, 1, None] * d1 + m[:, 1, 1, None] * d2
    return dict(k0=np.ascontiguousarray(k0.T), kx=np.ascontiguousarray(kx.T),
                ky=np.ascontiguousarray(ky.T), layout=layout, sign=sign)


def _high_normal_table(vertex_normals, face_normals, faces):
    """The high-poly's shading normal as a function of (face, b1, b2), component-major.

    Returns (n0, n1, n2): each (3, Fh) float64, normal = n0 + b1 n1 + b2 n2 (then normalised);
    for face normals n1 = n2 = None.
    """
    if face_normals is not None:
        return np.ascontiguousarray(face_normals.T), None, None
    corners = vertex_normals[faces]  # (Fh, 3, 3)
    return tuple(np.ascontiguousarray(a.T) for a in
                 (corners[:, 0], corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]))


def _unit3(x, y, z):
    """Normalise component arrays (each (N,)); zero vectors stay zero. Returns x, y, z."""
    inv = 1.0 / np.maximum(np.sqrt(x * x + y * y + z * z), 1e-300)
    return x * inv, y * inv, z * inv


def _bake_tile(window, ctx):
    """One tile: rasterise, cast, shade, average. Returns the tile's window and per-texel results.

    Per-sample arrays are component-major 1-D (N,) arrays: the fast layout for numpy.
    """
    row0, col0, h, w = window
    texels = ctx["raster"].tile(row0, col0, h, w)
    s2 = texels.face.shape[2]
    index, f, px, py = texels.covered_samples()  # (N,) each
    if len(index) == 0:
        return (window, np.zeros((h, w, 3), np.float32), np.zeros((h, w), np.int16),
                texels.coverage, texels.claims, 0, 0)

    # 1. the low-poly at each covered sample (affine in the sample's pixel position)
    low = ctx["low"]
    layout = low["layout"]

    def low_attribute(rows):
        return [np.take(low["k0"][r], f) + px * np.take(low["kx"][r], f) + py * np.take(low["ky"][r], f)
                for r in range(rows.start, rows.stop)]

    position = low_attribute(layout["position"])  # 3 x (N,)
    normal = _unit3(*low_attribute(layout["normal"]))  # 3 x (N,), unit

    # 2. projection rays and the chosen hit
    cage = low_attribute(layout["cage"]) if "cage" in layout else None
    hit, high_face, high_bary = _project(position, normal, cage, ctx)
    del position, cage

    # 3. the high-poly's normal at the hit
    hf = np.where(hit, high_face, 0)
    n0, n1, n2 = ctx["high_normals"]
    if n1 is None:
        hx, hy, hz = (np.take(n0[c], hf) for c in range(3))
    else:
        b1, b2 = high_bary[:, 0], high_bary[:, 1]
        hx, hy, hz = _unit3(*(np.take(n0[c], hf) + b1 * np.take(n1[c], hf) + b2 * np.take(n2[c], hf)
                              for c in range(3)))

    # 4. into the low's tangent frame (Gram-Schmidt of the interpolated frame), or keep object space
    nx, ny, nz = normal
    if ctx["space"] == "tangent":
        tx, ty, tz = low_attribute(layout["tangent"])
        along = tx * nx + ty * ny + tz * nz
        tx, ty, tz = _unit3(tx - along * nx, ty - along * ny, tz - along * nz)
        w_sign = np.take(low["sign"], f)
        bx = w_sign * (ny * tz - nz * ty)
        by = w_sign * (nz * tx - nx * tz)
        bz = w_sign * (nx * ty - ny * tx)
        value = (hx * tx + hy * ty + hz * tz, hx * bx + hy * by + hz * bz, hx * nx + hy * ny + hz * nz)
    else:
        value = (hx, hy, hz)

    # 5. average the sub-samples that hit, per texel (bincount sums in a fixed order), renormalise
    texel = index[hit] // s2
    total = [np.bincount(texel, weights=v[hit], minlength=h * w) for v in value]
    hit_count = np.bincount(texel, minlength=h * w).astype(np.int16).reshape(h, w)
    normals = np.stack(_unit3(*total), axis=-1).reshape(h, w, 3).astype(np.float32)
    return window, normals, hit_count, texels.coverage, texels.claims, len(index), int(np.count_nonzero(~hit))


def _rays(components, scale=1.0, offset=None, offset_scale=0.0):
    """(N, 3) float32 C-contiguous rays from component arrays: scale * a (+ offset_scale * b)."""
    out = np.empty((len(components[0]), 3), dtype=np.float32)
    for k in range(3):
        if offset is None:
            out[:, k] = components[k] if scale == 1.0 else scale * components[k]
        else:
            out[:, k] = scale * components[k] + offset_scale * offset[k]
    return out


def _project(position, normal, cage, ctx):
    """Cast the projection rays of N samples and pick one hit each (see RAY RULES).

    position, normal : 3 x (N,) float64 components (normal unit); cage : 3 x (N,) or None.
    Returns hit (N,) bool, face (N,) int64, bary (N, 2) float64.
    """
    caster, front, back = ctx["caster"], ctx["front"], ctx["back"]
    if ctx["rule"] == "cage":
        offset = [p - c for p, c in zip(position, cage)]
        depth = np.sqrt(sum(o * o for o in offset))
        ok = depth > 0
        inv = 1.0 / np.where(ok, depth, 1.0)
        direction = [np.where(ok, o * inv, -n) for o, n in zip(offset, normal)]
        hit, _, face, bary = caster.intersect(_rays(cage), _rays(direction), 0.0, depth + back, threads=1)
        return hit, face, bary
    inward = _rays(normal, -1.0)
    if ctx["rule"] == "first":
        origin = _rays(position, 1.0, normal, front)
        hit, _, face, bary = caster.intersect(origin, inward, 0.0, front + back, threads=1)
        return hit, face, bary
    # nearest: inward and outward from the surface point, the smaller distance wins
    origin = _rays(position)
    if back > 0:
        hit, t_in, face, bary = caster.intersect(origin, inward, 0.0, back, threads=1)
    else:
        hit, t_in, face, bary = (np.zeros(len(origin), bool), np.full(len(origin), np.inf),
                                 np.full(len(origin), -1, np.int64), np.zeros((len(origin), 2)))
    if front > 0:
        # an outward hit only wins when closer than the inward one: cap the ray there (shorter
        # rays traverse less of the BVH)
        np.negative(inward, out=inward)
        hit_out, t_out, face_out, bary_out = caster.intersect(origin, inward, 0.0, np.minimum(t_in, front),
                                                              threads=1)
        outward = hit_out & (t_out < t_in)  # t = inf on a miss
        hit |= hit_out
        face[outward] = face_out[outward]
        bary[outward] = bary_out[outward]
    return hit, face, bary
