"""UV generation: keep authored UVs, unwrap with xatlas, or spherical projection.

Every method takes (positions (V, 3), faces (F, 3)) and returns an ``Unwrap``: new per-vertex UVs,
new faces into them, and ``vertex_map`` (V',) giving the input vertex each output vertex came from
(the xatlas ``xref``), so any per-vertex attribute can follow: ``normals[vertex_map]``.
UVs use baker's bottom-left origin.
"""

import time
from dataclasses import dataclass, field
from typing import Annotated, Literal

import numpy as np
from pydantic import Field

from baker.errors import UnwrapError
from baker.isolate import ChildFailed, run_isolated
from baker.mesh import smooth_patches
from baker.options import Strict

# spherical projection: |direction_xz| below this (relative) is "on the axis": u is undefined there
POLE_EPS = 1e-9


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
        return unwrap_xatlas(mesh.positions, mesh.faces, chart=options.chart.model_dump(), pack=pack,
                             timeout_s=options.timeout_s, source=mesh.source, patches=patches)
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
def unwrap_xatlas(positions, faces, *, chart, pack, timeout_s, source="<mesh>", patches=None):
    """Unwrap with xatlas in a child process (baker.isolate), so a native crash or a hang becomes an
    UnwrapError.

    chart : dict of xatlas.ChartOptions fields; pack : dict of xatlas.PackOptions fields.
    timeout_s : seconds before the child is killed (0 = no limit).
    patches : optional (F,) labels of faces no chart may join across (baker.mesh.smooth_patches:
    the hard edges). xatlas welds vertices by position and treats normal seams as a cost only, so
    each patch is moved apart from the others by a lattice offset (charts are translation-invariant:
    the same charts, packed together), in one xatlas mesh; counted as ``hard_edge_patches``.
    xatlas 0.0.11 segfaults in PackCharts on some meshes (e.g. an 82k-face icosphere); running it
    in-process would take the whole batch down.
    """
    start = time.perf_counter()
    positions, faces = np.asarray(positions, np.float64), np.asarray(faces, np.int64)
    counts, split = {}, None
    if patches is not None and patches.max(initial=0) > 0:
        positions, faces, split = _apart(positions, faces, patches)
        counts["hard_edge_patches"] = int(patches.max()) + 1
    try:
        result = run_isolated(_xatlas_child, positions, faces, chart, pack, timeout_s=timeout_s)
    except ChildFailed as failure:
        how = f"{failure.how} (uv.timeout_s)" if failure.how.startswith("timed out") else failure.how
        raise UnwrapError(_xatlas_failure(source, faces, how)) from None
    if isinstance(result, str):
        raise UnwrapError(_xatlas_failure(source, faces, f"failed: {result}"))
    vertex_map, new_faces, uv, (width, height, atlases) = result
    vertex_map = vertex_map.astype(np.int64)
    counts.update(atlas_width=width, atlas_height=height, atlas_count=atlases)
    if split is not None:
        vertex_map = split[vertex_map]
    uv = uv.astype(np.float64)
    uv[:, 1] = 1.0 - uv[:, 1]  # xatlas lays atlases out top-down; keep charts upright in bottom-left UVs
    counts["xatlas_s"] = round(time.perf_counter() - start, 3)
    return Unwrap(uv, new_faces.astype(np.int64), vertex_map, counts)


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


def _xatlas_failure(source, faces, how):
    return (f"{source}: xatlas {how} while unwrapping {len(faces)} faces. Alternatives: uv.method: spherical, "
            "authored UVs with uv.method: keep, or a lighter mesh (xatlas 0.0.11 is known to crash in "
            "PackCharts on some meshes of ~80k faces)")


def _xatlas_child(positions, faces, chart, pack):
    """Runs in the child process: (vertex_map, faces, uv, (atlas width, height, count)), or an error string."""
    import xatlas  # in the child only: the parent never loads xatlas

    try:
        atlas = xatlas.Atlas()
        atlas.add_mesh(np.ascontiguousarray(positions, np.float32), np.ascontiguousarray(faces, np.uint32))
        chart_options, pack_options = xatlas.ChartOptions(), xatlas.PackOptions()
        for options, values in ((chart_options, chart), (pack_options, pack)):
            for name, value in values.items():
                setattr(options, name, value)
        atlas.generate(chart_options=chart_options, pack_options=pack_options)
        return (*atlas[0], (int(atlas.width), int(atlas.height), int(atlas.atlas_count)))
    except Exception as exc:  # noqa: BLE001 - reported to the parent as text
        return f"{type(exc).__name__}: {exc}"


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
def count_uv_charts(faces, uv):
    """Number of UV charts: connected components of faces sharing an edge with the same UVs."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    # weld vertices by UV as well as index, so a seam (same position, different UV) separates charts
    _, welded = np.unique(np.round(np.asarray(uv, np.float64), 9), axis=0, return_inverse=True)
    corners = welded.reshape(-1)[faces]
    edges = np.sort(np.concatenate([corners[:, [0, 1]], corners[:, [1, 2]], corners[:, [2, 0]]]), axis=1)
    face_of_edge = np.tile(np.arange(len(faces)), 3)
    _, edge_id = np.unique(edges, axis=0, return_inverse=True)
    edge_id = edge_id.reshape(-1)
    incidence = coo_matrix((np.ones(len(edge_id)), (face_of_edge, edge_id)))
    adjacency = incidence @ incidence.T
    n, _ = connected_components(adjacency, directed=False)
    return int(n)
