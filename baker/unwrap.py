"""UV generation: keep authored UVs, unwrap with xatlas, or spherical projection.

Every method takes (positions (V, 3), faces (F, 3)) and returns an ``Unwrap``: new per-vertex UVs,
new faces into them, and ``vertex_map`` (V',) giving the input vertex each output vertex came from
(the xatlas ``xref``), so any per-vertex attribute can follow: ``normals[vertex_map]``.
UVs use baker's bottom-left origin.
"""

import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Annotated, Literal

import numpy as np
from pydantic import Field

from baker import xatlas_child
from baker.errors import UnwrapError
from baker.isolate import ChildFailed, run_isolated
from baker.mesh import connected_components, smooth_patches
from baker.options import Strict
from baker.parallel import cores

# spherical projection: |direction_xz| below this (relative) is "on the axis": u is undefined there
POLE_EPS = 1e-9
# xatlas clusters (see auto_clusters; measured in bench/bench_unwrap.py, docs/unwrap.md)
AUTO_SINGLE_BELOW = 12000   # faces: one xatlas mesh below this
AUTO_FACES_PER_CLUSTER = 4000
MAX_CLUSTERS = 1024


# ---------------------------------------------------------------------------------------------- options
class UVKeep(Strict):
    """Use the low-poly's authored UVs (error if it has none)."""

    method: Literal["keep"] = "keep"


class XatlasChart(Strict):
    """xatlas ChartOptions (see xatlas.h). 0 for a limit means "no limit"."""

    max_chart_area: float = Field(0.0, ge=0, description="Largest chart area, in mesh units squared; 0 = no limit.")
    max_boundary_length: float = Field(0.0, ge=0, description="Longest chart boundary, mesh units; 0 = no limit.")
    normal_deviation_weight: float = Field(2.0, ge=0, description="Weight of normal deviation from the chart average.")
    roundness_weight: float = Field(0.01, ge=0, description="Weight of chart roundness.")
    straightness_weight: float = Field(6.0, ge=0, description="Weight of straight chart boundaries.")
    normal_seam_weight: float = Field(4.0, ge=0, description="Weight of cutting along normal seams (hard edges).")
    texture_seam_weight: float = Field(0.5, ge=0, description="Weight of cutting along existing UV seams.")
    max_cost: float = Field(2.0, gt=0, description="Charts grow while their cost stays below this.")
    max_iterations: int = Field(1, ge=1, description="Chart growing iterations; more = better charts, slower.")


class XatlasPack(Strict):
    """xatlas PackOptions. Padding and texel density are in texels of the atlas."""

    resolution: int = Field(0, ge=0, description="Atlas size in texels; 0 = the job's size (largest side).")
    padding: int = Field(4, ge=0, description="Texels between charts (mip-map bleeding guard).")
    texels_per_unit: float = Field(0.0, ge=0, description="Texel density per mesh unit; 0 = fit the resolution.")
    bilinear: bool = Field(True, description="Leave room for bilinear filtering around charts.")
    block_align: bool = Field(False, description="Align charts to 4x4 blocks (block compression).")
    brute_force: bool = Field(False, description="Slower, tighter packing.")
    rotate_charts: bool = Field(True, description="Allow rotating charts for a tighter pack.")


class UVXatlas(Strict):
    """Unwrap with xatlas, isolated in a child process (a native crash or time-out is a job error)."""

    method: Literal["xatlas"]
    clusters: Literal["auto"] | Annotated[int, Field(ge=1, le=MAX_CLUSTERS)] = Field("auto", description=(
        "Face clusters, each its own xatlas mesh, packed into one atlas (xatlas is superlinear in a mesh's "
        "size and crashes on some large ones): auto = auto_clusters(face count), 1 below "
        f"{AUTO_SINGLE_BELOW} faces; or a count."))
    chart: XatlasChart = XatlasChart()
    pack: XatlasPack = XatlasPack()
    timeout_s: float = Field(300.0, ge=0, description="Kill xatlas after this many seconds; 0 = no limit.")


class UVSpherical(Strict):
    """Spherical projection about a centre."""

    method: Literal["spherical"]
    center: tuple[float, float, float] | None = Field(None, description="Projection centre, mesh units; default = bounding-box centre.")
    projection: Literal["longlat", "asin"] = Field(
        "longlat", description="longlat: longitude/latitude of the direction from the centre (no front/back overlap). "
        "asin: the seed's sphere-normal formula u = asin(x)/pi + 0.5 (front and back overlap; for comparison).")


