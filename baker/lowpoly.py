"""The low-poly as every bake takes it: normals, UVs and tangent frames, with the vertices split
where the UVs or the handedness require (``prepare_low``), and the UV layout's metrics.

Used by the bake job's stages, the benches and the tests alike, so all of them bake the same mesh.
"""

from contextlib import nullcontext
from dataclasses import dataclass, field

import numpy as np

from baker import tangents
from baker.mesh import Mesh, smooth_normals
from baker.texels import uv_overlap_stats
from baker.unwrap import UVKeep, count_uv_charts, unwrap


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


def prepare_low(mesh: Mesh, *, uv=UVKeep(), size=(1024, 1024), stage=None) -> LowPoly:
    """Normals, UVs (``uv``: baker.unwrap's UVKeep, UVXatlas or UVSpherical), tangent frames and the
    UV layout's metrics at ``size`` (width, height) texels.

    Normals: the file's when it has them (all unit length), otherwise angle-weighted smooth normals
    welded across UV seams. stage : optional stage(name) context manager timing each step
    ("normals", "uv", "tangents", "uv_metrics"), e.g. baker.pipeline.JobRun.stage.
    """
    stage = stage or (lambda name: nullcontext())
    counts, metrics, timings = {}, {}, {}
    with stage("normals"):
        normals = mesh.normals
        if normals is None or not np.all(np.linalg.norm(normals, axis=1) > 0.5):
            normals = smooth_normals(mesh.positions, mesh.faces)
            counts["normals"] = "smooth (computed)"
        else:
            counts["normals"] = "file"

    with stage("uv"):
        layout = unwrap(mesh, uv, size)
        counts.update({k: v for k, v in layout.counts.items() if k != "xatlas_s"})
        if "xatlas_s" in layout.counts:
            timings["xatlas"] = layout.counts["xatlas_s"]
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
    return LowPoly(positions, faces, normals, uvs, frames, layout.vertex_map[vertex_map], counts, metrics,
                   _uv_warnings(metrics, counts), timings)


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
    if counts.get("pole_faces"):
        warnings.append(f"{counts['pole_faces']} faces enclose a pole of the spherical projection (collapsed in u)")
    return warnings
