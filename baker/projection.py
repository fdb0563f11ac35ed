"""High -> low projection: normal maps (tangent or object space), signed distances (height and
displacement maps) and the high-poly hit points (for AO at the hits), all from one set of rays.

`project` is the core; `bake_normal_map` is a thin wrapper that asks it for the normal map only.
A bake, step by step (per tile of texels, tiles in parallel):
1. Rasterise the low-poly's UVs (baker.texels): the covered S x S sub-samples of every texel, as
   spans (runs of samples of one sample row in one face).
2. Interpolate the low-poly at each sample: position P, normal N and tangent T (unnormalised,
   straight from the vertex attributes, as a vertex shader passes them), handedness w of the face.
   Every attribute is affine over a face in pixel space, a = k0 + px kx + py ky: per span
   k0 + py ky (py is the span's row), per sample one multiply-add in float32.
3. Cast the projection rays (baker.raycast, Embree) and pick one hit per sample, see RAY RULES.
   The sample's signed distance d: the hit is P + d a along the ray axis a (a = n = N/|N| for
   'nearest' and 'first'; from P towards the cage point with a cage), positive outward.
4. The high-poly's shading normal h at the hit: its corner normals interpolated
   (``high_normals='smooth'``: the given ``high['corner_normals']``, e.g. the file's, see
   baker.mesh.shading; else angle-weighted, split at edges sharper than ``sharp_angle``, see
   baker.mesh.corner_normals) or the hit face's normal (``'face'``), unit length.
5. Tangent space: per sample, n = normalize(N), t = normalize(T - (T.n) n), b = w (n x t)
   (Gram-Schmidt of the interpolated, unnormalised vertex frame: what an engine's pixel shader
   rebuilds from the interpolated glTF NORMAL / TANGENT; B = w N x T as in baker.conventions), and
   h is stored as (h.t, h.b, h.n). Object space stores h itself.
6. Per texel, over the sub-samples that hit: the mean of those vectors, renormalised, encoded
   RGB = (n + 1)/2 (baker.conventions.encode_normals; 'directx' flips green); the mean signed
   distance; the mean hit point P + d a and the mean h (renormalised).
   ADAPTIVE SUPERSAMPLING (``adaptive`` > 0, S > 1): a centre pass first bakes one ray a texel
   (steps 1-6 at S = 1); `_smooth_texels` marks the texels whose centre values and those of their
   8 neighbours all hit and bend by at most ``adaptive`` degrees along the row, the column and
   both diagonals; the S x S pass then leaves those texels' samples out of its spans (the
   rasteriser's ``skip``: the others keep their spans, so they are computed exactly as in the
   full bake) and they keep the centre values (the stores leave them). docs/normal_bake.md has the bound and the measurements.
7. Texels none of whose rays hit are filled from neighbouring texels inside the UV islands; then
   `padding` rings of dilation outside them (baker.texels.Dilation, one copy list for the normal
   and the distance maps; the padding rings depend on the UV layout only, so they are computed
   from the start in a thread of their own, `_padding_copies`). The hit maps are not filled:
   they come with their valid mask.

RAY RULES (``rule``; distances in mesh units, the config layer converts % of the diagonal):
- ``'nearest'`` (default): the hit of smallest |signed distance| along the normal line within
  [-back, front] (inward on a tie): the high-poly surface nearest the low-poly surface, so other
  parts of the high-poly that lie within ``front`` (an ear over a head, a leg beside a belly)
  cannot capture the ray. Measured on the spot pair (front = back = 0.1, 3.8% of its diagonal),
  see docs/normal_bake.md. The two-ray form: casts from P inward (-n) up to ``back`` and outward
  (+n) up to ``front`` (capped at the inward hit's distance, since only a closer outward hit can
  win), d = -t for the inward hit, +t for the outward one. Cast that way it costs 2 rays a
  sample; baker first casts ONE ray over the whole segment, from P - back*n outward or from
  P + front*n inward, whichever side the two-ray rule found the hit on at the centre of the
  sample's cell of a coarse grid (8 x 8 samples a cell, `_nearest_side_map`): the first
  surface met from that side is the nearest whenever it lies on that side (no surface between
  it and P), and only samples whose first hit lay on the other side take the two-ray form
  (bunny, 2048², 4 samples: 4% of them; 1.11 rays a sample with the map's own). Same hits
  (tests/test_normal_bake.py compares both on layered scenes); the cost, not the result,
  depends on the map.
- ``'first'``: one cast from P + front*n towards -n up to front + back; the first surface met wins,
  d = front - t. This is what Blender's "extrusion" cage and xNormal do: cheaper (one ray) and
  fine when the distances are small, but a large ``front`` lets outlying parts of the high-poly in.
- With ``cage_positions`` (a cage mesh of the low-poly's topology): one cast from the interpolated
  cage point C towards P (direction normalize(P - C)) up to |P - C| + back, first hit wins (the
  cage is the user's statement of where rays start; ``rule`` is then ignored and must not be set).
  d = |P - C| - t: the hit's signed position on the ray line relative to P, positive towards the
  cage (where P = C the ray runs along -n and d = -t). With ``cage_faces`` (bake groups' own
  cages) only the samples of those low faces cast from the cage; the others follow ``rule``.

PRECISION. Tables are built in float64; per-sample arithmetic runs in float32, the precision
Embree takes and returns (positions and t are float32 at the Embree boundary anyway): measured on
the analytic height field, normals within 0.02 deg and heights within 1e-4 of the amplitude of
the closed forms (tests/test_normal_bake.py, tests/test_height.py). Per-texel sums are float64.
Every value depends only on its sample's global index, and sums run in a fixed order, so results
are bit-identical whatever the tile size or thread count, and the normal map is the same whether
or not distances and hits are asked for.
"""

import threading
import time
from concurrent.futures import Future
from dataclasses import dataclass

import numba
import numpy as np

from baker.conventions import encode_normals
from baker.mesh import corner_normals, face_normals
from baker.parallel import default_threads, map_chunks
from baker.raycast import EmbreeCaster, GroupedCaster
from baker.texels import Dilation, UVRasterizer, copy_texels, run_tiles, tile_grid

SPACES = ("tangent", "object")
CONVENTIONS = ("opengl", "directx")
HIGH_NORMALS = ("smooth", "face")
RULES = ("nearest", "first")
SAMPLES_PER_TILE = 1 << 16  # tile edge = sqrt(this) / supersample texels (small tiles balance workers)
F32 = np.float32


@dataclass(frozen=True)
class Projection:
    """What `project` returns; shapes and meanings in its docstring."""

    normal: np.ndarray | None
    distance: np.ndarray | None
    hit_position: np.ndarray | None
    hit_normal: np.ndarray | None
    hit_valid: np.ndarray | None
    covered: np.ndarray
    metrics: dict
    hit_face: np.ndarray | None = None
    hit_bary: np.ndarray | None = None


def project_points(caster, points, normals, *, front, back, rule="nearest", groups=None):
    """The projection's ray rule (RAY RULES: 'nearest' or 'first') at arbitrary low-poly points:
    points, normals (N, 3) (normals unit) -> hit (N,) bool, face (N,) int32, b1, b2, signed
    distance (N,) float32, the same hits a bake's sample there finds. caster : EmbreeCaster over
    the high-poly (a GroupedCaster with groups (N,) int32, each point's bake group); front, back in
    mesh units, each a number or (N,) per point."""
    points, normals = np.asarray(points, F32), np.asarray(normals, F32)
    n = len(points)
    groups = None if groups is None else np.ascontiguousarray(groups, np.int32)
    front, back = (np.broadcast_to(np.asarray(d, np.float64), (n,)) for d in (front, back))
    if rule == "first":
        origin = np.ascontiguousarray(points + front.astype(F32)[:, None] * normals)
        face, t, b1, b2 = _trace(caster, origin, np.ascontiguousarray(-normals), (front + back).astype(F32), groups)
        return face >= 0, face, b1, b2, front.astype(F32) - t
    if rule != "nearest":
        raise ValueError(f"project_points: rule must be 'nearest' or 'first' (got {rule!r})")
    attributes = np.ascontiguousarray(np.concatenate([points, normals], axis=1).T)
    return _nearest_two_rays(attributes, np.arange(n), caster, front, back, groups)


def shaded(mesh, shading):
    """`project`'s ``high`` dict and ``high_normals`` for a welded mesh (baker.mesh.Mesh) shaded as a
    baker.mesh.Shading of it (same face order) says."""
    high = {"positions": mesh.positions, "faces": mesh.faces, "normals": shading.normals,
            "normal_faces": shading.faces}
    return high, "face" if shading.normals is None else "smooth"


