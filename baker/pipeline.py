"""Runs one job: the only module that knows the stage order.

    load meshes -> normals -> UVs -> tangent frames -> UV metrics -> (maps) -> GLB -> report

``run_job`` runs in-process; ``run_job_isolated`` runs it in a child process so that a native crash
(a segfault in a C extension) becomes a failed job with a clear message instead of a dead batch.
"""

import ctypes
import faulthandler
import json
import multiprocessing
import os
import platform
import signal
import sys
import time
import traceback
from contextlib import contextmanager
from importlib import metadata
from pathlib import Path

import numpy as np

import baker
from baker.config import BakeJob, resolve_distance
from baker.errors import BakerError
from baker.io.files import sha256_file, write_bytes_atomic

DEPENDENCIES = ("numpy", "trimesh", "xatlas", "libigl", "embreex", "OpenImageIO", "pydantic", "PyYAML", "scipy")


class JobRun:
    """What a job records while it runs: stage times, counts, metrics, warnings, outputs."""

    def __init__(self, job, events=None):
        self.job, self.events = job, events or (lambda *event: None)
        self.timings, self.counts, self.metrics, self.outputs, self.warnings = {}, {}, {}, {}, []
        self.stage_name = None

    @contextmanager
    def stage(self, name):
        """Time a stage and tell the caller it started (for progress display)."""
        self.stage_name = name
        self.events("stage", name)
        if os.environ.get("BAKER_TEST_SEGFAULT_IN_STAGE") == name:  # fault injection for the isolation test
            ctypes.string_at(0)
        start = time.perf_counter()
        try:
            yield
        finally:
            self.timings[name] = round(time.perf_counter() - start, 4)

    def progress(self, done, total):
        self.events("progress", self.stage_name, done, total)

    def warn(self, message):
        self.warnings.append(message)
        self.events("warning", message)


def run_job(job, *, base_dir: Path, out_dir: Path, events=None) -> dict:
    """Run one job; returns its report (also written to ``out_dir/report.json``).

    Raises BakerError for bad input; the caller records it as the job's failure.
    """
    run = JobRun(job, events)
    out_dir.mkdir(parents=True, exist_ok=True)
    inputs = {key: base_dir / path for key, path in job.input_files().items()}
    if isinstance(job, BakeJob):
        _run_bake(job, inputs, out_dir, run)
    else:
        _run_envmap(job, base_dir, out_dir, run)
    report = {
        "job": job.name,
        "type": job.type,
        "status": "ok",
        "config": job.model_dump(mode="json"),
        "inputs": {key: {"path": str(path), "sha256": sha256_file(path)} for key, path in inputs.items()},
        "versions": versions(),
        "timings_s": run.timings,
        "counts": run.counts,
        "metrics": run.metrics,
        "warnings": run.warnings,
        "outputs": run.outputs,
    }
    write_report(out_dir / "report.json", report)
    return report


