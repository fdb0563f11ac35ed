"""Speed-vs-accuracy sweeps: re-bake one job with each value of one option, measure each map's error
against the highest-quality setting (the last value given) and the bake's wall time, and chart them.

    baker chart CONFIG.yaml --job NAME --sweep supersample=1,2,3,4

Errors: each map type's own (baker.registry.MapType.error: the normal map's mean angle in degrees
between decoded normals), else the RMSE of the stored values, over the texels the job type says its
maps cover (baker.registry.JobType.covered: the UVs of a bake, a light map's alpha).
"""

import time
from pathlib import Path

import numpy as np
import yaml

from baker.bakes import MAP_TYPES
from baker.config import Config
from baker.errors import ConfigError
from baker.io.files import atomic_path
from baker.io.images import read_image
from baker.io.report import read_report, write_report
from baker.jobs import JOB_TYPES
from baker.pipeline import run_job_isolated

IMAGE_SUFFIXES = (".png", ".exr", ".hdr")


def parse_sweep(text):
    """'maps.ao.samples=8,16,32' -> (['maps', 'ao', 'samples'], [8, 16, 32]) (YAML scalars)."""
    if "=" not in text:
        raise ConfigError(f"--sweep {text!r}: expected KEY=V1,V2,... (e.g. supersample=1,2,4)")
    key, values = text.split("=", 1)
    parsed = [yaml.safe_load(value) for value in values.split(",") if value.strip()]
    if len(parsed) < 2:
        raise ConfigError(f"--sweep {text!r}: give at least two values")
    return key.split("."), parsed


def sweep_job(job, key, values, *, base_dir: Path, out_dir: Path, on_event=None):
    """Bake ``job`` once per value of the dotted ``key`` into ``out_dir/chart/<key>=<value>/``.

    Returns {"key", "values", "seconds", "errors": {map: [error per value]}, "png"} and writes the
    chart PNG into ``out_dir``. The last value is the reference (error 0 by definition).
    """
    job_type = JOB_TYPES[job.type]
    if job_type.covered is None:
        raise ConfigError(f"baker chart: {job.type} jobs have no per-texel maps to chart (bake and lightmap jobs do)")
    dotted = ".".join(key)
    runs = []
    for value in values:
        data = job.model_dump(mode="json", exclude_unset=True)  # what the user wrote: re-validates cleanly
        node = data
        for part in key[:-1]:
            node = node.setdefault(part, {}) if isinstance(node.get(part), dict) or part not in node else node[part]
        node[key[-1]] = value
        try:
            variant = Config.model_validate({"jobs": [data]}).jobs[0]
        except Exception as exc:  # a pydantic ValidationError
            raise ConfigError(f"--sweep {dotted}={value!r}: {exc}") from None
        folder = out_dir / "chart" / f"{dotted}={value}"
        start = time.perf_counter()
        report = run_job_isolated(variant, base_dir=base_dir, out_dir=folder, on_event=on_event)
        if report["status"] != "ok":
            raise ConfigError(f"--sweep {dotted}={value!r}: the bake failed: {report['error']}")
        bake_seconds = sum(report["timings_s"].values())
        runs.append((value, folder, report, bake_seconds, time.perf_counter() - start))

    reference_value, reference_folder, reference_report, *_ = runs[-1]
    maps = [name for name, file in reference_report["outputs"].items()
            if isinstance(file, str) and Path(file).suffix.lower() in IMAGE_SUFFIXES]
    covered = job_type.covered(job, reference_folder, reference_report)
    errors = {name: [map_error(folder / report["outputs"][name], reference_folder / reference_report["outputs"][name],
                               covered, error=_error_of(name)) for _, folder, report, *_ in runs] for name in maps}
    result = {"key": dotted, "values": values, "seconds": [run[3] for run in runs], "errors": errors,
              "error_units": {name: MAP_TYPES[name].error_units if name in MAP_TYPES else "RMSE" for name in maps},
              "reference": reference_value}
    result["png"] = plot_sweep(result, out_dir / f"chart_{dotted}.png", title=f"{job.name}: {dotted}")
    return result


def _error_of(name):
    """The map type's error function, else RMSE (outputs that are not map types)."""
    map_type = MAP_TYPES.get(name)
    return map_type.error if map_type is not None and map_type.error is not None else rmse


def rmse(image, reference, covered):
    """RMS difference of the stored values over the ``covered`` texels."""
    return float(np.sqrt(((image - reference) ** 2)[covered].mean()))


def map_error(path, reference_path, covered, *, error=rmse):
    """error(image, reference, covered) of one stored map against the reference map."""
    image, reference = read_image(path), read_image(reference_path)
    if image.shape != reference.shape:
        raise ConfigError(f"{path}: size {image.shape[:2]} differs from the reference {reference.shape[:2]}: "
                          "sweep options that do not change the map size")
    return error(image, reference, covered)


def plot_sweep(result, path, *, title):
    """Time (x) vs error (y) for each map, points labelled with the swept value; returns the file name."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axis = plt.subplots(figsize=(6, 4), dpi=100)
    for name, errors in result["errors"].items():
        seconds, values = result["seconds"][:-1], result["values"][:-1]  # the reference has error 0
        axis.plot(seconds, errors[:-1], marker="o", label=f"{name} ({result['error_units'][name]})")
        for x, y, value in zip(seconds, errors[:-1], values):
            axis.annotate(str(value), (x, y), textcoords="offset points", xytext=(4, 4), fontsize=8)
    axis.set_xlabel("bake wall time (s)")
    axis.set_ylabel(f"error vs {result['key']}={result['reference']}")
    axis.set_yscale("log")
    axis.set_title(title)
    axis.grid(True, which="both", alpha=0.3)
    axis.legend()
    figure.tight_layout()
    with atomic_path(path) as tmp:
        figure.savefig(tmp, format="png", metadata={"Software": None})
    plt.close(figure)
    return Path(path).name


def record_chart(report_path, chart):
    """Add (or replace) a chart in the job's report.json, for report.html."""
    report = read_report(Path(report_path))
    report["charts"] = [c for c in report.get("charts", []) if c["key"] != chart["key"]] + [chart]
    write_report(report_path, report)