def bake_normal_map(low, high, *, height, width, supersample=2, space="tangent", convention="opengl",
                    front, back, cage_positions=None, high_normals="smooth", sharp_angle=None,
                    padding=16, rule=None, adaptive=0.0, progress=None, threads=None, caster=None, tile=None):
    """Bake a normal map of ``high`` onto the UV layout of ``low`` (`project` with normal only).

    Arguments as for `project`; space : 'tangent' | 'object'; convention : 'opengl' | 'directx'.
    Returns map (H, W, 3) float32 encoded colours in [0, 1] (row 0 = top = v near 1), covered (H, W)
    bool, metrics dict (see `project`).
    """
    result = project(low, high, height=height, width=width, supersample=supersample, front=front,
                     back=back, cage_positions=cage_positions, rule=rule, high_normals=high_normals,
                     sharp_angle=sharp_angle,
                     padding=padding, normal=dict(space=space, convention=convention), adaptive=adaptive,
                     progress=progress, threads=threads, caster=caster, tile=tile)
    return result.normal, result.covered, result.metrics


def project(low, high, *, height, width, supersample=2, front, back, cage_positions=None, cage_faces=None,
            rule=None, high_normals="smooth", sharp_angle=None, padding=16, normal=None, distance=False,
            hits=False, hit_faces=False, adaptive=0.0, progress=None, threads=None, caster=None, tile=None,
            low_groups=None):
    """Project ``high`` onto the UV layout of ``low``: normal map, signed distances, hit points.

    low  : dict of arrays: positions (V, 3), faces (F, 3), normals (V, 3) unit, uv (V, 2) bottom-left
           origin, tangents (V, 4) (xyz unit, w = +-1, B = w N x T; needed for a tangent-space map).
    high : dict of arrays: positions (Vh, 3), faces (Fh, 3), and optionally the shading normals:
           corner_normals (Fh, 3, 3), or normals (N, 3) with normal_faces (Fh, 3) indices into
           them (default: faces), unit (default: angle-weighted smooth normals,
           baker.mesh.corner_normals, split at ``sharp_angle``).
    height, width : map size in texels. supersample : S, S x S rays per texel.
    front, back : ray distances in mesh units outside / inside the low-poly surface (see RAY RULES):
           numbers, or (F,) arrays, one per low-poly face (per-group distances of bake groups).
    cage_positions : optional (V, 3) cage vertex positions, same topology as low.
    cage_faces : optional (F,) bool with cage_positions: the low faces whose rays start from the
           cage (bake groups' own cages), the others' by ``rule``; None: every face's.
    rule : 'nearest' (default) | 'first'; see RAY RULES.
    high_normals : 'smooth' (interpolated vertex normals) | 'face' (faceted high-polys).
    sharp_angle : degrees; with 'smooth' and no normals in ``high``, edges whose faces' normals
           differ by more than this split the vertex normals (None: never split).
    padding : dilation rings (texels) outside the UV islands for the normal and distance maps.
    normal : None (no normal map) or dict(space='tangent' | 'object', convention='opengl' | 'directx').
    distance : bool, bake the signed distance map. hits : bool, return the per-texel hit maps.
    hit_faces : bool, return each texel's one hit on the high-poly (face and barycentrics), for
           maps that read the high-poly's own attributes there (material, UVs, vertex colours).
    adaptive : tolerance in degrees (0: S x S rays in every texel): one ray a texel first, then
           S x S rays only in the texels where that map bends by more than this; the others keep
           their centre value, within adaptive / 4 of the S x S mean (see ADAPTIVE SUPERSAMPLING).
    progress : optional callable(done, total), called from this thread (tiles; thousandths of the
           work for an adaptive bake).
    threads : tile workers (default: one per core); results do not depend on it.
    caster : optional EmbreeCaster already built over high (positions, faces), to share it.
    tile : tile edge in texels (default: 2^16 samples per tile); results do not depend on it.
    low_groups : optional (F,) int32, each low-poly face's bake group (< 0: none, its rays miss),
           with ``caster`` a baker.raycast.GroupedCaster over high's faces in the same groups:
           the rays of a low face see only its group's high faces.

    Returns a Projection:
      normal       : (H, W, 3) float32 encoded colours in [0, 1] (row 0 = top = v near 1), or None;
                     missed texels filled, `padding` rings, flat beyond ((0.5, 0.5, 1) in tangent
                     space, (0.5, 0.5, 0.5) in object space);
      distance     : (H, W) float32 signed distance along the ray axis in mesh units (positive
                     outward), mean over the texel's hitting sub-samples, filled and padded like the
                     normal map, 0 beyond; or None;
      hit_position : (H, W, 3) float32 mean hit point (mesh units), 0 where not hit_valid; or None;
      hit_normal   : (H, W, 3) float32 mean high-poly shading normal at the hits, renormalised,
                     object space, 0 where not hit_valid; or None;
      hit_valid    : (H, W) bool, texels with at least one hitting sub-sample (None without hits
                     and hit_faces);
      hit_face     : (H, W) int32 with hit_faces (else None): the high-poly face hit by the texel's
                     hitting sub-sample nearest its centre (the first in sample order among equally
                     near ones; at S = 1 the centre's), -1 where none hit; not filled;
      hit_bary     : (H, W, 2) float32 that hit's barycentrics (b1, b2): the hit point is
                     (1 - b1 - b2) v0 + b1 v1 + b2 v2 of the face's corners; 0 where hit_face < 0;
      covered      : (H, W) bool, texels the UV layout covers (any sub-sample);
      metrics      : dict covered_texels, overlapping_texels, overlap_fraction (UV texels claimed
                     twice, at any sub-sample), rays (cast into Embree, probes included:
                     1 to 3 a sample with 'nearest', 1 with 'first'), sample_rays (covered sub-samples), missed_rays (sub-samples without
                     a hit), miss_fraction (missed_rays / sample_rays), missed_texels (covered
                     texels with no hit, filled from neighbours), missed_texel_fraction,
                     texels_with_misses (covered texels where at least one sub-sample missed),
                     unfilled_texels (covered texels no fill reached: only when nothing hit in an
                     island), rays_per_s (rays / wall_s), embree_time_s (time inside Embree calls
                     summed over workers, and the BVH build when no caster is given), embree_cpu_s (their CPU time), tile_time_s (time in tile workers, summed),
                     finish_time_s (fill, padding and outputs after the tiles), wall_s (including
                     the BVH build when no caster is given), threads, supersample, adaptive (the
                     tolerance used; 0 at S = 1), refined_texels (covered texels cast S x S: all of
                     them without adaptive), refined_fraction, rule ('nearest' | 'first' | 'cage'),
                     cage_faces (with ``cage_faces``: how many faces cast from the cage),
                     and with distance: distance_min, distance_max (over texels with a hit; 0 when
                     none). With adaptive, sample_rays still counts every covered sub-sample and
                     missed_rays the misses of the refined texels (a smooth texel's centre ray
                     and those of its 8 neighbours hit), so miss_fraction estimates the full
                     bake's; rays counts what was cast.
    """
    began = time.perf_counter()
    faces_count = len(low["faces"])
    front, back = (np.array(np.broadcast_to(np.asarray(d, np.float64), (faces_count,))) for d in (front, back))
    space, convention = _check_options(normal, distance, hits or hit_faces, high_normals, rule, cage_positions,
                                       cage_faces, supersample, padding, front, back, adaptive)
    rule = "cage" if cage_positions is not None and cage_faces is None else (rule or "nearest")
    caged = None if cage_faces is None else np.asarray(cage_faces, bool).reshape(-1)
    if caged is not None and len(caged) != faces_count:
        raise ValueError(f"project: cage_faces must have one flag per low face ({faces_count}); got {len(caged)}")
    s = int(supersample)
    threads = max(1, int(threads or default_threads()))
    adaptive = float(adaptive) if s > 1 else 0.0

    # 1. computed once: the high's normals and BVH (shared by both passes; the BVH is usually
    #    given, built by the job), and beside them in a thread of its own the padding copies,
    #    which depend on the UV layout only
    padding_job = _start(threads > 1, _padding_copies, low, height, width, s, int(padding)) if padding else None
    high_positions = np.asarray(high["positions"], np.float64)
    high_faces = np.asarray(high["faces"], np.int64)
    if high_normals == "face":
        high_table = _high_normal_table(None, face_normals=face_normals(high_positions, high_faces))
    else:
        high_table = _high_normal_table(*_high_shading_normals(high, high_positions, high_faces, sharp_angle))
    built = caster is None
    if low_groups is not None and not isinstance(caster, GroupedCaster):
        raise ValueError("project: low_groups needs a GroupedCaster over the high-poly's groups")
    if built:
        caster = EmbreeCaster(high_positions, high_faces, threads=threads)
    embree_before, rays_before = caster.embree_seconds, caster.rays_cast
    embree_cpu_before = getattr(caster, "embree_cpu_seconds", 0.0)
    # per low face, float32 as the rays take them (the whole segment's length rounded once, as one sum)
    shared = dict(caster=caster, rule=rule, front=front.astype(F32), back=back.astype(F32),
                  span=(front + back).astype(F32), uniform=bool((front == front[0]).all() and (back == back[0]).all()),
                  space=space,
                  convention=convention, high_normals=high_table, threads=threads, tile=tile,
                  height=height, width=width, hit_faces=bool(hit_faces), caged=caged,
                  low_groups=None if low_groups is None else np.ascontiguousarray(low_groups, np.int32))

    # 2. adaptive: one ray a texel first, then S x S only where that map is not smooth
    def side_map(samples):  # where 'nearest' casts from (only the cost depends on it)
        return (_nearest_side_map(low, caster, shared["front"], shared["back"], height, width, samples, threads,
                                  shared["low_groups"])
                if rule == "nearest" else None)

    centre = smooth = None
    centre_sides = rule == "nearest" and bool((front > 0).all() and (back > 0).all())
    if adaptive > 0:
        centre = _bake_pass(low, cage_positions, 1, shared, distance=distance or rule == "nearest",
                            hits=hits or distance or hit_faces, progress=_part(progress, 0), side=side_map(1),
                            want_sides=centre_sides)
        smooth = _smooth_texels(centre, adaptive, distance, threads)
        del centre["covered"]  # the S x S pass gives it
    if centre is not None and centre_sides:
        side = _centre_side_map(centre)
    else:
        side = side_map(s)
    result = _bake_pass(low, cage_positions, s, shared, distance=distance, hits=hits,
                        progress=_part(progress, 1 if centre is not None else None), side=side,
                        centre=centre, smooth=smooth)
    out, count, covered, totals = (result[k] for k in ("out", "count", "covered", "totals"))

    # 3. misses: fill from neighbours inside the islands, then the padding copies (their sources
    #    are covered texels, whose values are final once filled). Only if some island had no hit
    #    at all does the padding have to start from the filled texels instead of the covered ones.
    finish_began = time.perf_counter()
    valid = count > 0
    fill = Dilation(valid).grow(None, within=covered)
    filled = fill.sources()  # the missed texels (covered, no hit) reached from a hit
    unfilled = totals["missed_texels"] - len(filled[0])
    padded = None if padding_job is None else padding_job.result()  # (dst, src) of the rings
    if padded is not None and unfilled:
        filled, padded = fill.grow(int(padding)).sources(), None
    for key in ("normal", "distance"):
        if out[key] is not None:
            copy_texels(out[key], *filled)
            if padded is not None:  # in two halves, in parallel (disjoint texels, sources not among them)
                half = len(padded[0]) // 2
                job = _start(threads > 1, copy_texels, out[key], padded[0][:half], padded[1][:half])
                copy_texels(out[key], padded[0][half:], padded[1][half:])
                job.result()

    covered_texels, missed_texels = totals["covered_texels"], totals["missed_texels"]
    overlapping = totals["overlapping_texels"]
    if centre is not None:
        totals["tile_time_s"] += centre["totals"]["tile_time_s"]
    refined = covered_texels - (0 if smooth is None else int(np.count_nonzero(smooth)))  # smooth texels are covered
    metrics = dict(
        covered_texels=covered_texels,
        overlapping_texels=overlapping,
        overlap_fraction=overlapping / covered_texels if covered_texels else 0.0,
        rays=int(caster.rays_cast - rays_before),
        sample_rays=totals["sample_rays"],
        missed_rays=totals["missed_rays"],
        miss_fraction=totals["missed_rays"] / totals["sample_rays"] if totals["sample_rays"] else 0.0,
        missed_texels=missed_texels,
        missed_texel_fraction=missed_texels / covered_texels if covered_texels else 0.0,
        texels_with_misses=totals["texels_with_misses"],
        unfilled_texels=unfilled,
        refined_texels=refined,
        refined_fraction=refined / covered_texels if covered_texels else 0.0,
        embree_time_s=float(caster.embree_seconds - embree_before + (caster.build_seconds if built else 0.0)),
        embree_cpu_s=float(getattr(caster, "embree_cpu_seconds", 0.0) - embree_cpu_before),
        tile_time_s=totals["tile_time_s"],
        threads=threads,
        supersample=s,
        adaptive=adaptive,
        rule=rule,
    )
    if caged is not None:
        metrics["cage_faces"] = int(np.count_nonzero(caged))
    if distance:
        hit_distances = out["distance"][valid]
        metrics["distance_min"] = float(hit_distances.min()) if len(hit_distances) else 0.0
        metrics["distance_max"] = float(hit_distances.max()) if len(hit_distances) else 0.0
    wall = time.perf_counter() - began
    metrics["finish_time_s"] = time.perf_counter() - finish_began
    metrics["wall_s"] = wall
    metrics["rays_per_s"] = metrics["rays"] / wall if wall > 0 else 0.0
    return Projection(normal=out["normal"], distance=out["distance"], hit_position=out["hit_position"],
                      hit_normal=out["hit_normal"], hit_valid=valid if hits or hit_faces else None, covered=covered,
                      metrics=metrics, hit_face=out["hit_face"], hit_bary=out["hit_bary"])