def _run_bake(job: BakeJob, inputs, out_dir, run: JobRun):
    from baker import tangents, unwrap
    from baker.io.gltf import write_glb
    from baker.io.mesh import load_mesh
    from baker.mesh import smooth_normals, weld

    with run.stage("load"):
        low = load_mesh(inputs["low"])
        high = weld(load_mesh(inputs["high"])) if "high" in inputs else None
        run.counts.update(low_vertices_loaded=len(low.positions), low_faces=len(low.faces),
                          removed_degenerate_faces=low.counts["degenerate_faces"],
                          removed_duplicate_faces=low.counts["duplicate_faces"])
        if high is not None:
            run.counts.update(high_vertices=len(high.positions), high_faces=len(high.faces))
        for mesh in (low, high):
            if mesh is not None and mesh.counts["degenerate_faces"] + mesh.counts["duplicate_faces"]:
                run.warn(f"{mesh.source}: removed {mesh.counts['degenerate_faces']} degenerate and "
                         f"{mesh.counts['duplicate_faces']} duplicate faces")

    with run.stage("normals"):
        # the file's normals when it has them, otherwise angle-weighted and welded across UV seams
        normals = low.normals
        if normals is None or not np.all(np.linalg.norm(normals, axis=1) > 0.5):
            normals = smooth_normals(low.positions, low.faces)
            run.counts["normals"] = "smooth (computed)"
        else:
            run.counts["normals"] = "file"

    with run.stage("uv"):
        layout = _unwrap(job, low)
        run.counts.update({k: v for k, v in layout.counts.items() if k != "xatlas_s"})
        if "xatlas_s" in layout.counts:
            run.timings["xatlas"] = layout.counts["xatlas_s"]
        positions, normals = low.positions[layout.vertex_map], normals[layout.vertex_map]

    with run.stage("tangents"):
        frames, faces, vertex_map, tangent_counts = tangents.compute_tangents(positions, layout.faces, normals, layout.uv)
        positions, normals, uv = positions[vertex_map], normals[vertex_map], layout.uv[vertex_map]
        run.counts["split_vertices"] = int(len(vertex_map) - len(low.positions))
        run.counts["handedness_split_vertices"] = tangent_counts["split_vertices"]
        run.counts.update(vertices=len(positions), faces=len(faces))
        run.metrics.update(fallback_frames=tangent_counts["fallback_frames"],
                           degenerate_uv_faces=tangent_counts["degenerate_uv_faces"])

    with run.stage("uv_metrics"):
        run.counts["uv_charts"] = unwrap.count_uv_charts(faces, uv)
        run.metrics.update(uv_layout_metrics(uv, faces, job.width_height))
        _warn_uv_metrics(run)

    low_arrays = dict(positions=positions, faces=faces, normals=normals, uv=uv, tangents=frames)
    textures = {}
    maps = job.maps
    if any((maps.normal, maps.height, maps.displacement, maps.ao)):
        from baker.raycast import EmbreeCaster

        target = high if high is not None else low
        front, back = (resolve_distance(d, target.diagonal) for d in (job.ray.front, job.ray.back))
        run.counts.update(ray_front=front, ray_back=back)
        caster = EmbreeCaster(target.positions, target.faces)
        try:
            cage = _load_cage(inputs["cage"], low, layout.vertex_map[vertex_map]) if "cage" in inputs else None
            if maps.normal or maps.height or maps.displacement:
                with run.stage("project"):
                    textures.update(_bake_projection(job, low_arrays, target, cage, front, back, caster, out_dir, run))
            if maps.ao:
                with run.stage("ao"):
                    ao, metrics = bake_ao_texels(job, low_arrays, target if high is not None else None, cage,
                                                 front, back, caster, seed=job.seed, progress=run.progress)
                    textures.update(_write_ao(job, ao, metrics, out_dir, run))
        finally:
            caster.close()

    with run.stage("write_mesh"):
        write_glb(out_dir / "mesh.glb", **low_arrays, textures=textures, name=job.name)
        run.outputs["mesh"] = "mesh.glb"


def _run_envmap(job, base_dir, out_dir, run: JobRun):
    """Environment-map job (baker.envmap.job): resample and pre-convolve a panorama."""
    from baker.envmap.job import run_envmap_job

    def progress(stage, done, total):
        if stage != run.stage_name:
            run.stage_name = stage
            run.events("stage", stage)
        run.events("progress", stage, done, total)

    result = run_envmap_job(job, base_dir=base_dir, out_dir=out_dir, progress=progress)
    run.timings.update(result.pop("timings_s"))
    run.metrics.update(result.pop("metrics"))
    run.outputs.update(result.pop("outputs"))
    for warning in result.pop("warnings"):
        run.warn(warning)
    run.metrics.update(result)  # the irradiance and specular sections