UV = Annotated[UVKeep | UVXatlas | UVSpherical, Field(discriminator="method")]


# ---------------------------------------------------------------------------------------------- result
@dataclass
class Unwrap:
    """uv (V', 2) float64; faces (F, 3) int64 into uv; vertex_map (V',) int64 into the input vertices."""

    uv: np.ndarray
    faces: np.ndarray
    vertex_map: np.ndarray
    counts: dict = field(default_factory=dict)


def unwrap(mesh, options, size):
    """UVs for ``mesh`` (baker.mesh.Mesh) by the method ``options`` names (UVKeep, UVXatlas or
    UVSpherical); ``size`` (width, height) is the map size xatlas packs for by default.

    xatlas cuts the charts along the mesh's hard edges (its normals, baker.mesh.hard_edges), since
    a tangent-space map cannot hold a normal jump inside a chart: see ``unwrap_xatlas``'s patches."""
    if options.method == "keep":
        return keep_uv(mesh.uv, mesh.faces, source=mesh.source)
    if options.method == "xatlas":
        pack = options.pack.model_dump()
        pack["resolution"] = pack["resolution"] or max(size)
        pack = {"blockAlign" if k == "block_align" else "bruteForce" if k == "brute_force" else k: v
                for k, v in pack.items()}
        patches = None if mesh.normals is None else smooth_patches(mesh.positions, mesh.faces, mesh.normals)
        # xatlas sizes its atlas by an estimate, a few % over the resolution asked for: unless the
        # resolution or the density is given, the atlas is made to fit the map (see unwrap_xatlas's fit)
        fit = tuple(size) if options.pack.resolution == 0 and options.pack.texels_per_unit == 0 else None
        return unwrap_xatlas(mesh.positions, mesh.faces, chart=options.chart.model_dump(), pack=pack,
                             timeout_s=options.timeout_s, source=mesh.source, patches=patches,
                             clusters=options.clusters, fit=fit)
    return unwrap_spherical(mesh.positions, mesh.faces, center=options.center, projection=options.projection)


def keep_uv(uv, faces, *, source="<mesh>"):
    """Authored UVs, unchanged. Raises UnwrapError if they are missing or not finite."""
    if uv is None:
        raise UnwrapError(f"{source}: uv.method is 'keep' but the mesh has no UVs "
                          "(use uv.method: xatlas or spherical to generate them)")
    if not np.all(np.isfinite(uv)):
        raise UnwrapError(f"{source}: authored UVs contain NaN/inf values")
    return Unwrap(np.asarray(uv, np.float64), faces, np.arange(len(uv)))