def _part(progress, part):
    """progress for one pass of an adaptive bake, in thousandths: the centre pass reports the
    first tenth, the S x S pass the rest (part None: a bake of one pass)."""
    if progress is None or part is None:
        return progress
    if part == 0:
        return lambda done, total: progress(done * 100 // total, 1000)
    return lambda done, total: progress(100 + done * 900 // total, 1000)


def _bake_pass(low, cage_positions, s, shared, *, distance, hits, progress, side=None,
               centre=None, smooth=None, want_sides=False):
    """Rasterise at S x S and run the tiles; each writes its own window of the full-size maps.

    With ``smooth`` (H, W) bool (adaptive, see _smooth_texels), those texels cast no rays and take
    the ``centre`` pass's values. Returns dict out {normal, distance, hit_position, hit_normal}
    images (None where not asked), count (H, W) int32 hitting sub-samples, covered (H, W) bool,
    totals (sums of the tiles' counts), sides (the centre pass's side map with want_sides, else None)."""
    height, width, threads = shared["height"], shared["width"], shared["threads"]
    # tiles of ~SAMPLES_PER_TILE cast samples (adaptive: of the refined texels' only)
    cast = 1.0 if smooth is None else max(1.0 / (s * s), 1.0 - np.count_nonzero(smooth)
                                          / max(1, np.count_nonzero(centre["count"])))
    tile = int(shared["tile"] or max(16, int(np.sqrt(SAMPLES_PER_TILE / cast)) // s))
    raster = UVRasterizer(low["uv"], low["faces"], height, width, supersample=s)
    low_table = _low_face_table(low, cage_positions, raster.bary_maps, need_frame=shared["space"] == "tangent")
    # the one-ray cast's side map as the kernel reads it: cells, rows, cols ('first': one cell, -1)
    side = side or dict(constant=F32(-1.0))
    low_table["side"] = ((np.array([side["constant"]], np.int8), 1, 1) if "constant" in side
                         else (side["side"], side["rows"], side["cols"]))
    def image(key, channels, dtype=np.float32):
        # adaptive: the S x S pass writes into the centre pass's own images, leaving the smooth
        # texels' values (and hit counts) as the centre pass wrote them
        if centre is not None and centre["out"][key] is not None:
            return centre["out"][key]
        return np.empty((height, width, channels) if channels > 1 else (height, width), dtype)

    out = dict(
        normal=image("normal", 3) if shared["space"] else None,
        distance=image("distance", 1) if distance else None,
        hit_position=image("hit_position", 3) if hits else None,
        hit_normal=image("hit_normal", 3) if hits else None,
        hit_face=image("hit_face", 1, np.int32) if shared["hit_faces"] else None,
        hit_bary=image("hit_bary", 2) if shared["hit_faces"] else None)
    count = centre["count"] if centre is not None else np.zeros((height, width), np.int32)
    covered = np.empty((height, width), bool)
    totals = dict(sample_rays=0, missed_rays=0, texels_with_misses=0, covered_texels=0, overlapping_texels=0,
                  missed_texels=0, tile_time_s=0.0)
    tiles = tile_grid(height, width, tile)
    encoding = (_encoding(shared["convention"], shared["space"]) if shared["space"]
                else (np.zeros(3), np.zeros(3), np.zeros(3, F32)))
    # the workers write their own windows of these (tiles never overlap); the centre pass of
    # 'nearest' also writes the side map the S x S pass casts from (see _centre_side_map)
    sides = np.empty((height, width), np.int8) if want_sides else None
    context = dict(shared, raster=raster, low=low_table, distance=bool(distance), hits=bool(hits), encoding=encoding,
                   space_code={"tangent": 1, "object": 2}.get(shared["space"], 0), out=out, count=count,
                   sides=sides, covered=covered,
                   supersample=s, centre=centre, smooth=smooth)

    def store(result):
        for key in totals:
            totals[key] += result[key]

    run_tiles(_project_tile, tiles, context, store, threads=threads, progress=progress)
    return dict(out=out, count=count, covered=covered, totals=totals, sides=sides)


def _smooth_texels(centre, tolerance, distance, threads, band=128):
    """(H, W) bool: texels whose one-ray-a-texel values bend by at most ``tolerance`` degrees.

    A texel is smooth when its centre ray and those of its 8 neighbours hit, and along each of
    the 4 lines through it (row, column, 2 diagonals) the unit vector n of the normal map (the
    hit normal without a normal map) bends by at most the tolerance: |n_a + n_b - 2 n| / 2 <=
    tolerance (radians), the deviation of the centre from the mean of the two opposite
    neighbours (to first order the angle between them); and with ``distance``, the height
    field's |d_a + d_b - 2 d| <= tan(tolerance) |p_a - p_b| / 2 over the hit points' spacing.
    The S x S mean of a field that bends by a across a texel lies within a / 4 of its centre
    value (a kink through the centre; a / 12.8 for a smooth quadratic at S = 4), so smooth texels
    keep their centre value. Computed in bands of rows (`_smooth_rows`), in parallel."""
    count = centre["count"]
    height, width = count.shape
    encoded = centre["out"]["normal"] is not None
    vectors = centre["out"]["normal"] if encoded else centre["out"]["hit_normal"]
    # encoded colours c = (n + 1) / 2 per channel (a flipped channel keeps the norms), so
    # |n_a + n_b - 2 n| / 2 = |c_a + c_b - 2 c|
    limit = np.radians(tolerance) * (1.0 if encoded else 2.0)
    smooth = np.zeros((height, width), bool)  # the map's border texels lack neighbours: never smooth
    empty = np.empty((0, 0), F32)
    d = centre["out"]["distance"] if distance else empty
    p = centre["out"]["hit_position"] if distance else empty[..., None]

    def rows(r0):
        _smooth_rows(r0, min(height - 1, r0 + band), count, vectors, F32(limit * limit), bool(distance), d, p,
                     F32(np.tan(np.radians(tolerance)) / 2), smooth)

    starts = range(1, height - 1, band)
    for _ in map_chunks(rows, starts, threads=threads):
        pass
    return smooth


def _centre_side_map(centre):
    """The 'nearest' side map at texel resolution from the centre pass: -1 where the texel's
    centre hit is inward (d < 0), else +1 (texels whose centre ray missed too: their rays mostly
    miss again, and a wrong side only costs the two-ray follow-up, see _nearest_side_map). The
    centre pass's tiles write it (`_store_sides`)."""
    sides = centre.pop("sides")
    return dict(side=sides.reshape(-1), rows=sides.shape[0], cols=sides.shape[1])


def _padding_copies(low, height, width, supersample, pixels):
    """The padding copies (dst, src flat texel indices) of ``pixels`` rings round the texels the
    low-poly's UVs cover at S x S sub-samples."""
    covered = UVRasterizer(low["uv"], low["faces"], height, width, supersample=supersample).covered()
    return Dilation(covered).grow(pixels).sources()


def _start(background, work, *args, **kwargs):
    """work(*args, **kwargs) in a thread of its own when ``background`` (compiled kernels and
    Embree release the GIL), else now. Returns a Future."""
    future = Future()

    def run():
        try:
            future.set_result(work(*args, **kwargs))
        except BaseException as error:  # re-raised by future.result() in the caller
            future.set_exception(error)

    if background:
        threading.Thread(target=run, name="baker-" + work.__name__, daemon=True).start()
    else:
        run()
    return future


def _check_options(normal, distance, hits, high_normals, rule, cage_positions, cage_faces, supersample, padding,
                   front, back, adaptive):
    """Every option is read: unknown values and meaningless combinations are errors.
    Returns (space, convention), both None without a normal map."""
    space = convention = None
    if normal is not None:
        unknown = set(normal) - {"space", "convention"}
        if unknown:
            raise ValueError(f"project: unknown normal option(s) {', '.join(sorted(unknown))}")
        space, convention = normal.get("space", "tangent"), normal.get("convention", "opengl")
        for name, value, allowed in (("space", space, SPACES), ("convention", convention, CONVENTIONS)):
            if value not in allowed:
                raise ValueError(f"project: normal {name} must be one of {', '.join(allowed)} (got {value!r})")
        if space == "object" and convention == "directx":
            raise ValueError("project: convention 'directx' flips the tangent-space green axis; "
                             "it has no meaning for space='object'")
    if normal is None and not distance and not hits:
        raise ValueError("project: nothing to bake (ask for normal=..., distance=True or hits=True)")
    if high_normals not in HIGH_NORMALS:
        raise ValueError(f"project: high_normals must be one of {', '.join(HIGH_NORMALS)} (got {high_normals!r})")
    if rule is not None and rule not in RULES:
        raise ValueError(f"project: rule must be one of {', '.join(RULES)} (got {rule!r})")
    if rule is not None and cage_positions is not None and cage_faces is None:
        raise ValueError("project: with a cage the first hit from the cage is used; do not set rule")
    if cage_faces is not None and cage_positions is None:
        raise ValueError("project: cage_faces says which faces cast from cage_positions; give them")
    if int(supersample) < 1 or int(padding) < 0:
        raise ValueError(f"project: supersample must be >= 1 and padding >= 0 "
                         f"(got {supersample}, {padding})")
    if not (np.isfinite(adaptive) and 0 <= adaptive < 90):
        raise ValueError(f"project: adaptive must be a tolerance in degrees in [0, 90) (got {adaptive})")
    bad = ~(np.isfinite(front) & np.isfinite(back)) | (front < 0) | (back < 0) | (front + back <= 0)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise ValueError(f"project: front and back must be finite, >= 0 and not both 0 "
                         f"(got front={front[k]}, back={back[k]} at low face {k})")
    return space, convention


def _high_shading_normals(high, positions, faces, sharp_angle):
    """The high-poly's shading normals as (normals (N, 3), index (Fh, 3) into them): the given
    vertex or corner normals, else angle-weighted smooth normals split at edges sharper than
    sharp_angle."""
    if high.get("corner_normals") is not None:
        corners = np.asarray(high["corner_normals"]).reshape(-1, 3)
        return corners, np.arange(len(corners)).reshape(-1, 3)
    if high.get("normals") is not None:
        index = high.get("normal_faces")
        return np.asarray(high["normals"]), faces if index is None else np.asarray(index)
    corners = corner_normals(positions, faces, sharp_angle).reshape(-1, 3)
    return corners, np.arange(len(corners)).reshape(-1, 3)


def _low_face_table(low, cage_positions, bary_maps, *, need_frame):
    """The low-poly's attributes as per-face affine functions of the sample's pixel position.

    Every interpolated attribute is affine over a face in UV space: with the rasteriser's maps
    (b1, b2) = M[f] (px, py, 1) and corners a0, a1, a2, value = a0 + b1 (a1 - a0) + b2 (a2 - a0)
    = k0 + px kx + py ky. Computed once (float64), so a sample costs one multiply-add per component.
    Returns dict k0, ky: (C, F) float64 and kx: (C, F) float32 (component-major), rows: position
    0:3, normal 3:6, then tangent xyz 6:9 (tangent space), then cage (3); layout {name: slice};
    sign (F,) float32 handedness w of each face (corner mean, 0 -> +1).
    """
    positions = np.asarray(low["positions"], np.float64)
    faces = np.asarray(low["faces"], np.int64)
    columns = [positions, np.asarray(low["normals"], np.float64)]
    layout = dict(position=slice(0, 3), normal=slice(3, 6))
    sign = np.ones(len(faces))
    if need_frame:
        if low.get("tangents") is None:
            raise ValueError("project: a tangent-space normal map needs low['tangents'] (V, 4)")
        tangents = np.asarray(low["tangents"], np.float64)
        columns.append(tangents[:, :3])
        layout["tangent"] = slice(6, 9)
        sign = np.where(tangents[faces, 3].mean(axis=1) < 0, -1.0, 1.0)
    if cage_positions is not None:
        cage = np.asarray(cage_positions, np.float64)
        if cage.shape != positions.shape:
            raise ValueError(f"project: cage positions {cage.shape} must match the low-poly's "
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
    return dict(k0=np.ascontiguousarray(k0.T), kx=np.ascontiguousarray(kx.T, dtype=F32),
                ky=np.ascontiguousarray(ky.T), layout=layout, sign=sign.astype(F32))


def _high_normal_table(normals, index=None, face_normals=None):
    """The high-poly's shading normal as a function of (face, b1, b2), one row per face.

    normals (N, 3) with index (Fh, 3) into them: the corner normals; or face_normals (Fh, 3).
    Returns (Fh, 9) float32 rows (n0, n1 - n0, n2 - n0) of the corner normals, so that
    normal = row[0:3] + b1 row[3:6] + b2 row[6:9] (then normalised); or (Fh, 3) float32 face normals.
    """
    if face_normals is not None:
        return np.ascontiguousarray(face_normals, dtype=F32)
    return _corner_rows(np.ascontiguousarray(normals, dtype=F32), np.ascontiguousarray(index, dtype=np.int64))


@numba.njit(cache=True, nogil=True)
def _corner_rows(normals, index):
    rows = np.empty((len(index), 9), F32)
    for f in range(len(index)):
        a, b, c = index[f, 0], index[f, 1], index[f, 2]
        for j in range(3):
            rows[f, j] = normals[a, j]
            rows[f, 3 + j] = normals[b, j] - normals[a, j]
            rows[f, 6 + j] = normals[c, j] - normals[a, j]
    return rows


def _project_tile(window, ctx):
    """One tile: rasterise, cast, shade, sum per texel, and write the tile's window of the
    full-size maps here in the worker (tiles never overlap). Returns the tile's counts and time.

    The per-sample and per-texel work runs in compiled loops (`_low_samples` before Embree,
    `_shade_and_sum` after it, the `_store_*` kernels; see PER-SAMPLE KERNELS); per-sample arrays are
    component-major float32 (C, N), the rays (N, 3) as Embree takes them.
    """
    began = time.perf_counter()
    row0, col0, h, w = window
    # adaptive: smooth texels cast nothing, they keep the centre pass's values
    smooth = (np.zeros(h * w, bool) if ctx["smooth"] is None
              else ctx["smooth"][row0:row0 + h, col0:col0 + w].reshape(-1))
    texels = ctx["raster"].tile(row0, col0, h, w, skip=smooth)
    spans = texels.spans()
    space = ctx["space_code"]
    if len(spans):
        # 1. the low-poly at each covered sample, and (not with a cage) its ray
        s, low = ctx["supersample"], ctx["low"]
        layout = low["layout"]
        cells, cell_rows, cell_cols = low["side"]
        # each sample's face's distances (one for all: views of one value, no per-sample copies)
        sample_face = (np.repeat(spans.face, spans.length)
                       if ctx["low_groups"] is not None or not ctx["uniform"] or ctx["caged"] is not None else None)
        if ctx["uniform"]:
            n = len(spans)
            front, back = (np.broadcast_to(ctx[key][:1], (n,)) for key in ("front", "back"))
            span = np.full(n, ctx["span"][0], F32)
        else:
            front, back, span = (ctx[key][sample_face] for key in ("front", "back", "span"))
        attributes, origin, direction, side = _low_samples(
            low["k0"], low["kx"], low["ky"], spans.face, spans.row, spans.length, spans.column, col0, s,
            cells, cell_rows, cell_cols, ctx["height"] * s, ctx["width"] * s,
            front, back, ctx["rule"] != "cage")
        # 2. Embree, and the chosen hit: face (-1: none), barycentrics, signed distance, ray axis
        #    (bake groups: each sample's rays in its low face's group)
        groups = None if ctx["low_groups"] is None else ctx["low_groups"][sample_face]
        caged = None if ctx["caged"] is None else ctx["caged"][sample_face]
        face, b1, b2, signed, axis = _cast(attributes, layout, origin, direction, side, ctx, groups, front, back, span,
                                           caged)
        if ctx["hit_faces"]:
            _store_hit_faces(row0, col0, h, w, s, spans.row, spans.length, spans.column, spans.texel, face, b1, b2,
                             smooth, ctx["out"]["hit_face"], ctx["out"]["hit_bary"])
        # 3. per sample the high-poly's shading normal and the values asked for, summed per texel
        sums, hits_per_texel = _shade_and_sum(
            spans.face, spans.length, spans.texel, face, b1, b2, signed, attributes, axis,
            layout["tangent"].start if space == 1 else -1, low["sign"], ctx["high_normals"], space,
            ctx["distance"], ctx["hits"], h * w)
    else:
        values = (3 if space else 0) + ctx["distance"] + 6 * ctx["hits"]
        sums, hits_per_texel = np.zeros((values, h * w)), np.zeros(h * w, np.int64)
        if ctx["hit_faces"]:
            _store_hit_faces(row0, col0, h, w, 1, np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.int64),
                             np.zeros(0, np.int64), np.zeros(0, np.int32), np.zeros(0, F32), np.zeros(0, F32),
                             smooth, ctx["out"]["hit_face"], ctx["out"]["hit_bary"])
    # 4. per texel the means (background where nothing hit) into the maps
    out, c = ctx["out"], 0
    with_misses, missed, covered = _store_counts(row0, col0, hits_per_texel, texels.count, smooth, ctx["count"],
                                                 ctx["covered"])
    if out["normal"] is not None:
        _store_normal(row0, col0, h, w, sums[0:3], hits_per_texel, smooth, *ctx["encoding"], out["normal"])
        c = 3
    if out["distance"] is not None:
        _store_mean(row0, col0, h, w, sums[c:c + 1], hits_per_texel, smooth, False, out["distance"][..., None])
        c += 1
    if out["hit_position"] is not None:
        _store_mean(row0, col0, h, w, sums[c:c + 3], hits_per_texel, smooth, False, out["hit_position"])
        _store_mean(row0, col0, h, w, sums[c + 3:c + 6], hits_per_texel, smooth, True, out["hit_normal"])
    if ctx["sides"] is not None:
        _store_sides(row0, col0, h, w, ctx["count"], out["distance"], ctx["sides"])
    return dict(sample_rays=texels.samples, missed_rays=len(spans) - int(hits_per_texel.sum()),
                texels_with_misses=with_misses, covered_texels=covered, missed_texels=missed,
                overlapping_texels=int(np.count_nonzero(texels.claims >= 2)) if texels.overlapping else 0,
                tile_time_s=time.perf_counter() - began)


def _encoding(convention, space):
    """The normal map's encoding as per-channel affine maps, read off baker.conventions (the one
    place it is written): colour_c = offset_c + scale_c n_c. Returns scale, offset (3,) float64 and
    the background colour (3,) float32 of texels without a value (flat (0, 0, 1) in tangent
    space, 0 in object space)."""
    offset = encode_normals(np.zeros(3), convention=convention)
    scale = np.diagonal(encode_normals(np.eye(3), convention=convention)) - offset
    flat = [0.0, 0.0, 1.0] if space == "tangent" else [0.0, 0.0, 0.0]
    return scale, offset, encode_normals(np.array(flat), convention=convention).astype(F32)


def _rays(*rows):
    """(N, 3) float32 C-contiguous ray array from a (3, N) array or a sum of scaled (3, N) arrays:
    _rays((scale, array), ...)."""
    out = np.empty((rows[0][1].shape[1], 3), F32)
    for k in range(3):
        scale, a = rows[0]
        if scale == 1.0:
            out[:, k] = a[k]
        else:
            np.multiply(a[k], F32(scale), out=out[:, k])
        for scale, a in rows[1:]:
            out[:, k] += F32(scale) * a[k]
    return out


def _cast(attributes, layout, origin, direction, side, ctx, groups, front, back, span, caged=None):
    """Cast the projection rays of N samples and pick one hit each (see RAY RULES).

    attributes : (C, N) float32 from `_low_samples` (normal rows unit); origin, direction (N, 3)
    float32 and side (N,) float32 +-1: the one-ray cast of 'first' (side -1) and 'nearest' (see
    _nearest_side_map); empty with a cage, whose rays are built here. groups : (N,) int32 each
    sample's bake group (ctx's caster a GroupedCaster), or None. front, back, span (N,) float32:
    each sample's ray distances and their sum (the whole segment). caged : (N,) bool, the samples
    that cast from the cage while the others follow the rule (bake groups' cages), or None.
    Returns face (N,) int32 (-1: no hit), b1, b2 (N,) float32, signed distance (N,) float32 and
    the ray axis (3, N) float32 (hit point = P + signed * axis); fields undefined where no hit.
    """
    caster = ctx["caster"]
    if ctx["rule"] == "cage":
        return _cast_cage(attributes, layout, caster, groups, back)
    if caged is None or not caged.any():
        return _cast_rule(attributes, layout, origin, direction, side, ctx, groups, front, back, span)
    # a mix: each sample as its face says (the cage's samples, then the rule's, into one set of arrays)
    n = len(caged)
    face, b1, b2, signed = np.full(n, -1, np.int32), np.zeros(n, F32), np.zeros(n, F32), np.zeros(n, F32)
    axis = np.empty((3, n), F32)
    for cage, index in ((True, np.flatnonzero(caged)), (False, np.flatnonzero(~caged))):
        if not len(index):
            continue
        part = np.ascontiguousarray(attributes[:, index])
        part_groups = None if groups is None else groups[index]
        if cage:
            found = _cast_cage(part, layout, caster, part_groups, back[index])
        else:
            rays = np.ascontiguousarray(origin[index]), np.ascontiguousarray(direction[index])
            found = _cast_rule(part, layout, *rays, side[index], ctx, part_groups, front[index], back[index],
                               span[index])
        face[index], b1[index], b2[index], signed[index] = found[:4]
        axis[:, index] = found[4]
    return face, b1, b2, signed, axis


def _cast_cage(attributes, layout, caster, groups, back):
    """`_cast` from the cage: one ray from the interpolated cage point C towards P, up to |P - C| + back."""
    position, normal, cage = attributes[layout["position"]], attributes[layout["normal"]], attributes[layout["cage"]]
    offset = position - cage
    depth = np.sqrt(offset[0] * offset[0] + offset[1] * offset[1] + offset[2] * offset[2])
    ok = depth > 0
    direction = np.where(ok, offset / np.where(ok, depth, F32(1.0)), -normal)
    tfar = depth + back
    face, t, b1, b2 = _trace(caster, _rays((1.0, cage)), _rays((1.0, direction)), tfar, groups)
    return face, b1, b2, depth - t, -direction


def _cast_rule(attributes, layout, origin, direction, side, ctx, groups, front, back, span):
    """`_cast` by the ray rule ('first' or 'nearest')."""
    caster = ctx["caster"]
    normal = attributes[layout["normal"]]
    face, t, b1, b2 = _trace(caster, origin, direction, span, groups)
    if ctx["rule"] == "first":  # cast from P + front n inward: d = front - t
        return face, b1, b2, front - t, normal
    # nearest: one ray over the whole segment [P - back n, P + front n] from the side where the
    # samples of its cell usually find their nearest hit; two more only where it met the other side
    signed, other = _signed_on_side(face, t, side, front, back)
    if len(other):
        _, face[other], b1[other], b2[other], signed[other] = _nearest_two_rays(
            attributes, other, caster, front[other], back[other], None if groups is None else groups[other])
    return face, b1, b2, signed, normal


def _trace(caster, origin, direction, tfar, groups):
    """caster.intersect_raw, in each ray's bake group when ``groups`` (R,) int32 is given."""
    if groups is None:
        return caster.intersect_raw(origin, direction, tfar)
    return caster.intersect_raw(origin, direction, tfar, groups)


def _nearest_two_rays(attributes, index, caster, front, back, groups=None):
    """The 'nearest' rule by two casts from P: inward (-n) up to back, outward (+n) up to front,
    capped at the inward hit; the smaller distance wins, inward on a tie. attributes (C, N)
    float32 with position rows 0:3 and unit normal rows 3:6; index (M,) the samples to cast;
    front, back : numbers or (M,) per sample; groups (M,) int32 their bake groups (a GroupedCaster)
    or None. Returns hit (M,) bool, face (M,) int32, b1, b2, signed distance (M,) float32."""
    m = len(index)
    front, back = (np.broadcast_to(np.asarray(d, F32), (m,)) for d in (front, back))
    origin, direction = _inward_rays(attributes, index)
    inward, outward = back > 0, front > 0  # a side of length 0 casts nothing
    if inward.any():
        face, t_in, b1, b2 = _trace(caster, origin, direction, back.copy(), groups)
        if not inward.all():
            face[~inward], t_in[~inward], b1[~inward], b2[~inward] = -1, np.inf, 0.0, 0.0
    else:
        face, t_in, b1, b2 = np.full(m, -1, np.int32), np.full(m, np.inf, F32), np.zeros(m, F32), np.zeros(m, F32)
    if outward.any():
        # an outward hit only wins when closer than the inward one: cap the ray there
        cap = _outward_rays(direction, face, t_in, front)
        face_out, t_out, b1_out, b2_out = _trace(caster, origin, direction, cap, groups)
        if not outward.all():
            face_out[~outward] = -1
        _closer_outward(face, t_in, b1, b2, face_out, t_out, b1_out, b2_out)
    np.negative(t_in, out=t_in)
    return face >= 0, face, b1, b2, t_in


@numba.njit(nogil=True, cache=True)
def _inward_rays(attributes, index):
    """`_nearest_two_rays`' inward rays of the samples ``index``: origin P, direction -n (M, 3)."""
    m = index.shape[0]
    origin, direction = np.empty((m, 3), np.float32), np.empty((m, 3), np.float32)
    for k in range(m):
        i = index[k]
        for c in range(3):
            origin[k, c], direction[k, c] = attributes[c, i], -attributes[3 + c, i]
    return origin, direction


@numba.njit(nogil=True, cache=True)
def _outward_rays(direction, face, t_in, front):
    """Turns the inward directions outward (in place); returns tfar: front (M,), or the inward hit's
    distance where that is closer."""
    cap = np.empty(face.shape[0], np.float32)
    for k in range(face.shape[0]):
        direction[k, 0], direction[k, 1], direction[k, 2] = -direction[k, 0], -direction[k, 1], -direction[k, 2]
        cap[k] = min(front[k], t_in[k]) if face[k] >= 0 else front[k]
    return cap


@numba.njit(nogil=True, cache=True)
def _closer_outward(face, t, b1, b2, face_out, t_out, b1_out, b2_out):
    """Where the outward ray hit and the inward one did not hit at least as close, the outward
    hit replaces it (in place; t becomes the outward distance, negated later with the rest)."""
    for k in range(face.shape[0]):
        if face_out[k] >= 0 and not (face[k] >= 0 and t[k] <= t_out[k]):
            face[k], t[k], b1[k], b2[k] = face_out[k], -t_out[k], b1_out[k], b2_out[k]


SIDE_CELL = 8  # samples per edge of a cell of the 'nearest' side map (see _nearest_side_map)


def _nearest_side_map(low, caster, front, back, height, width, supersample, threads, low_groups=None):
    """Where the 'nearest' hits lie, on a coarse grid over the map: one cell per SIDE_CELL x
    SIDE_CELL samples, +1 where the two-ray rule's hit at the cell centre is outward (d >= 0),
    -1 inward, cells without a hit filled from their neighbours (+1 if none hit at all).

    Only the cost of a 'nearest' bake depends on it, never its result: a sample casts one ray
    from its cell's side and the two-ray rule only where that ray met the other side. On the
    bunny (2048², 4 samples) the samples whose nearest hit is not on their cell's side are 4%
    (8-sample cells) against 26% for one side a low-poly face; the map costs 2 rays a cell,
    1/32 of a ray a sample. front, back : (F,) float32 per low face. Returns dict side (Hc * Wc,)
    int8, rows Hc, cols Wc, or a constant side when every face's back or every face's front is 0
    (then only one side can hold hits).
    """
    if not back.any() or not front.any():
        return dict(constant=F32(1.0 if not back.any() else -1.0))
    rows = max(1, -(-height * supersample // SIDE_CELL))
    cols = max(1, -(-width * supersample // SIDE_CELL))
    raster = UVRasterizer(low["uv"], low["faces"], rows, cols, supersample=1)
    table = _low_face_table(low, None, raster.bary_maps, need_frame=False)
    side = np.zeros(rows * cols, F32)
    no_cells, no_distances = np.zeros(1, np.int8), np.zeros(0, F32)  # (no rays: neither is read)

    def cells(window):
        row0, col0, h, w = window
        spans = raster.tile(row0, col0, h, w).spans()
        if len(spans) == 0:
            return None
        values = _low_samples(table["k0"], table["kx"], table["ky"], spans.face, spans.row, spans.length, spans.column,
                              col0, 1, no_cells, 1, 1, rows, cols, no_distances, no_distances, False)[0]
        sample_face = np.repeat(spans.face, spans.length)
        groups = None if low_groups is None else low_groups[sample_face]
        hit, _, _, _, signed = _nearest_two_rays(values, np.arange(values.shape[1]), caster, front[sample_face],
                                                 back[sample_face], groups)
        index = (np.repeat(spans.row, spans.length)) * cols + col0 + spans.column
        return index[hit], np.where(signed[hit] >= 0, F32(1.0), F32(-1.0))

    windows = tile_grid(rows, cols, 256)
    found = list(map_chunks(cells, windows, threads=threads))
    known = np.zeros(rows * cols, bool)
    for item in found:
        if item is not None:
            side[item[0]], known[item[0]] = item[1], True
    # cells without a hit take a neighbour's side (2 rings reach every cell a covered sample can
    # fall in; farther cells hold no samples); any left over say +1
    side = Dilation(known.reshape(rows, cols)).grow(2).apply(side.reshape(rows, cols)).reshape(-1)
    return dict(side=np.where(side < 0, -1, 1).astype(np.int8), rows=rows, cols=cols)


# PER-SAMPLE KERNELS. Compiled loops (numba, nogil: the tile workers run them in parallel) over one
# tile's spans: the per-sample arithmetic in numpy passes cost as much as the Embree calls
# (docs/normal_bake.md §5). Each reproduces the float32 operations and their order of the numpy
# form it replaced (no fused multiply-adds: numba does not contract without fastmath), and the
# per-texel sums run in sample order in float64 as np.bincount did, so the maps are bit-identical.
# The loops run one value at a time over runs of samples through slices (an index from a range
# needs no negative-index wraparound test, so LLVM vectorises them): 2-3x faster per sample than
# one loop over the samples doing every value (docs/normal_bake.md §5).

@numba.njit(nogil=True, cache=True)
def _low_samples(k0, kx, ky, face, row, length, column, col0, s, cells, cell_rows, cell_cols,
                 sample_rows, sample_cols, front, back, rays):
    """The low-poly at each covered sample of a tile, and its one-ray projection ray.

    k0, kx, ky : (C, F) affine attribute tables (`_low_face_table`: position rows 0:3, normal
    3:6); face, row, length : (P,) the spans, column (N,) each sample's tile-local sample column
    (baker.texels.SampleSpans); cells (Hc * Wc,) int8 +-1 the side map
    of Hc = cell_rows x Wc = cell_cols cells over the sample grid of sample_rows x sample_cols
    (one cell -1 for 'first'); front, back : (N,) float32 each sample's distances (read only with
    rays); rays : whether to build the rays.
    Returns attributes (C, N) float32, a = k0 + py ky (rounded to float32) + px kx with
    px = (global column + 0.5) / S, py = (row + 0.5) / S, the normal rows normalised; and with
    rays origin, direction (N, 3) float32 (P + start n, side n with start = -back on side +1,
    front on side -1) and side (N,) float32; else those three empty.
    """
    channels, n = k0.shape[0], column.shape[0]
    m = n if rays else 0
    attributes = np.empty((channels, n), np.float32)
    origin = np.empty((m, 3), np.float32)
    direction = np.empty((m, 3), np.float32)
    side = np.empty(m, np.float32)
    # loops over runs of samples through slices (indices from a range: no negative-index
    # wraparound test), one attribute at a time, so they vectorise
    px = np.empty(n, np.float32)
    x0, s32, tiny, one = np.float32(col0 * s + 0.5), np.float32(s), np.float32(1e-30), np.float32(1.0)
    for i in range(n):
        px[i] = (np.float32(column[i]) + x0) / s32
    start = 0
    for p in range(face.shape[0]):
        f, end = face[p], start + length[p]
        py = (row[p] + 0.5) / s
        x = px[start:end]
        for c in range(channels):
            base, slope, a = np.float32(k0[c, f] + py * ky[c, f]), kx[c, f], attributes[c, start:end]
            for i in range(end - start):
                a[i] = base + slope * x[i]
        start = end
    nx, ny, nz = attributes[3], attributes[4], attributes[5]
    for i in range(n):
        inv = one / max(np.sqrt(nx[i] * nx[i] + ny[i] * ny[i] + nz[i] * nz[i]), tiny)
        nx[i], ny[i], nz[i] = nx[i] * inv, ny[i] * inv, nz[i] * inv
    if rays:
        top = 0
        for i in range(n):
            top = max(top, column[i])
        cell_of = np.empty(top + 1, np.int64)  # the side map's cell column of each sample column
        for c in range(top + 1):
            cell_of[c] = (c + col0 * s) * cell_cols // sample_cols
        start = 0
        for p in range(face.shape[0]):
            end = start + length[p]
            line, columns, sides = cells[row[p] * cell_rows // sample_rows * cell_cols:], column[start:end], side[start:end]
            for i in range(end - start):
                sides[i] = np.float32(line[cell_of[columns[i]]])
            start = end
        x, y, z = attributes[0], attributes[1], attributes[2]
        for i in range(n):
            sd = side[i]
            begin = -back[i] if sd > 0 else front[i]
            origin[i, 0], origin[i, 1], origin[i, 2] = nx[i] * begin + x[i], ny[i] * begin + y[i], nz[i] * begin + z[i]
            direction[i, 0], direction[i, 1], direction[i, 2] = nx[i] * sd, ny[i] * sd, nz[i] * sd
    return attributes, origin, direction, side


@numba.njit(nogil=True, cache=True)
def _signed_on_side(face, t, side, front, back):
    """'nearest' after its one-ray cast: the signed distance d = start + side t of each hit, and
    the indices of the hits that lay on the other side of P than the ray started (side d < 0:
    those take the two-ray rule). Returns signed (N,) float32, other (M,) int64."""
    n = face.shape[0]
    signed = np.empty(n, np.float32)
    other = np.empty(n, np.int64)
    k = 0
    for i in range(n):
        start = -back[i] if side[i] > 0 else front[i]
        d = side[i] * t[i] + start
        signed[i] = d
        if face[i] >= 0 and side[i] * d < 0:
            other[k] = i
            k += 1
    return signed, other[:k]


@numba.njit(nogil=True, cache=True)
def _shade_and_sum(span_face, span_length, texel, face, b1, b2, signed, attributes, axis, tangent_row,
                   sign, table, space, distance, hits, texels):
    """Per hitting sample the values asked for, summed per texel (steps 4-6 of `project`).

    span_face, span_length : (P,) the spans; texel (N,) each sample's texel in the tile; face,
    b1, b2, signed (N,) the chosen hits (face -1: none); attributes (C, N) (`_low_samples`:
    position rows 0:3, unit normal rows 3:6, tangent rows from tangent_row); axis (3, N) the ray
    axis; sign (F,) float32 handedness per low-poly face; table : the high-poly's normal table
    (`_high_normal_table`: (Fh, 9) corner rows or (Fh, 3) face normals); space : 0 no normal
    map, 1 tangent, 2 object; distance, hits : whether to add those values.
    The high-poly normal h = normalize(t0 + b1 t1 + b2 t2) (or the face's); in tangent space
    t = normalize(T - (T.n) n), b = w (n x t) and h -> (h.t, h.b, h.n), h.t and h.b formed with
    t unnormalised then scaled by 1/|t|.
    Returns sums (K, texels) float64 (defined where count > 0), the values in the order normal (3), distance (1),
    hit position (3, P + d axis), hit normal (3, h), only those asked for; and count (texels,)
    int64, the hitting samples of each texel.
    """
    k = (3 if space else 0) + (1 if distance else 0) + (6 if hits else 0)
    n = face.shape[0]
    tiny, one = np.float32(1e-30), np.float32(1.0)
    # one value at a time over all samples, so the loops vectorise (misses are computed from
    # row 0 of the table and never summed)
    hx, hy, hz = np.empty(n, np.float32), np.empty(n, np.float32), np.empty(n, np.float32)
    corners = table.shape[1] == 9
    for i in range(n):
        f = max(face[i], 0)
        if corners:
            h0 = b1[i] * table[f, 3] + b2[i] * table[f, 6] + table[f, 0]
            h1 = b1[i] * table[f, 4] + b2[i] * table[f, 7] + table[f, 1]
            h2 = b1[i] * table[f, 5] + b2[i] * table[f, 8] + table[f, 2]
        else:
            h0, h1, h2 = table[f, 0], table[f, 1], table[f, 2]
        inv = one / max(np.sqrt(h0 * h0 + h1 * h1 + h2 * h2), tiny)
        hx[i], hy[i], hz[i] = h0 * inv, h1 * inv, h2 * inv
    values = np.empty((k, n), np.float32)
    c = 0
    if space == 1:
        w = np.empty(n, np.float32)  # the handedness of each sample's face
        start = 0
        for p in range(span_face.shape[0]):
            w[start:start + span_length[p]] = sign[span_face[p]]
            start += span_length[p]
        nx, ny, nz = attributes[3], attributes[4], attributes[5]
        tx, ty, tz = attributes[tangent_row], attributes[tangent_row + 1], attributes[tangent_row + 2]
        v0, v1, v2 = values[0], values[1], values[2]
        for i in range(n):
            n0, n1, n2, h0, h1, h2 = nx[i], ny[i], nz[i], hx[i], hy[i], hz[i]
            t0, t1, t2 = tx[i], ty[i], tz[i]
            along = t0 * n0 + t1 * n1 + t2 * n2
            t0, t1, t2 = t0 - along * n0, t1 - along * n1, t2 - along * n2
            inv = one / max(np.sqrt(t0 * t0 + t1 * t1 + t2 * t2), tiny)
            det = h0 * (n1 * t2 - n2 * t1)
            det += h1 * (n2 * t0 - n0 * t2)
            det += h2 * (n0 * t1 - n1 * t0)
            v0[i] = (h0 * t0 + h1 * t1 + h2 * t2) * inv
            v1[i] = det * (inv * w[i])
            v2[i] = h0 * n0 + h1 * n1 + h2 * n2
        c = 3
    elif space == 2:
        values[0], values[1], values[2] = hx, hy, hz
        c = 3
    if distance:
        values[c] = signed
        c += 1
    if hits:
        for e in range(3):
            position, ray_axis, out = attributes[e], axis[e], values[c + e]
            for i in range(n):
                out[i] = position[i] + signed[i] * ray_axis[i]
        values[c + 3], values[c + 4], values[c + 5] = hx, hy, hz
    # per texel, in sample order; sums are zeroed at the texels hit only (read only there)
    sums = np.empty((k, texels), np.float64)
    count = np.zeros(texels, np.int64)
    for i in range(n):
        if face[i] >= 0:
            x = texel[i]
            if count[x] == 0:
                for e in range(k):
                    sums[e, x] = 0.0
            count[x] += 1
    for e in range(k):
        value, total = values[e], sums[e]
        for i in range(n):
            if face[i] >= 0:
                total[texel[i]] += value[i]
    return sums, count


# The per-texel stores of one h x w tile at (row0, col0) (step 6 of `project`) into the full-size
# maps, one kernel per map: count (h*w,) the hitting samples and sums (K, h*w) their sums
# (`_shade_and_sum`); texels where ``smooth`` (h*w,) bool are left as they are (adaptive: the
# centre pass's values). The loops run over row views (indices from a range: no wraparound tests).

@numba.njit(nogil=True, cache=True)
def _store_counts(row0, col0, count, samples, smooth, count_map, covered_map):
    """The hit counts, and the covered mask (samples (h, w), the covered sub-samples per texel,
    the rasteriser's). Returns the numbers of texels, smooth ones not counted (they hit), where
    some covered sub-sample missed and of covered texels where all did, and of covered texels."""
    h, w = samples.shape
    with_misses = missed = covered_texels = 0
    for i in range(h):
        out, cover, covered = count_map[row0 + i, col0:col0 + w], samples[i], covered_map[row0 + i, col0:col0 + w]
        k, keep = count[i * w:(i + 1) * w], smooth[i * w:(i + 1) * w]
        for j in range(w):
            covered[j] = cover[j] > 0
            covered_texels += cover[j] > 0
            if not keep[j]:
                out[j] = k[j]
                if k[j] < cover[j]:
                    with_misses += 1
                    if k[j] == 0:
                        missed += 1
    return with_misses, missed, covered_texels


@numba.njit(nogil=True, cache=True)
def _store_normal(row0, col0, h, w, sums, count, smooth, scale, offset, background, image):
    """The mean of the unit vectors, renormalised, encoded colour_c = offset_c + scale_c n_c
    (`_encoding`); ``background`` where nothing hit or the vectors cancel exactly."""
    for i in range(h):
        out, k, keep = image[row0 + i, col0:col0 + w], count[i * w:(i + 1) * w], smooth[i * w:(i + 1) * w]
        x, y, z = sums[0, i * w:(i + 1) * w], sums[1, i * w:(i + 1) * w], sums[2, i * w:(i + 1) * w]
        for j in range(w):
            if keep[j]:
                continue
            length = np.sqrt(x[j] * x[j] + y[j] * y[j] + z[j] * z[j]) if k[j] else 0.0
            if length > 0:
                inv = 1.0 / length
                out[j, 0] = x[j] * inv * scale[0] + offset[0]
                out[j, 1] = y[j] * inv * scale[1] + offset[1]
                out[j, 2] = z[j] * inv * scale[2] + offset[2]
            else:
                out[j, 0], out[j, 1], out[j, 2] = background[0], background[1], background[2]


@numba.njit(nogil=True, cache=True)
def _store_mean(row0, col0, h, w, sums, count, smooth, unit, image):
    """The mean of C values (sums (C, h*w), image (H, W, C)), or with ``unit`` their sum
    renormalised; 0 where nothing hit."""
    channels = image.shape[2]
    for i in range(h):
        out, k, keep = image[row0 + i, col0:col0 + w], count[i * w:(i + 1) * w], smooth[i * w:(i + 1) * w]
        for j in range(w):
            if keep[j]:
                continue
            t = i * w + j
            if k[j] == 0:
                for c in range(channels):
                    out[j, c] = 0.0
            elif unit:
                length = 0.0
                for c in range(channels):
                    length += sums[c, t] * sums[c, t]
                inv = 1.0 / max(np.sqrt(length), 1e-300)
                for c in range(channels):
                    out[j, c] = sums[c, t] * inv
            else:
                for c in range(channels):
                    out[j, c] = sums[c, t] / k[j]


@numba.njit(nogil=True, cache=True)
def _store_hit_faces(row0, col0, h, w, s, span_row, span_length, column, texel, face, b1, b2, smooth,
                     face_map, bary_map):
    """Each texel's one hit (`project`'s hit_face, hit_bary): of its hitting sub-samples the one
    nearest its centre, the first in sample order among equally near ones; -1 and 0 where none
    hit. span_row, span_length : (P,) the spans' global sample rows and lengths; column, texel (N,)
    (baker.texels.SampleSpans); face, b1, b2 (N,) the chosen hits; face_map (H, W) int32,
    bary_map (H, W, 2) float32 the full-size maps."""
    best = np.full(h * w, np.iinfo(np.int64).max, np.int64)
    chosen = np.full(h * w, -1, np.int64)
    start = 0
    for p in range(span_row.shape[0]):
        dy = 2 * (span_row[p] % s) - (s - 1)  # twice the sub-sample's offset from the texel centre
        for i in range(start, start + span_length[p]):
            if face[i] >= 0:
                dx = 2 * ((col0 * s + column[i]) % s) - (s - 1)
                rank = dx * dx + dy * dy
                if rank < best[texel[i]]:
                    best[texel[i]], chosen[texel[i]] = rank, i
        start += span_length[p]
    for i in range(h):
        for j in range(w):
            t = i * w + j
            if smooth[t]:
                continue
            k = chosen[t]
            if k < 0:
                face_map[row0 + i, col0 + j] = -1
                bary_map[row0 + i, col0 + j, 0] = 0.0
                bary_map[row0 + i, col0 + j, 1] = 0.0
            else:
                face_map[row0 + i, col0 + j] = face[k]
                bary_map[row0 + i, col0 + j, 0] = b1[k]
                bary_map[row0 + i, col0 + j, 1] = b2[k]


@numba.njit(nogil=True, cache=True)
def _store_sides(row0, col0, h, w, count_map, distance_map, sides):
    """The centre pass's 'nearest' side map (see _centre_side_map): -1 where the texel's centre
    hit is inward (d < 0), else +1."""
    for i in range(h):
        k, d, out = count_map[row0 + i, col0:col0 + w], distance_map[row0 + i, col0:col0 + w], sides[row0 + i, col0:col0 + w]
        for j in range(w):
            out[j] = -1 if k[j] > 0 and d[j] < 0 else 1


@numba.njit(nogil=True, cache=True)
def _smooth_rows(r0, r1, count, vectors, limit2, distance, d, p, tan_half, smooth):
    """`_smooth_texels` for texel rows r0:r1 (the map's border rows and columns excluded):
    count (H, W) hits of the centre pass, vectors (H, W, 3) float32, limit2 = limit^2 on the
    squared bend |v_a + v_b - 2 v|^2 of the 4 lines; with distance, d (H, W) and p (H, W, 3) the
    centre's distances and hit points, tan_half = tan(tolerance) / 2. Writes smooth[r0:r1]."""
    width = count.shape[1]
    two = np.float32(2.0)
    for i in range(r0, r1):
        for j in range(1, width - 1):
            ok = True
            for dy in range(-1, 2):
                for dx in range(-1, 2):
                    if count[i + dy, j + dx] <= 0:
                        ok = False
            for dy, dx in ((0, 1), (1, 0), (1, 1), (1, -1)):
                if not ok:
                    break
                bend2 = np.float32(0.0)
                for c in range(3):
                    e = vectors[i + dy, j + dx, c] + vectors[i - dy, j - dx, c] - two * vectors[i, j, c]
                    bend2 = e * e if c == 0 else bend2 + e * e
                if bend2 > limit2:
                    ok = False
                elif distance:
                    spacing2 = np.float32(0.0)
                    for c in range(3):
                        g = p[i + dy, j + dx, c] - p[i - dy, j - dx, c]
                        spacing2 = g * g if c == 0 else spacing2 + g * g
                    bend = abs(d[i + dy, j + dx] + d[i - dy, j - dx] - two * d[i, j])
                    if bend > tan_half * np.sqrt(spacing2):
                        ok = False
            smooth[i, j] = ok
