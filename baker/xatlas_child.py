"""What the xatlas child process runs (baker.unwrap.unwrap_xatlas calls it through
baker.isolate.run_isolated, so that a crash in xatlas fails the unwrap, not the process). A module
of its own that imports only numpy and xatlas: the child unpickles the function by its module, and
baker.unwrap's imports (pydantic and the option models) took most of the child's start-up.
"""

import time

import numpy as np


def generate(meshes, chart, pack):
    """One xatlas atlas of ``meshes`` [(positions (V_m, 3) float32, faces (F_m, 3) uint32)], each added
    as its own mesh: ([(xref, faces, uv)] per mesh, (atlas width, height, count, charts, utilization,
    xatlas's CPU seconds)), or an error string. chart, pack: xatlas.ChartOptions / PackOptions fields."""
    import xatlas  # in the child only: the parent never loads xatlas

    try:
        atlas = xatlas.Atlas()
        for positions, faces in meshes:
            atlas.add_mesh(positions, faces)
        chart_options, pack_options = xatlas.ChartOptions(), xatlas.PackOptions()
        for options, values in ((chart_options, chart), (pack_options, pack)):
            for name, value in values.items():
                setattr(options, name, value)
        cpu = time.process_time()
        atlas.generate(chart_options=chart_options, pack_options=pack_options)
        cpu = time.process_time() - cpu
        utilization = float(np.mean([atlas.get_utilization(k) for k in range(atlas.atlas_count)] or [0.0]))
        return ([atlas[m] for m in range(len(meshes))],
                (int(atlas.width), int(atlas.height), int(atlas.atlas_count), int(atlas.chart_count), utilization,
                 cpu))
    except Exception as exc:  # noqa: BLE001 - reported to the parent as text
        return f"{type(exc).__name__}: {exc}"
