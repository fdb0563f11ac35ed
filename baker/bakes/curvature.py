"""The curvature map (``maps.curvature``): the high-poly's mean curvature at each texel's hit,
mapped to [0, 1] with 0.5 = flat, convex bright, concave dark; curvature.png / .exr.

MEAN CURVATURE. Per vertex of the high-poly (welded; the low-poly welded without one), from the cotangent Laplacian (Meyer, Desbrun,
Schroeder and Barr 2003, "Discrete differential-geometry operators"): the Laplace-Beltrami
operator of the position is Delta x = -2 H n, and its discrete form is M^-1 L x with L libigl's
cotangent matrix (negative semi-definite) and M the Voronoi mass matrix, so

    H = -(M^-1 L x) . n / 2,

with n the angle-weighted vertex normal orienting the sign: H = 1/r on a sphere of radius r with
outward normals (convex > 0), -1/r inside-out. Vertices on an open boundary have no full one-ring:
they get H = 0 (flat) and are counted (``boundary_vertices``). At a hit the curvature is the
barycentric interpolation of the vertex values on the high-poly face nearest to the hit point
(libigl's point-mesh distance: the projection's hits are the mean hit point of a texel's
sub-samples, on or within a sub-texel of the surface).

ENCODING. pixel = clip(0.5 + 0.5 H radius, 0, 1): a sphere of radius ``radius`` (mesh units, or % of
the high-poly's diagonal) reads 1 outside and 0 inside; curvature beyond 1/radius is clipped and
counted. The file's metadata gives ``baker:radius`` so H = (2 pixel - 1) / radius.
Measured: an icosphere of 2,562 vertices (4 subdivisions) gives H r within 1e-5 of 1 at every
vertex (tests/test_mesh_maps.py).
"""

from typing import Literal

import numpy as np
from pydantic import Field

from baker.bakes.position import fill_at_hits
from baker.options import Distance, PositiveDistance, Strict
from baker.registry import MapImage, MapResult, MapType


class CurvatureMap(Strict):
    """Mean curvature of the high-poly at the hit: curvature.png/.exr, 0.5 = flat, convex bright;
    a sphere of radius ``radius`` reads 1 (0 seen from inside)."""

    radius: PositiveDistance = Field(Distance("1%"), description="Radius of curvature that maps to 1 (convex) and 0 (concave): mesh units, or % of the high-poly's diagonal. H = (2 pixel - 1) / radius.")
    format: Literal["png8", "png16", "exr"] = Field("png16", description="8- or 16-bit grey, or half-float EXR; linear.")


class CurvatureBudgets(Strict):
    """Budgets for the curvature map."""

    clipped_fraction: float = Field(0.05, ge=0, le=1, description="Share of covered texels whose curvature lies beyond 1/radius (stored as 0 or 1).")


def projection(options):
    return {"hits": True}


def vertex_mean_curvature(positions, faces):
    """Mean curvature per vertex (see MEAN CURVATURE).

    positions : (V, 3) float; faces : (F, 3) int, a welded triangle mesh.
    Returns H (V,) float64 (1/r on a sphere of radius r, convex > 0; 0 on open-boundary and unused
    vertices) and boundary (V,) bool.
    """
    import igl  # native code: only when a curvature map is baked

    v = np.ascontiguousarray(positions, np.float64)
    f = np.ascontiguousarray(faces, np.int64)
    # 1. the cotangent Laplacian of the positions, per unit Voronoi area: -2 H n
    laplacian = igl.cotmatrix(v, f)
    area = igl.massmatrix(v, f, igl.MASSMATRIX_TYPE_VORONOI).diagonal()
    used = area > 0
    mean_normal = np.zeros_like(v)
    mean_normal[used] = -(laplacian @ v)[used] / (2.0 * area[used, None])
    # 2. signed by the angle-weighted vertex normal
    normals = igl.per_vertex_normals(v, f, igl.PER_VERTEX_NORMALS_WEIGHTING_TYPE_ANGLE)
    h = np.einsum("ij,ij->i", mean_normal, np.nan_to_num(normals))
    # 3. open-boundary vertices (on an edge used by one face) have no full one-ring: flat
    edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    unique, count = np.unique(edges, axis=0, return_counts=True)
    boundary = np.zeros(len(v), bool)
    boundary[unique[count == 1].ravel()] = True
    h[boundary | ~used] = 0.0
    return h, boundary