# ---------------------------------------------------------------------------------------------- xatlas
def unwrap_xatlas(positions, faces, *, chart, pack, timeout_s, source="<mesh>", patches=None, clusters=1,
                  groups=None, fit=None):
    """Unwrap with xatlas in a child process (baker.isolate), so a native crash or a hang becomes an
    UnwrapError.

    chart : dict of xatlas.ChartOptions fields; pack : dict of xatlas.PackOptions fields.
    timeout_s : seconds before the child is killed (0 = no limit), per attempt.
    patches : optional (F,) labels of faces no chart may join across (baker.mesh.smooth_patches:
    the hard edges). xatlas welds vertices by position and treats normal seams as a cost only, so
    each patch is moved apart from the others by a lattice offset (charts are translation-invariant:
    the same charts, packed together); counted as ``hard_edge_patches``.
    clusters : 'auto' or a count N: the faces are split into N spatially compact clusters
    (``cluster_faces``), each added to the atlas as its own xatlas mesh and packed together; 1 = the
    whole mesh as one xatlas mesh. 'auto' = ``auto_clusters(F)``.
    groups : optional (F,) labels of faces that are never in one xatlas mesh (the light map's
    objects); each group is clustered on its own (N per group; 'auto' by the group's face count).
    xatlas 0.0.11 segfaults in PackCharts on some meshes (an 82k-face icosphere as one mesh), and folds
    charts over themselves on others (``folded_uv_faces``: the same icosphere in 2, 4 or 8 clusters, not in
    16): a crash retries once with twice the clusters, folds once with twice the clusters or 'auto''s
    count if that is more (counted as ``xatlas_crashed_clusters`` / ``xatlas_folded_clusters``, the N
    that failed); a crash on the retry fails, folds left after it are counted as
    ``uv_folded_faces`` (they overlap, which the bake reports and verify fails); a time-out, a child
    that could not start and one that exited with a code do not retry.
    counts: xatlas_clusters (N in all), xatlas_charts, xatlas_utilization (chart texels / atlas texels),
    atlas_width, atlas_height, atlas_count; xatlas_s (wall time, the child's start included) and
    xatlas_cpu_s (the child's CPU time in xatlas, all its threads: steadier on a loaded machine).
    fit : optional (width, height) the atlas must fit: an atlas more than 3% larger (xatlas sizes it
    by an estimate) is generated again at the resolution that fits, in the same child
    (baker.xatlas_child.generate; counted as xatlas_refit), and uv is then scaled uniformly into
    [0, 1]^2 of that size (``atlas_scale``; without fit, uv spans the atlas xatlas made, each axis
    on its own).
    """
    start = time.perf_counter()
    positions, faces = np.asarray(positions, np.float64), np.asarray(faces, np.int64)
    groups = np.zeros(len(faces), np.int64) if groups is None else np.unique(groups, return_inverse=True)[1].reshape(-1)
    group_faces = np.bincount(groups)
    counts_per_group = (np.array([auto_clusters(n) for n in group_faces]) if clusters == "auto"
                        else np.full(len(group_faces), int(clusters)))
    counts, split, apart_positions, apart_faces = {}, None, positions, faces
    if patches is not None and patches.max(initial=0) > 0:
        apart_positions, apart_faces, split = _apart(positions, faces, patches)
        counts["hard_edge_patches"] = int(patches.max()) + 1
    # xatlas drops faces under an absolute area (its kAreaEpsilon, FLT_EPSILON: 13 of the bunny's 69k
    # faces in metres); a power of two (exact in floating point) brings the mean edge length near 1
    scale = _xatlas_scale(positions, faces)
    chart = _scaled(chart, {"max_chart_area": scale ** 2, "max_boundary_length": scale})
    pack = _scaled(pack, {"texels_per_unit": 1.0 / scale})
    while True:  # at most one retry on a crash and one on folds
        labels = _cluster_groups(positions, faces, groups, counts_per_group)
        try:
            result = _xatlas(_cluster_meshes(apart_positions * scale, apart_faces, labels), chart, pack, fit, timeout_s)
        except ChildFailed as failure:
            # a native crash (a signal) is xatlas's: retried; a child that did not start or exited
            # with a code would do the same again with any clusters, and a time-out is the user's limit
            if failure.how.startswith("crashed") and "xatlas_crashed_clusters" not in counts:
                counts["xatlas_crashed_clusters"] = int(labels.max()) + 1
                counts_per_group = counts_per_group * 2
                continue
            how = f"{failure.how} (uv.timeout_s)" if failure.how.startswith("timed out") else failure.how
            raise UnwrapError(_xatlas_failure(source, faces, how, int(labels.max()) + 1,
                                              counts.get("xatlas_crashed_clusters"))) from None
        if isinstance(result, str):
            raise UnwrapError(_xatlas_failure(source, faces, f"failed: {result}", int(labels.max()) + 1))
        parts, (width, height, atlases, charts, utilization, cpu, refit) = result
        uv, new_faces, vertex_map = _join_clusters(parts, labels, apart_faces)
        folded = folded_uv_faces(new_faces, uv)
        if folded and "xatlas_folded_clusters" not in counts:  # smaller clusters make smaller charts, which xatlas does not fold
            counts["xatlas_folded_clusters"] = int(labels.max()) + 1
            counts_per_group = np.maximum(counts_per_group * 2, [auto_clusters(n) for n in group_faces])
            continue
        break
    if folded:
        counts["uv_folded_faces"] = folded
    if split is not None:
        vertex_map = split[vertex_map]
    uv[:, 1] = 1.0 - uv[:, 1]  # xatlas lays atlases out top-down; keep charts upright in bottom-left UVs
    if fit is not None:
        # xatlas's uv spans its own width x height; scaled uniformly into the fit's (charts keep their
        # shape and the padding its texels, but for the few % the refit leaves), top-left corner kept
        scale = min(fit[0] / width, fit[1] / height)
        uv[:, 0] = uv[:, 0] * width * scale / fit[0]
        uv[:, 1] = 1.0 - (1.0 - uv[:, 1]) * height * scale / fit[1]
        counts["atlas_scale"] = round(scale, 4)
    counts.update(xatlas_clusters=int(labels.max()) + 1, xatlas_charts=charts, xatlas_utilization=round(utilization, 4),
                  atlas_width=width, atlas_height=height, atlas_count=atlases,
                  xatlas_s=round(time.perf_counter() - start, 3), xatlas_cpu_s=round(cpu, 3))
    if refit:
        counts["xatlas_refit"] = 1
    return Unwrap(uv, new_faces, vertex_map, counts)


