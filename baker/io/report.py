"""report.json: what a job did (status, config, input hashes, versions, timings, counts, metrics,
warnings, outputs, and its verify result), written atomically."""

import functools
import json
import platform
from importlib import metadata

import baker
from baker.io.files import write_bytes_atomic

DEPENDENCIES = ("numpy", "trimesh", "xatlas", "libigl", "embreex", "OpenImageIO", "pydantic", "PyYAML", "scipy")


def versions() -> dict:
    """baker's, Python's and each dependency's version (None when not installed)."""
    return dict(_versions())


@functools.cache
def _versions():
    """versions(), looked up once per process (each lookup scans the installed packages' metadata:
    0.1 s for all of them, which a worker paid again for every job)."""
    found = {"baker": baker.__version__, "python": platform.python_version()}
    for name in DEPENDENCIES:
        try:
            found[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            found[name] = None
    return found


def write_report(path, report):
    write_bytes_atomic(path, (json.dumps(report, indent=2, sort_keys=False) + "\n").encode())


def read_report(path) -> dict:
    """A report.json; OSError or ValueError when it is missing or not JSON."""
    return json.loads(path.read_text())


def failure_report(job, error: str, stage: str | None) -> dict:
    return {"job": job.name, "type": job.type, "status": "failed", "stage": stage, "error": error,
            "config": job.model_dump(mode="json"), "versions": versions()}