def _load_cage(path, low, vertex_map):
    """Cage positions for the output vertices; the cage must have the low-poly's faces (same topology)."""
    from baker.errors import MeshError
    from baker.io.mesh import load_mesh

    cage = load_mesh(path)
    if len(cage.positions) != len(low.positions) or not np.array_equal(cage.faces, low.faces):
        raise MeshError(f"{path}: the cage must have the low-poly's topology ({len(low.positions)} vertices, "
                        f"{len(low.faces)} faces in the same order); it has {len(cage.positions)} vertices, "
                        f"{len(cage.faces)} faces")
    return cage.positions[vertex_map]


def _sharp_angle(job):
    """The high-poly's sharp-edge angle for the projection (maps.normal's, else its default)."""
    from baker.config import NormalMap

    return (job.maps.normal or NormalMap()).sharp_angle


def _bake_projection(job, low_arrays, high, cage, front, back, caster, out_dir, run):
    """Normal, height and displacement maps from one set of projection rays; {glTF slot: file}."""
    from baker.bakes.height import encode_height
    from baker.bakes.normal import project
    from baker.io.images import EXTENSIONS, write_image

    maps = job.maps
    width, height = job.width_height
    normal = dict(space=maps.normal.space, convention=maps.normal.convention) if maps.normal else None
    result = project(low_arrays, {"positions": high.positions, "faces": high.faces}, height=height, width=width,
                     supersample=job.supersample, adaptive=job.adaptive, front=front, back=back,
                     cage_positions=cage, rule=None if cage is not None else job.ray.rule,
                     high_normals=maps.normal.high_normals if maps.normal else "smooth",
                     sharp_angle=_sharp_angle(job), padding=job.padding,
                     normal=normal, distance=bool(maps.height or maps.displacement), caster=caster,
                     progress=run.progress)
    metrics = result["metrics"]
    run.metrics["projection"] = metrics
    if metrics["miss_fraction"] > 0:
        run.warn(f"projection: {100 * metrics['miss_fraction']:.2f}% of rays missed the high-poly "
                 f"({metrics['missed_texels']} texels filled from neighbours); raise ray.front/ray.back if this is large")
    textures = {}
    if maps.normal:
        name = "normal" + EXTENSIONS[maps.normal.format]
        write_image(out_dir / name, result["normal"], fmt=maps.normal.format, metadata={
            "baker:map": "normal", "baker:space": maps.normal.space, "baker:convention": maps.normal.convention,
            "baker:encoding": "rgb = (n + 1) / 2, linear", "baker:tangents": "mesh.glb TANGENT (MikkTSpace-compatible)"})
        run.outputs["normal"] = name
        if name.endswith(".png"):
            textures["normalTexture"] = out_dir / name
    if maps.height:
        pixels, (lo, hi), clipped = encode_height(result["distance"], result["covered"], range=maps.height.range)
        name = "height" + EXTENSIONS[maps.height.format]
        write_image(out_dir / name, pixels, fmt=maps.height.format, metadata={
            "baker:map": "height", "baker:height_min": lo, "baker:height_max": hi,
            "baker:encoding": "d = min + pixel * (max - min), mesh units, positive outward along the low-poly normal"})
        run.outputs["height"] = name
        run.metrics["height"] = {"min": lo, "max": hi, "clipped_texels": clipped}
        if clipped:
            run.warn(f"height: {clipped} covered texels fall outside maps.height.range {[lo, hi]} and were clipped")
    if maps.displacement:
        write_image(out_dir / "displacement.exr", result["distance"], fmt="exr32", metadata={
            "baker:map": "displacement", "baker:units": "mesh units, positive outward along the low-poly normal"})
        run.outputs["displacement"] = "displacement.exr"
        covered = result["distance"][result["covered"]]
        run.metrics["displacement"] = {"min": float(covered.min()), "max": float(covered.max())} if len(covered) else {}
    return textures


