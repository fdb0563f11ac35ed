"""What a map type and a job type declare: the entries of the tables in ``baker.bakes`` (MAP_TYPES)
and ``baker.jobs`` (JOB_TYPES), which the config, pipeline, verify, chart and report read.

docs/architecture.md has the recipe for a new map type (one module and one table line).
"""

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np
from pydantic import BaseModel


@dataclass(frozen=True)
class MapImage:
    """One file a map writes: in the job folder, named by the job's ``naming`` (baker.delivery.output_stem)
    with the extension of ``fmt`` (baker.io.images formats); ``stem`` is the map's name.

    pixels : (H, W) or (H, W, C) float32; metadata : written into the file (PNG text, EXR header).
    """

    stem: str
    pixels: np.ndarray
    fmt: str
    metadata: dict


@dataclass(frozen=True)
class MapResult:
    """What a map type's ``bake`` returns. The bake job writes ``image``, records ``metrics`` under
    the map's name (when not None) and the warnings, and references the image from the GLB's material ``slot``
    (a glTF texture slot, e.g. 'normalTexture') when the image is a PNG. ``image`` may be a tuple
    of images (a map of several files, e.g. one per transferred texture): each is written, and
    report.json's outputs list them under the map's name as {stem: file}; ``slot`` is then None."""

    image: MapImage | tuple
    metrics: dict | None = None
    warnings: tuple[str, ...] = ()
    slot: str | None = None


@dataclass(frozen=True)
class MapType:
    """A map a bake job can produce: ``maps.<name>`` in the YAML, ``verify.<name>`` its budgets.

    options    : the pydantic model of ``maps.<name>`` (its options and defaults).
    budgets    : the pydantic model of ``verify.<name>``, or None (no checks).
    bake       : bake(options, state) -> MapResult; ``state`` is the bake job's state
                 (baker.jobs.bake.BakeState: the prepared low-poly, the high-poly, the resolved ray
                 distances, the shared caster, and ``state.projection`` when ``projection`` asks).
    projection : projection(options) -> what the map needs from the job's one shared projection
                 (baker.projection.project keywords: ``normal={space, convention}``, ``distance=True``,
                 ``hits=True``, ``hit_faces=True``, and the high-poly's shading options ``high_normals``
                 / ``sharp_angle`` of baker.mesh.shading; ``high_parts=True``: load the high-poly with
                 its parts' names, baker.io.mesh.load_mesh(parts=True)),
                 or None when the map casts its own rays (or none).
    verify     : verify(options, budgets, ctx) -> metrics dict, compared with ``budgets``; ``ctx`` is
                 baker.verify.VerifyContext (the files on disk, the input meshes). None: no checks.
    error      : error(image, reference, covered) -> float, the difference ``baker chart`` plots
                 between two bakes of this map ((H, W, C) stored values, (H, W) bool); default RMSE.
    error_units : what ``error`` measures, for the chart's legend.
    relief     : how the report's 3D viewer (baker.io.viewer) reads this map for parallax occlusion and
                 cone stepping: 'height' (channel 0 = height, 1 = highest, range in baker:height_min /
                 baker:height_max), 'cone' (R = depth, G = sqrt cone ratio, baker.bakes.cone), or None.
    channels   : the channels of the stored image (``pack`` picks one of a map with several).
    painter    : the identifier Substance Painter's mesh-map slots auto-assign from a file name
                 (``naming: painter``), or None (the map's name is used).
    """

    name: str
    options: type[BaseModel]
    bake: Callable[[Any, Any], MapResult]
    budgets: type[BaseModel] | None = None
    projection: Callable[[Any], dict] | None = None
    verify: Callable[[Any, Any, Any], dict] | None = None
    error: Callable[[np.ndarray, np.ndarray, np.ndarray], float] | None = None
    error_units: str = "RMSE"
    relief: str | None = None
    channels: int = 1
    painter: str | None = None


@dataclass(frozen=True)
class JobType:
    """A kind of job: ``type: <name>`` in the YAML.

    config       : the pydantic model of the job's YAML block (its ``type`` field is Literal[name]).
    run          : run(job, run) -> None: the job's stages, recorded in ``run`` (baker.pipeline.JobRun:
                   stage timings, counts, metrics, warnings, outputs).
    verify       : verify(job, ctx) -> None: adds checks, metrics and images to ``ctx`` (baker.verify).
    check_input  : check_input(key, path) -> None: the job's input ``key`` (from the config's
                   ``input_files()``) loads as the stages load it (``baker validate``); raises
                   BakerError naming the file.
    covered      : covered(job, out_dir, report) -> (H, W) bool: the texels the job's maps cover,
                   over which ``baker chart`` measures each map's error; None: not chartable.
    environment  : environment(out_dir, report) -> (H, W, 3) float32 equirect radiance (row 0 the
                   zenith, baker.envmap.projections) or None: what the report's 3D viewer lights the
                   other jobs' meshes with; None: the job gives no environment.
    """

    name: str
    config: type[BaseModel]
    run: Callable[[Any, Any], None]
    verify: Callable[[Any, Any], None]
    check_input: Callable[[str, Any], None]
    covered: Callable[[Any, Any, dict], np.ndarray] | None = None
    environment: Callable[[Any, dict], np.ndarray | None] | None = None