def _xatlas(meshes, chart, pack, fit, timeout_s):
    """xatlas_child.generate's result for the cluster meshes. One mesh, or fewer than
    AUTO_SINGLE_BELOW faces in all: one child, as xatlas does it. Otherwise their charts in one child
    per core at once (xatlas charts a mesh on one thread, and that is nearly all of its time: the
    bunny's 18 clusters 15.8 s CPU, packing their charts 1.3 s), the meshes dealt out by estimated
    cost (faces^1.6, xatlas's growth), then one child packs all the charts (``xatlas_child.pack``).
    A mesh's charts depend on it alone, so the atlas is the same whatever the core count. Raises
    ChildFailed for a crash or time-out of any child."""
    if len(meshes) == 1 or sum(len(faces) for _, faces in meshes) < AUTO_SINGLE_BELOW:
        return run_isolated(xatlas_child.generate, meshes, chart, pack, fit, timeout_s=timeout_s)
    workers = min(cores(), len(meshes))
    share, load = [[] for _ in range(workers)], np.zeros(workers)
    for m in np.argsort([-len(faces) for _, faces in meshes], kind="stable"):
        worker = int(np.argmin(load))
        share[worker].append(int(m))
        load[worker] += len(meshes[m][1]) ** 1.6
    with ThreadPoolExecutor(workers) as pool:
        results = list(pool.map(lambda picked: run_isolated(xatlas_child.charts, [meshes[m] for m in picked], chart,
                                                            timeout_s=timeout_s), share))
    parts, cpu = [None] * len(meshes), 0.0
    for picked, result in zip(share, results):
        if isinstance(result, str):
            return result
        for m, part in zip(picked, result[0]):
            parts[m] = part
        cpu += result[1]
    packed = run_isolated(xatlas_child.pack, parts, pack, fit, timeout_s=timeout_s)
    if isinstance(packed, str):
        return packed
    width, height, atlases, charts, utilization, seconds, refit = packed[1]
    return packed[0], (width, height, atlases, charts, utilization, cpu + seconds, refit)


def _xatlas_scale(positions, faces):
    """The power of two nearest 1 / (mean edge length): positions times it reach xatlas."""
    edges = positions[faces[:, [1, 2, 0]]] - positions[faces]
    mean = float(np.linalg.norm(edges, axis=2).mean()) if len(faces) else 1.0
    return 2.0 ** -round(np.log2(mean)) if np.isfinite(mean) and mean > 0 else 1.0


def _scaled(options, factors):
    """``options`` with each field of ``factors`` multiplied by its factor (units follow the scale)."""
    return {name: value * factors[name] if name in factors else value for name, value in options.items()}


