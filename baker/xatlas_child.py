"""What the xatlas child process runs (baker.unwrap.unwrap_xatlas calls it through
baker.isolate.run_isolated, so that a crash in xatlas fails the unwrap, not the process). A module
of its own that imports only numpy and xatlas: the child unpickles the function by its module, and
baker.unwrap's imports (pydantic and the option models) took most of the child's start-up.
"""

import time

import numpy as np


def generate(meshes, chart, pack, fit=None):
    """One xatlas atlas of ``meshes`` [(positions (V_m, 3) float32, faces (F_m, 3) uint32)], each added
    as its own mesh: ([(xref, faces, uv)] per mesh, (atlas width, height, count, charts, utilization,
    xatlas's CPU seconds, refit)), or an error string. chart, pack: xatlas.ChartOptions / PackOptions
    fields. fit (width, height): xatlas sizes its atlas by an estimate (304 x 303 when asked for 256),
    so when the atlas comes out more than 3% too large for it, a fresh atlas is generated at the
    resolution that fits (refit True), in this process: one child start instead of two."""
    import xatlas  # in the child only: the parent never loads xatlas

    try:
        atlas, cpu = _generate(xatlas, meshes, chart, pack)
        refit = False
        if fit is not None:
            scale = min(fit[0] / atlas.width, fit[1] / atlas.height)
            if scale < 0.97:
                atlas, more = _generate(xatlas, meshes, chart, dict(pack, resolution=max(1, int(max(fit) * scale))))
                cpu, refit = cpu + more, True
        utilization = float(np.mean([atlas.get_utilization(k) for k in range(atlas.atlas_count)] or [0.0]))
        return ([atlas[m] for m in range(len(meshes))],
                (int(atlas.width), int(atlas.height), int(atlas.atlas_count), int(atlas.chart_count), utilization,
                 cpu, refit))
    except Exception as exc:  # noqa: BLE001 - reported to the parent as text
        return f"{type(exc).__name__}: {exc}"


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
