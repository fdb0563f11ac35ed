"""The low-poly as every bake takes it: normals, UVs and tangent frames, with the vertices split
where the UVs or the handedness require (``prepare_low``), and the UV layout's metrics.

Used by the bake job's stages, the benches and the tests alike, so all of them bake the same mesh.
"""

from contextlib import nullcontext
from dataclasses import dataclass, field

import numpy as np

from baker import tangents
from baker.errors import MeshError
from baker.mesh import SHARP_ANGLE, Mesh, corner_normals, hard_edges, smooth_normals, split_by_corners
from baker.texels import uv_overlap_stats
from baker.unwrap import UVKeep, count_uv_charts, unwrap, uv_distortion


@dataclass(frozen=True)
class LowPoly:
    """The prepared low-poly, V' output vertices.

    positions (V', 3), normals (V', 3) unit, uv (V', 2) bottom-left origin, tangents (V', 4)
    (xyz unit, w = +-1, B = w N x T), faces (F, 3); vertex_map (V',) the loaded vertex each output
    vertex came from. counts, metrics, warnings, timings: what the report records of it.
    """

    positions: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    uv: np.ndarray
    tangents: np.ndarray
    vertex_map: np.ndarray
    counts: dict = field(default_factory=dict)
    metrics: dict = field(default_factory=dict)
    warnings: list = field(default_factory=list)
    timings: dict = field(default_factory=dict)

    def arrays(self) -> dict:
        """positions, faces, normals, uv, tangents: the dict the projection, the AO bake and write_glb take."""
        return dict(positions=self.positions, faces=self.faces, normals=self.normals, uv=self.uv, tangents=self.tangents)


def prepare_low(mesh: Mesh, *, uv=UVKeep(), size=(1024, 1024), normals=None, sharp_angle=None, stage=None) -> LowPoly:
    """Normals, UVs (``uv``: baker.unwrap's UVKeep, UVXatlas or UVSpherical), tangent frames and the
    UV layout's metrics at ``size`` (width, height) texels.

    normals : 'file' (the file's own, split where the file splits them: its hard edges), 'smooth'
    (angle-weighted, welded across every split: no hard edge), 'auto_sharp' (smooth, split at
    edges whose faces' normals differ by more than ``sharp_angle`` degrees, default SHARP_ANGLE);
    None: 'file' when the mesh has normals, else 'smooth'. A hard edge must be a UV seam, since a
    tangent-space map cannot hold a normal jump inside a chart: xatlas cuts along them, and the
    hard edges inside a chart are counted (``hard_edges_in_charts``, a UV budget) and warned of.
    stage : optional stage(name) context manager timing each step ("normals", "uv", "tangents",
    "uv_metrics"), e.g. baker.pipeline.JobRun.stage.
    """
    stage = stage or (lambda name: nullcontext())
    counts, metrics, timings = {}, {}, {}
    with stage("normals"):
        mesh, normals, loaded_vertex, counts["normals"] = low_normals(mesh, normals, sharp_angle)

    with stage("uv"):
        layout = unwrap(mesh.with_(normals=normals), uv, size)
        counts.update({k: v for k, v in layout.counts.items() if k not in ("xatlas_s", "xatlas_cpu_s")})
        if "xatlas_s" in layout.counts:
            timings["xatlas"], timings["xatlas_cpu"] = layout.counts["xatlas_s"], layout.counts["xatlas_cpu_s"]
        positions, normals = mesh.positions[layout.vertex_map], normals[layout.vertex_map]

    with stage("tangents"):
        frames, faces, vertex_map, tangent_counts = tangents.compute_tangents(positions, layout.faces, normals, layout.uv)
        positions, normals, uvs = positions[vertex_map], normals[vertex_map], layout.uv[vertex_map]
        counts["split_vertices"] = int(len(vertex_map) - len(mesh.positions))
        counts["handedness_split_vertices"] = tangent_counts["split_vertices"]
        counts.update(vertices=len(positions), faces=len(faces))
        metrics.update(fallback_frames=tangent_counts["fallback_frames"],
                       degenerate_uv_faces=tangent_counts["degenerate_uv_faces"])

    with stage("uv_metrics"):
        counts["uv_charts"] = count_uv_charts(faces, uvs)
        metrics.update(uv_layout_metrics(uvs, faces, size))
        metrics.update(uv_distortion(positions, faces, uvs))
        corners_a, corners_b = hard_edges(positions, faces, normals)
        flat_uv = uvs[faces.reshape(-1)]
        in_chart = np.isclose(flat_uv[corners_a], flat_uv[corners_b], atol=1e-7).all(axis=(1, 2))
        counts["hard_edges"] = int(len(corners_a))
        metrics["hard_edges_in_charts"] = int(in_chart.sum())
    return LowPoly(positions, faces, normals, uvs, frames, loaded_vertex[layout.vertex_map[vertex_map]], counts,
                   metrics, _uv_warnings(metrics, counts), timings)