def auto_clusters(face_count):
    """The cluster count ``clusters: auto`` picks for a mesh of ``face_count`` faces: 1 below
    AUTO_SINGLE_BELOW, else one cluster per AUTO_FACES_PER_CLUSTER faces (rounded up). Measured on
    the bunny and spot (docs/unwrap.md): the knee of unwrap time against seam length and stretch."""
    if face_count < AUTO_SINGLE_BELOW:
        return 1
    return int(min(MAX_CLUSTERS, -(-face_count // AUTO_FACES_PER_CLUSTER)))


def cluster_faces(positions, faces, count, *, iterations=20, smoothing=8):
    """Split the faces into ``count`` spatially compact clusters: (F,) int64 labels 0..N-1 (N <= count:
    empty clusters are dropped, labels ordered by first face).

    positions (V, 3) float; faces (F, 3) int. Lloyd's k-means on the face centroids weighted by
    face area (clusters of about equal surface area), seeded by farthest-point sampling from the
    face farthest from the area-weighted centre (no random choice: reruns are identical). Then
    ``smoothing`` rounds move each face to the cluster it shares the most edge length with, where
    that is more than it shares with its own (of two neighbouring faces, the lower-numbered moves):
    a cluster boundary is a seam in the atlas, and each move shortens the jagged boundary k-means
    leaves across a triangulation.
    """
    positions, faces = np.asarray(positions, np.float64), np.asarray(faces, np.int64)
    if count <= 1 or len(faces) <= 1:
        return np.zeros(len(faces), np.int64)
    count = min(int(count), len(faces))
    corners = positions[faces]
    centroids = corners.mean(axis=1)
    area = 0.5 * np.linalg.norm(np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]), axis=1)
    weight = area + 1e-30 * (area.sum() + 1.0)  # zero-area faces still belong somewhere

    from baker import mesh_kernels  # numba: off the config-loading path

    # seeds: farthest-point sampling from the face farthest from the centre
    centre = (centroids * weight[:, None]).sum(0) / weight.sum()
    first = int(np.argmax(((centroids - centre) ** 2).sum(1)))
    centres = centroids[mesh_kernels.farthest_points(centroids, first, count)]

    # Lloyd iterations: nearest centre, then each centre the area-weighted mean of its faces
    labels = np.full(len(faces), -1, np.int64)
    for _ in range(iterations):
        new = mesh_kernels.nearest_centre(centroids, centres)
        if np.array_equal(new, labels):
            break
        labels = new
        total = np.bincount(labels, weight, minlength=count)
        sums = np.stack([np.bincount(labels, weight * centroids[:, k], minlength=count) for k in range(3)], axis=1)
        filled = total > 0
        centres[filled] = sums[filled] / total[filled, None]

    # boundary smoothing along shared edges (weld by position: split vertices still touch)
    from baker.mesh import interior_edges, weld_index

    corners_a, corners_b = interior_edges(weld_index(positions)[faces])
    face_a, face_b = corners_a[:, 0] // 3, corners_b[:, 0] // 3
    flat = positions[faces.reshape(-1)]
    length = np.linalg.norm(flat[corners_a[:, 0]] - flat[corners_a[:, 1]], axis=1)
    for _ in range(smoothing if len(face_a) else 0):  # no shared edge (all boundary or non-manifold): none
        # shared length per (face, neighbouring cluster), both directions of every edge
        face = np.concatenate([face_a, face_b])
        other = np.concatenate([labels[face_b], labels[face_a]])
        key, shared = np.unique(face * count + other, return_inverse=True)
        shared = np.bincount(shared.reshape(-1), np.concatenate([length, length]))
        key_face, key_label = key // count, key % count
        own = np.zeros(len(faces))
        mine = key_label == labels[key_face]
        own[key_face[mine]] = shared[mine]
        order = np.lexsort((key_label, -shared, key_face))  # per face: most shared first, then lowest label
        first = order[np.r_[True, key_face[order][1:] != key_face[order][:-1]]]
        wants = np.zeros(len(faces), bool)
        target = labels.copy()
        move = shared[first] > own[key_face[first]] + 1e-12 * length.max(initial=1.0)
        wants[key_face[first][move]] = True
        target[key_face[first][move]] = key_label[first][move]
        if not wants.any():
            break
        # of two neighbours that both want to move, only the lower-numbered one does: each move then
        # shortens the boundary by (best - own) shared length, as its neighbours stay put
        both = wants[face_a] & wants[face_b]
        wants[np.maximum(face_a, face_b)[both]] = False
        labels = np.where(wants, target, labels)
    # consecutive labels in order of first appearance
    _, first_face, inverse = np.unique(labels, return_index=True, return_inverse=True)
    rank = np.empty(len(first_face), np.int64)
    rank[np.argsort(first_face, kind="stable")] = np.arange(len(first_face))
    return rank[inverse.reshape(-1)]


def _cluster_groups(positions, faces, groups, counts):
    """(F,) labels of the xatlas meshes: each group (groups (F,) 0..G-1) split into counts[g] clusters."""
    if len(counts) == 1:
        return cluster_faces(positions, faces, counts[0])
    labels, next_label = np.empty(len(faces), np.int64), 0
    for g, count in enumerate(counts):  # a loop over groups (objects)
        chosen = np.flatnonzero(groups == g)
        local = cluster_faces(positions, faces[chosen], count)
        labels[chosen] = local + next_label
        next_label += int(local.max(initial=-1)) + 1
    return labels


def _cluster_meshes(positions, faces, labels):
    """One (positions (V_m, 3) float32, faces (F_m, 3) uint32) per cluster m, in label order; a single
    cluster is the whole mesh as given (unused vertices too), so N = 1 is the one-mesh unwrap."""
    if labels.max(initial=0) == 0:
        return [(np.ascontiguousarray(positions, np.float32), np.ascontiguousarray(faces, np.uint32))]
    meshes = []
    for m in range(int(labels.max()) + 1):  # a loop over clusters
        cluster = faces[labels == m]
        used, local = np.unique(cluster, return_inverse=True)
        meshes.append((np.ascontiguousarray(positions[used], np.float32),
                       np.ascontiguousarray(local.reshape(-1, 3), np.uint32)))
    return meshes


def _join_clusters(parts, labels, faces):
    """The clusters' xatlas outputs (per cluster: xref (V'_m,) into its vertices, faces (F_m, 3), uv
    (V'_m, 2)) as one unwrap of ``faces`` (F, 3) in their order: (uv (V', 2) float64, faces (F, 3)
    int64, vertex_map (V',) int64 into the vertices ``faces`` index)."""
    uvs, vertex_maps, new_faces, offset = [], [], np.empty((len(faces), 3), np.int64), 0
    single = len(parts) == 1
    for m, (xref, cluster_faces_m, uv) in enumerate(parts):
        chosen = np.arange(len(faces)) if single else np.flatnonzero(labels == m)
        used = None if single else np.unique(faces[chosen])
        vertex_maps.append(xref.astype(np.int64) if single else used[xref.astype(np.int64)])
        new_faces[chosen] = cluster_faces_m.astype(np.int64) + offset
        uvs.append(uv.astype(np.float64))
        offset += len(xref)
    return np.concatenate(uvs), new_faces, np.concatenate(vertex_maps)


def _apart(positions, faces, patches):
    """Each patch its own vertices, moved by its own offset on a lattice spaced twice the mesh's
    extent (no two patches come near): (positions, faces, split (V',) into the input vertices)."""
    keys = np.stack([faces.reshape(-1), np.repeat(patches, 3)], axis=1)
    unique, corner = np.unique(keys, axis=0, return_inverse=True)
    split, patch = unique[:, 0], unique[:, 1]
    side = int(np.ceil((patches.max() + 1) ** (1 / 3)))
    lattice = np.stack([patch % side, patch // side % side, patch // (side * side)], axis=1)
    spacing = 2.0 * max(float(np.ptp(positions, axis=0).max()), 1e-12)
    return positions[split] + lattice * spacing, corner.reshape(-1, 3), split


def _xatlas_failure(source, faces, how, clusters, crashed_with=None):
    tried = f" in {clusters} cluster{'s' if clusters > 1 else ''}" + (f" (after a crash with {crashed_with})" if crashed_with else "")
    return (f"{source}: xatlas {how} while unwrapping {len(faces)} faces{tried}. Alternatives: a larger "
            "uv.clusters, uv.method: spherical, authored UVs with uv.method: keep, or a lighter mesh "
            "(xatlas 0.0.11 is known to crash in PackCharts on some meshes of ~80k faces)")


# ------------------------------------------------------------------------------------------- spherical
def unwrap_spherical(positions, faces, *, center=None, projection="longlat"):
    """Spherical projection about ``center`` (default: the bounding-box centre).

    projection "longlat" (the seed's Option B direction d = (p - c)/|p - c|, as longitude/latitude,
    matching baker's equirect convention):
        u = (pi + atan2(d_x, d_z)) / (2 pi),   v = 1 - acos(d_y) / pi   (v = 1 at +Y)
    Front and back never share UVs. Faces that cross the u wrap get their corners on the far side
    moved to u + 1 (new vertices), then all u are scaled by 1/max(u) so UVs stay inside [0, 1].
    A vertex on the axis (a pole) takes, per face, the mean u of the face's other corners; a face
    that encloses the pole (no representation spans less than half the u range) is collapsed to its
    circular mean u and counted in ``pole_faces`` (it then shows up as a degenerate-UV face).

    projection "asin" (the seed's sphere-normal formula u = asin(d_x)/pi + 0.5, v = asin(d_y)/pi + 0.5):
    front and back map onto the same UVs; offered only for comparison; its overlap is reported.
    """
    positions = np.asarray(positions, np.float64)
    if center is None:
        center = 0.5 * (positions.min(axis=0) + positions.max(axis=0))
    offsets = positions - np.asarray(center, np.float64)
    radius = np.linalg.norm(offsets, axis=1, keepdims=True)
    directions = np.where(radius > 0, offsets / np.maximum(radius, 1e-300), np.array([0.0, 1.0, 0.0]))
    if projection == "asin":
        uv = np.stack([np.arcsin(directions[:, 0]) / np.pi + 0.5, np.arcsin(directions[:, 1]) / np.pi + 0.5], axis=1)
        return Unwrap(uv, np.asarray(faces, np.int64), np.arange(len(positions)), {"pole_faces": 0, "wrap_faces": 0})

    # per-corner longitude in [0, 1); poles have none of their own
    u_vertex = (np.pi + np.arctan2(directions[:, 0], directions[:, 2])) / (2 * np.pi) % 1.0
    v_vertex = 1.0 - np.arccos(np.clip(directions[:, 1], -1.0, 1.0)) / np.pi
    on_axis = np.hypot(directions[:, 0], directions[:, 2]) < POLE_EPS
    u = u_vertex[faces]  # (F, 3)
    pole = on_axis[faces]

    # poles: circular mean of the face's other corners
    angle = 2 * np.pi * u
    weight = (~pole).astype(np.float64)
    mean_u = (np.arctan2((np.sin(angle) * weight).sum(1), (np.cos(angle) * weight).sum(1)) / (2 * np.pi)) % 1.0
    u = np.where(pole, mean_u[:, None], u)

    # unwrap each face: cut the circle at the largest gap between its corners' u
    ordered = np.sort(u, axis=1)
    gaps = np.concatenate([ordered[:, 1:] - ordered[:, :-1], (ordered[:, :1] + 1.0) - ordered[:, 2:]], axis=1)
    largest = gaps.argmax(axis=1)
    start = ordered[np.arange(len(u)), (largest + 1) % 3]  # first corner after the largest gap
    u = start[:, None] + (u - start[:, None]) % 1.0
    span = 1.0 - gaps.max(axis=1)
    encloses_pole = span > 0.5
    u = np.where(encloses_pole[:, None], mean_u[:, None], u)
    u = u - np.floor(u.min(axis=1, keepdims=True))  # each face starts in [0, 1)

    # one output vertex per distinct (input vertex, corner u): splits at the wrap and at poles
    corner_vertex = np.asarray(faces, np.int64).reshape(-1)
    keys = np.stack([corner_vertex.astype(np.float64), np.round(u.reshape(-1), 12)], axis=1)
    unique_keys, new_faces = np.unique(keys, axis=0, return_inverse=True)
    vertex_map = unique_keys[:, 0].astype(np.int64)
    uv = np.stack([unique_keys[:, 1], v_vertex[vertex_map]], axis=1)
    uv[:, 0] /= max(1.0, uv[:, 0].max())
    counts = {"pole_faces": int(encloses_pole.sum()), "wrap_faces": int((u.max(axis=1) > 1.0).sum())}
    return Unwrap(uv, new_faces.reshape(-1, 3).astype(np.int64), vertex_map, counts)


# ----------------------------------------------------------------------------------------------- metrics
def uv_chart_labels(faces, uv):
    """(number of UV charts, (F,) chart of each face): connected components of faces sharing an
    edge with the same UVs."""
    # weld vertices by UV as well as index, so a seam (same position, different UV) separates charts
    _, welded = np.unique(np.round(np.asarray(uv, np.float64), 9), axis=0, return_inverse=True)
    corners = welded.reshape(-1)[faces]
    edges = np.sort(np.concatenate([corners[:, [0, 1]], corners[:, [1, 2]], corners[:, [2, 0]]]), axis=1)
    face_of_edge = np.tile(np.arange(len(faces)), 3)
    _, edge_id = np.unique(edges, axis=0, return_inverse=True)
    # faces that share an edge id are linked: consecutive faces in edge-id order
    order = np.argsort(edge_id.reshape(-1), kind="stable")
    shared = edge_id.reshape(-1)[order][1:] == edge_id.reshape(-1)[order][:-1]
    linked = face_of_edge[order]
    n, labels = connected_components(len(faces), linked[:-1][shared], linked[1:][shared])
    return int(n), labels


def count_uv_charts(faces, uv):
    """Number of UV charts (``uv_chart_labels``)."""
    return uv_chart_labels(faces, uv)[0]


def folded_uv_faces(faces, uv):
    """UV triangles wound against their chart: in each chart (``uv_chart_labels``) the faces whose
    signed UV area has the sign of the smaller total area. A flat chart is wound one way; a chart
    folded over itself (xatlas 0.0.11 keeps a near-hemisphere as one chart and folds it) has both,
    and every folded face overlaps another. Faces of (near-)zero UV area are not counted."""
    faces, uv = np.asarray(faces, np.int64), np.asarray(uv, np.float64)
    p = uv[faces]
    area = 0.5 * ((p[:, 1, 0] - p[:, 0, 0]) * (p[:, 2, 1] - p[:, 0, 1]) - (p[:, 2, 0] - p[:, 0, 0]) * (p[:, 1, 1] - p[:, 0, 1]))
    n, chart = uv_chart_labels(faces, uv)
    positive = np.bincount(chart, np.maximum(area, 0.0), minlength=n)
    negative = np.bincount(chart, np.maximum(-area, 0.0), minlength=n)
    tiny = 1e-12 * max(float(np.abs(area).max(initial=0.0)), 1e-300)
    against = np.where(positive[chart] >= negative[chart], area < -tiny, area > tiny)
    return int(np.count_nonzero(against))


def uv_distortion(positions, faces, uv):
    """How far a UV layout is from an isometry, and how much of the surface it cuts.

    positions (V, 3), faces (F, 3), uv (V, 2). Returns:
    uv_stretch_l2: the L2 stretch of Sander et al. (2001), sqrt(sum_f A_f L2_f^2 / sum_f A_f) with
        L2_f = sqrt((Gamma^2 + gamma^2) / 2) of the face's UV-to-surface Jacobian (singular values
        Gamma >= gamma), A_f its surface area, scaled by sqrt(UV area / surface area) so that 1 is an
        isometry up to one uniform scale and larger is worse (area and angle distortion together);
    uv_angle_distortion_deg: the surface-area-weighted mean |angle in UV - angle on the surface| over
        the face corners (degrees; 0 = conformal);
    uv_seam_length_ratio: total length of the UV seam edges (baker.texels.seam_edges: shared by two
        faces with different UVs) over the total length of the mesh's distinct edges.
    Faces with (near-)zero UV area are left out of the stretch (they count as degenerate_uv_faces).
    """
    from baker.mesh import corner_angles, weld_index
    from baker.texels import seam_edges

    positions, faces, uv = np.asarray(positions, np.float64), np.asarray(faces, np.int64), np.asarray(uv, np.float64)
    q, p = positions[faces], uv[faces]  # (F, 3, 3), (F, 3, 2)
    # the Jacobian columns dq/ds and dq/dt (Sander et al., eq. 1)
    s, t = p[..., 0], p[..., 1]
    area_uv = 0.5 * ((s[:, 1] - s[:, 0]) * (t[:, 2] - t[:, 0]) - (s[:, 2] - s[:, 0]) * (t[:, 1] - t[:, 0]))
    area_3d = 0.5 * np.linalg.norm(np.cross(q[:, 1] - q[:, 0], q[:, 2] - q[:, 0]), axis=1)
    usable = np.abs(area_uv) > 1e-14 * max(float(np.abs(area_uv).max(initial=0.0)), 1e-300)
    double = np.where(usable, 2.0 * area_uv, 1.0)[:, None]
    d_s = (q[:, 0] * (t[:, 1] - t[:, 2])[:, None] + q[:, 1] * (t[:, 2] - t[:, 0])[:, None]
           + q[:, 2] * (t[:, 0] - t[:, 1])[:, None]) / double
    d_t = (q[:, 0] * (s[:, 2] - s[:, 1])[:, None] + q[:, 1] * (s[:, 0] - s[:, 2])[:, None]
           + q[:, 2] * (s[:, 1] - s[:, 0])[:, None]) / double
    l2_sq = 0.5 * ((d_s ** 2).sum(1) + (d_t ** 2).sum(1))
    weight = np.where(usable, area_3d, 0.0)
    stretch = np.sqrt((weight * l2_sq).sum() / max(weight.sum(), 1e-300))
    stretch *= np.sqrt(np.abs(area_uv[usable]).sum() / max(weight.sum(), 1e-300))

    angles_3d = corner_angles(positions, faces)
    angles_uv = corner_angles(np.column_stack([uv, np.zeros(len(uv))]), faces)
    angle = np.degrees((np.abs(angles_uv - angles_3d).mean(1) * area_3d).sum() / max(area_3d.sum(), 1e-300))

    welded = weld_index(positions)[faces]
    edges = np.unique(np.sort(welded[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1), axis=0)
    welded_positions = np.zeros((int(welded.max(initial=0)) + 1, 3))
    welded_positions[welded.reshape(-1)] = positions[faces.reshape(-1)]
    total = np.linalg.norm(welded_positions[edges[:, 0]] - welded_positions[edges[:, 1]], axis=1).sum()
    corners_a, _ = seam_edges(positions, faces, uv)
    flat = positions[faces.reshape(-1)]
    seam = np.linalg.norm(flat[corners_a[:, 0]] - flat[corners_a[:, 1]], axis=1).sum()
    return {"uv_stretch_l2": float(stretch), "uv_angle_distortion_deg": float(angle),
            "uv_seam_length_ratio": float(seam / max(total, 1e-300))}