def bake_ao_texels(job, low_arrays, high, cage, front, back, caster, *, seed, progress=None):
    """The job's AO map: at each texel's hit on the high-poly (the projection's own rule, cage
    included; one hit a texel), or on the low-poly itself without a high. Shared with verify's
    seed + 1 re-bake. Returns (ao (H, W) float32, metrics)."""
    from baker.bakes.ao import bake_ao_at_hits, bake_ao_map
    from baker.bakes.normal import project

    options = job.maps.ao
    width, height = job.width_height
    target = high.positions if high is not None else low_arrays["positions"]
    distance = resolve_distance(options.distance, float(np.linalg.norm(np.ptp(target, axis=0))))
    if high is None:
        ao, _, metrics = bake_ao_map(low_arrays, None, height=height, width=width, samples=options.samples,
                                     distance=distance, seed=seed, padding=job.padding, method=options.method,
                                     caster=caster, progress=progress)
        return ao, metrics
    hits = project(low_arrays, {"positions": high.positions, "faces": high.faces}, height=height, width=width,
                   supersample=1, front=front, back=back, cage_positions=cage,
                   rule=None if cage is not None else job.ray.rule, padding=0, hits=True, caster=caster,
                   high_normals=job.maps.normal.high_normals if job.maps.normal else "smooth",
                   sharp_angle=_sharp_angle(job), progress=progress)
    ao, metrics = bake_ao_at_hits(hits, caster, samples=options.samples, distance=distance, seed=seed,
                                  method=options.method, padding=job.padding)
    metrics["projection_miss_fraction"] = hits["metrics"]["miss_fraction"]
    return ao, metrics


def _write_ao(job, ao, metrics, out_dir, run):
    """Write ao.png; {glTF slot: file}."""
    from baker.io.images import EXTENSIONS, write_image

    options = job.maps.ao
    run.metrics["ao"] = metrics
    if metrics.get("missed_texels"):
        run.warn(f"ao: {metrics['missed_texels']} texels found no high-poly (filled from neighbours)")
    name = "ao" + EXTENSIONS[options.format]
    write_image(out_dir / name, ao, fmt=options.format, metadata={
        "baker:map": "ao", "baker:samples": options.samples, "baker:distance": metrics["distance"],
        "baker:method": options.method, "baker:encoding": "1 = unoccluded, linear"})
    run.outputs["ao"] = name
    return {"occlusionTexture": out_dir / name}


def _unwrap(job, low):
    from baker import unwrap

    method = job.uv.method
    if method == "keep":
        return unwrap.keep_uv(low.uv, low.faces, source=low.source)
    if method == "xatlas":
        pack = job.uv.pack.model_dump()
        pack["resolution"] = pack["resolution"] or max(job.width_height)
        pack = {"blockAlign" if k == "block_align" else "bruteForce" if k == "brute_force" else k: v
                for k, v in pack.items()}
        return unwrap.unwrap_xatlas(low.positions, low.faces, chart=job.uv.chart.model_dump(), pack=pack,
                                    timeout_s=job.uv.timeout_s, source=low.source)
    return unwrap.unwrap_spherical(low.positions, low.faces, center=job.uv.center, projection=job.uv.projection)


def uv_layout_metrics(uv, faces, width_height):
    """UV overlap fraction (at the job's map size), out-of-[0, 1] fraction, covered fraction."""
    from baker.texels import uv_overlap_stats

    width, height = width_height
    corners = uv[faces]
    outside = ((corners < 0) | (corners > 1)).any(axis=(1, 2))
    stats = uv_overlap_stats(uv, faces, height, width)
    return {
        "uv_overlap_fraction": float(stats["overlap_fraction"]),
        "uv_out_of_unit_fraction": float(outside.mean()),
        "uv_covered_fraction": float(stats["covered_texels"] / (width * height)),
    }


def _warn_uv_metrics(run):
    m = run.metrics
    if m["uv_overlap_fraction"] > 0:
        run.warn(f"UV overlap: {100 * m['uv_overlap_fraction']:.2f}% of covered texels are claimed by two or more faces")
    if m["uv_out_of_unit_fraction"] > 0:
        run.warn(f"{100 * m['uv_out_of_unit_fraction']:.2f}% of faces have UVs outside [0, 1] (they bake nowhere)")
    if m["degenerate_uv_faces"]:
        run.warn(f"{m['degenerate_uv_faces']} faces have (near-)zero UV area (no tangent contribution)")
    if m["fallback_frames"]:
        run.warn(f"{m['fallback_frames']} vertices got a fallback tangent frame (no usable UV derivative)")
    if run.counts.get("pole_faces"):
        run.warn(f"{run.counts['pole_faces']} faces enclose a pole of the spherical projection (collapsed in u)")