def curvature_at(points, positions, faces, values):
    """Per-vertex ``values`` (V,) interpolated at the point of the mesh nearest to each of
    ``points`` (P, 3). Returns (P,) float64."""
    import igl

    v = np.ascontiguousarray(positions, np.float64)
    f = np.ascontiguousarray(faces, np.int64)
    _, face, closest = igl.point_mesh_squared_distance(np.ascontiguousarray(points, np.float64), v, f)
    # barycentrics of the closest point in its face (Ericson's 2x2 system)
    a, b, c = v[f[face, 0]], v[f[face, 1]], v[f[face, 2]]
    e1, e2, d = b - a, c - a, closest - a
    d11, d12, d22 = (e1 * e1).sum(1), (e1 * e2).sum(1), (e2 * e2).sum(1)
    d1, d2 = (d * e1).sum(1), (d * e2).sum(1)
    det = d11 * d22 - d12 * d12
    det = np.where(det > 0, det, 1.0)
    w1, w2 = (d22 * d1 - d12 * d2) / det, (d11 * d2 - d12 * d1) / det
    corner = values[f[face]]
    return (1.0 - w1 - w2) * corner[:, 0] + w1 * corner[:, 1] + w2 * corner[:, 2]


def bake(options, state):
    """curvature.<ext>; metrics radius (mesh units), mean_curvature_min/max over the hits (1/mesh
    units), clipped_texels, boundary_vertices."""
    from baker.mesh import weld

    p = state.projection
    target = state.high if state.high is not None else weld(state.low_mesh)  # one-rings across UV seams
    radius = options.radius.resolve(state.diagonal)
    h_vertex, boundary = vertex_mean_curvature(target.positions, target.faces)
    h = np.zeros(p.hit_valid.shape, np.float64)
    h[p.hit_valid] = curvature_at(p.hit_position[p.hit_valid], target.positions, target.faces, h_vertex)
    scaled = 0.5 + 0.5 * h * radius
    pixels = fill_at_hits(np.clip(scaled, 0.0, 1.0), p.hit_valid, p.covered, padding=state.job.padding, background=0.5)
    values = h[p.hit_valid]
    clipped = int(((scaled < 0) | (scaled > 1))[p.hit_valid].sum())
    metadata = {"baker:map": "curvature", "baker:radius": radius,
                "baker:encoding": "mean curvature H = (2 pixel - 1) / radius (1/mesh units), 0.5 = flat, convex bright"}
    warnings = (f"curvature: {clipped} texels curve more than 1/radius ({radius:g}) and were clipped",) if clipped else ()
    metrics = {"radius": radius, "mean_curvature_min": float(values.min()) if len(values) else 0.0,
               "mean_curvature_max": float(values.max()) if len(values) else 0.0,
               "clipped_texels": clipped, "boundary_vertices": int(boundary.sum())}
    return MapResult(MapImage("curvature", pixels.astype(np.float32), options.format, metadata),
                     metrics=metrics, warnings=warnings)


def verify(options, budgets, ctx):
    pixels, _ = ctx.read_map("curvature")
    values = pixels[..., 0][ctx.covered(pixels.shape[:2])]
    clipped = (values <= 0.0) | (values >= 1.0) | ~np.isfinite(values)
    return {"clipped_fraction": float(clipped.mean()) if len(values) else 0.0}


MAP_TYPE = MapType(name="curvature", options=CurvatureMap, budgets=CurvatureBudgets, projection=projection,
                   bake=bake, verify=verify, painter="curvature")