LOW_NORMALS = ("file", "smooth", "auto_sharp")


def low_normals(mesh: Mesh, normals=None, sharp_angle=None):
    """The low-poly's normals by ``normals`` (see prepare_low): (mesh, normals (V', 3), vertex_map
    (V',) into the loaded vertices, what was used). 'auto_sharp' splits vertices at its hard edges."""
    has_file = mesh.normals is not None and bool(np.all(np.linalg.norm(mesh.normals, axis=1) > 0.5))
    if normals is None:
        normals = "file" if has_file else "smooth"
    if normals not in LOW_NORMALS:
        raise ValueError(f"low_normals must be one of {', '.join(LOW_NORMALS)} (got {normals!r})")
    identity = np.arange(len(mesh.positions))
    if normals == "file":
        if not has_file:
            raise MeshError(f"{mesh.source}: low_normals is 'file' but the mesh has no (unit) normals "
                            "(no vn, NORMAL or smoothing groups); use low_normals: smooth or auto_sharp")
        source = mesh.counts.get("normals", "file")
        return mesh, mesh.normals, identity, "file" if source == "file" else f"file ({source})"
    if normals == "smooth":
        return mesh, smooth_normals(mesh.positions, mesh.faces), identity, "smooth (computed)"
    angle = SHARP_ANGLE if sharp_angle is None else sharp_angle
    vertex_map, faces, split = split_by_corners(mesh.faces, corner_normals(mesh.positions, mesh.faces, angle))
    mesh = mesh.with_(positions=mesh.positions[vertex_map], faces=faces,
                      uv=None if mesh.uv is None else mesh.uv[vertex_map], normals=split)
    return mesh, split, vertex_map, f"auto_sharp at {angle:g} deg"


def uv_layout_metrics(uv, faces, size):
    """UV overlap fraction (at ``size`` (width, height) texels), out-of-[0, 1] fraction, covered fraction."""
    width, height = size
    corners = uv[faces]
    outside = ((corners < 0) | (corners > 1)).any(axis=(1, 2))
    stats = uv_overlap_stats(uv, faces, height, width)
    return {
        "uv_overlap_fraction": float(stats["overlap_fraction"]),
        "uv_out_of_unit_fraction": float(outside.mean()),
        "uv_covered_fraction": float(stats["covered_texels"] / (width * height)),
    }


def _uv_warnings(metrics, counts):
    warnings = []
    if metrics["uv_overlap_fraction"] > 0:
        warnings.append(f"UV overlap: {100 * metrics['uv_overlap_fraction']:.2f}% of covered texels are claimed by two or more faces")
    if metrics["uv_out_of_unit_fraction"] > 0:
        warnings.append(f"{100 * metrics['uv_out_of_unit_fraction']:.2f}% of faces have UVs outside [0, 1] (they bake nowhere)")
    if metrics["degenerate_uv_faces"]:
        warnings.append(f"{metrics['degenerate_uv_faces']} faces have (near-)zero UV area (no tangent contribution)")
    if metrics["fallback_frames"]:
        warnings.append(f"{metrics['fallback_frames']} vertices got a fallback tangent frame (no usable UV derivative)")
    if metrics["hard_edges_in_charts"]:
        warnings.append(f"{metrics['hard_edges_in_charts']} hard edges of the low-poly lie inside UV charts: a "
                        "tangent-space map cannot hold a normal jump there (make them UV seams, or bake with low_normals: smooth)")
    if counts.get("xatlas_crashed_clusters"):
        warnings.append(f"xatlas crashed with uv.clusters {counts['xatlas_crashed_clusters']}; unwrapped with "
                        f"{counts['xatlas_clusters']} clusters instead")
    if counts.get("xatlas_folded_clusters"):
        warnings.append(f"xatlas folded charts over themselves with {counts['xatlas_folded_clusters']} clusters; "
                        f"unwrapped with {counts['xatlas_clusters']} instead")
    if counts.get("uv_folded_faces"):
        warnings.append(f"{counts['uv_folded_faces']} UV triangles are folded over their chart (they overlap): "
                        "try a larger uv.clusters")
    if counts.get("pole_faces"):
        warnings.append(f"{counts['pole_faces']} faces enclose a pole of the spherical projection (collapsed in u)")
    return warnings