# --------------------------------------------------------------------------------------------- reports
def versions() -> dict:
    found = {"baker": baker.__version__, "python": platform.python_version()}
    for name in DEPENDENCIES:
        try:
            found[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            found[name] = None
    return found


def write_report(path, report):
    write_bytes_atomic(path, (json.dumps(report, indent=2, sort_keys=False) + "\n").encode())


def failure_report(job, error: str, stage: str | None) -> dict:
    return {"job": job.name, "type": job.type, "status": "failed", "stage": stage, "error": error,
            "config": job.model_dump(mode="json"), "versions": versions()}


# ---------------------------------------------------------------------------------- crash isolation
def run_job_isolated(job, *, base_dir: Path, out_dir: Path, on_event=None, task="bake") -> dict:
    """Run ``run_job`` (task "bake") or ``verify_job`` ("verify") in a spawned child process.

    Returns the bake report / the verify result, or a failure report (``status: failed``).

    on_event(kind, *fields) receives the child's stage/progress/warning events as they happen.
    A BakerError becomes ``status: failed`` with its message; a native crash becomes ``status: failed``
    naming the signal and the stage it happened in, with the native stack trace (faulthandler) in
    ``crash_trace``. The failure report is written to report.json.
    """
    context = multiprocessing.get_context("spawn")  # a fresh interpreter: no inherited threads or locks
    receiver, sender = context.Pipe(duplex=False)  # unbuffered: events sent before a crash still arrive
    out_dir.mkdir(parents=True, exist_ok=True)
    trace_path = out_dir / ".crash-trace.txt"
    child = context.Process(target=_child, args=(sender, task, job, base_dir, out_dir, trace_path))
    child.start()
    sender.close()
    stage, result = None, None
    while result is None:
        try:
            event = receiver.recv()
        except EOFError:  # the child is gone
            break
        if event[0] == "result":
            result = event[1]
            continue
        if event[0] == "stage":
            stage = event[1]
        if on_event:
            on_event(*event)
    child.join()
    if result is None:
        code = child.exitcode
        how = f"crashed with {signal.Signals(-code).name}" if code is not None and code < 0 else f"exited with code {code}"
        result = failure_report(job, f"baker {how} during stage '{stage}' (a native library failed; "
                                     "the other jobs are unaffected)", stage)
        if trace_path.is_file():
            result["crash_trace"] = trace_path.read_text(errors="replace")
    trace_path.unlink(missing_ok=True)
    if result.get("status") == "failed" and task == "bake":
        write_report(out_dir / "report.json", result)
    return result


def _child(sender, task, job, base_dir, out_dir, trace_path):
    trace = open(trace_path, "w")  # noqa: SIM115 - must stay open until the process ends
    faulthandler.enable(file=trace)  # a native crash writes the Python stack here
    stage = [None]

    def events(kind, *fields):
        if kind == "stage":
            stage[0] = fields[0]
        sender.send((kind, *fields))

    try:
        if task == "verify":
            from baker.verify import verify_job

            events("stage", "verify")
            report = verify_job(job, base_dir=base_dir, out_dir=out_dir)
        else:
            report = run_job(job, base_dir=base_dir, out_dir=out_dir, events=events)
    except BakerError as exc:
        report = failure_report(job, str(exc), stage[0])
    except Exception as exc:  # noqa: BLE001 - an internal error must still not stop the batch
        report = failure_report(job, f"internal error: {type(exc).__name__}: {exc}", stage[0])
        report["traceback"] = traceback.format_exc()
        print(report["traceback"], file=sys.stderr)
    sender.send(("result", report))
    sender.close()
