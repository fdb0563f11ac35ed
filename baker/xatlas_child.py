"""What the xatlas child process runs (baker.unwrap.unwrap_xatlas calls it through
baker.isolate.run_isolated, so that a crash in xatlas fails the unwrap, not the process). A module
of its own that imports only numpy and xatlas: the child unpickles the function by its module, and
baker.unwrap's imports (pydantic and the option models) took most of the child's start-up.
"""

import time

import numpy as np

CHART_TEXELS_ACROSS = 16  # the chart pass's density: texels per square root of a mesh's mean face area (see charts)


def generate(meshes, chart, pack, fit=None):
    """One xatlas atlas of ``meshes`` [(positions (V_m, 3) float32, faces (F_m, 3) uint32)], each added
    as its own mesh: ([(xref, faces, uv)] per mesh, (atlas width, height, count, charts, utilization,
    xatlas's CPU seconds, refit)), or an error string. chart, pack: xatlas.ChartOptions / PackOptions
    fields. fit (width, height): xatlas sizes its atlas by an estimate (304 x 303 when asked for 256),
    so when the atlas comes out more than 3% too large for it, a fresh atlas is generated at the
    resolution that fits (refit True), in this process: one child start instead of two."""
    import xatlas  # in the child only: the parent never loads xatlas

    try:
        atlas, summary = _fitted(lambda options: _generate(xatlas, meshes, chart, options), pack, fit)
        return [atlas[m] for m in range(len(meshes))], summary
    except Exception as exc:  # noqa: BLE001 - reported to the parent as text
        return f"{type(exc).__name__}: {exc}"


def _fitted(make, pack, fit):
    """make(pack options) -> (atlas, CPU seconds), made again at the resolution that fits ``fit`` when
    the first comes out more than 3% too large (see ``generate``): the atlas and its summary (width,
    height, count, charts, utilization, CPU seconds, refit)."""
    atlas, cpu = make(pack)
    refit = False
    if fit is not None:
        scale = min(fit[0] / atlas.width, fit[1] / atlas.height)
        if scale < 0.97:
            atlas, more = make(dict(pack, resolution=max(1, int(max(fit) * scale))))
            cpu, refit = cpu + more, True
    utilization = float(np.mean([atlas.get_utilization(k) for k in range(atlas.atlas_count)] or [0.0]))
    return atlas, (int(atlas.width), int(atlas.height), int(atlas.atlas_count), int(atlas.chart_count), utilization,
                   cpu, refit)


def _generate(xatlas, meshes, chart, pack):
    """A generated xatlas.Atlas of the meshes, and xatlas's CPU seconds."""
    atlas = xatlas.Atlas()
    for positions, faces in meshes:
        atlas.add_mesh(positions, faces)
    chart_options, pack_options = xatlas.ChartOptions(), xatlas.PackOptions()
    for options, values in ((chart_options, chart), (pack_options, pack)):
        for name, value in values.items():
            setattr(options, name, value)
    cpu = time.process_time()
    atlas.generate(chart_options=chart_options, pack_options=pack_options)
    return atlas, time.process_time() - cpu


def charts(meshes, chart):
    """The charts of each of ``meshes`` (as ``generate``) on its own: [(xref, faces, uv)] per mesh, uv
    in the mesh's units (not packed with the others), and xatlas's CPU seconds; or an error string.
    A mesh's charts depend on that mesh alone, so the meshes may be split over several processes and
    ``pack`` gives the same atlas whichever way they were.

    xatlas can only give a mesh's charts packed: it stretches each chart, axis by axis, to a whole
    number of texels (a chart 1.3 x 0.4 texels becomes 2 x 1), and ``pack`` keeps that shape. So the
    charts are made at CHART_TEXELS_ACROSS texels across a mean face of the mesh, where that rounding
    is a few % for a one-face chart, and their uv scaled back to the mesh's units. That is
    CHART_TEXELS_ACROSS^2 = 256 texels a face, whatever the faces' sizes: the pass's cost (xatlas
    rasterises and places every chart) grows with the face count, as the charting does."""
    import xatlas

    try:
        out, cpu = [], 0.0
        for mesh in meshes:
            density = _chart_density(*mesh)
            atlas, seconds = _generate(xatlas, [mesh], chart, {"texels_per_unit": density, "padding": 0})
            xref, faces, uv = atlas[0]
            out.append((xref, faces, uv * (np.array([atlas.width, atlas.height], np.float64) / density)))
            cpu += seconds
        return out, cpu
    except Exception as exc:  # noqa: BLE001 - reported to the parent as text
        return f"{type(exc).__name__}: {exc}"


def _chart_density(positions, faces):
    """Texels per unit that put CHART_TEXELS_ACROSS texels across a mean face of the mesh."""
    corners = positions.astype(np.float64)[faces]
    area = 0.5 * np.linalg.norm(np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]), axis=1).mean()
    return float(CHART_TEXELS_ACROSS / np.sqrt(area)) if np.isfinite(area) and area > 0 else 1.0


def pack(parts, options, fit=None):
    """One atlas of the charts ``parts`` [(xref, faces, uv)] (from ``charts``), each added as a UV mesh:
    the same return as ``generate``, each part's xref composed back to its mesh's vertices."""
    import xatlas

    try:
        atlas, summary = _fitted(lambda pack_options: _pack(xatlas, parts, pack_options), options, fit)
        packed = []
        for m, (xref, _, _) in enumerate(parts):
            vertex, faces, uv = atlas[m]
            packed.append((xref[vertex], faces, uv))
        return packed, summary
    except Exception as exc:  # noqa: BLE001 - reported to the parent as text
        return f"{type(exc).__name__}: {exc}"


def _pack(xatlas, parts, options):
    """A packed xatlas.Atlas of the parts' UV meshes, and xatlas's CPU seconds."""
    atlas = xatlas.Atlas()
    for _, faces, uv in parts:
        atlas.add_uv_mesh(np.ascontiguousarray(uv, np.float32), np.ascontiguousarray(faces, np.uint32))
    pack_options = xatlas.PackOptions()
    for name, value in options.items():
        setattr(pack_options, name, value)
    cpu = time.process_time()
    atlas.generate(pack_options=pack_options)
    return atlas, time.process_time() - cpu
