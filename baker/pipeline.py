"""Runs and verifies one job through its job type (baker.jobs.JOB_TYPES), in-process or in a child
process (baker.isolate) so that a native crash becomes a failed job with a clear message instead of
a dead batch. The stages themselves are the job type's.
"""

import ctypes
import os
import sys
import time
import traceback
from contextlib import contextmanager
from pathlib import Path

import baker
from baker.errors import BakerError
from baker.io.files import sha256_file
from baker.io.report import failure_report, read_report, versions, write_report
from baker.isolate import ChildFailed, run_isolated
from baker.jobs import JOB_TYPES
from baker.verify import VerifyContext


class JobRun:
    """What a job records while it runs: stage times, counts, metrics, warnings, outputs.

    inputs : {key: path} of the job's input files; events(kind, *fields) tells the caller about
    stages, progress and warnings as they happen.
    """

    def __init__(self, job, *, base_dir: Path, out_dir: Path, events=None):
        self.job, self.base_dir, self.out_dir = job, Path(base_dir), Path(out_dir)
        self.events = events or (lambda *event: None)
        self.inputs = {key: self.base_dir / path for key, path in job.input_files().items()}
        self.timings, self.counts, self.metrics, self.outputs, self.warnings = {}, {}, {}, {}, []
        self.stage_name = None

    @contextmanager
    def stage(self, name):
        """Time a stage and tell the caller it started (for progress display)."""
        self.stage_name = name
        self.events("stage", name)
        if os.environ.get("BAKER_TEST_SEGFAULT_IN_STAGE") == name:  # fault injection for the isolation test
            ctypes.string_at(0)
        if os.environ.get("BAKER_TEST_HANG_IN_STAGE") == name:  # fault injection for the time-out test
            time.sleep(1e6)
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
    """Run one job; returns its report (also written to ``out_dir/report.json``, last).

    The previous report is removed first, so a job stopped half-way never looks complete; so are
    temporary files a killed run left behind. The inputs are fingerprinted before they are read.
    Raises BakerError for bad input; the caller records it as the job's failure.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    start_job_folder(out_dir)
    run = JobRun(job, base_dir=base_dir, out_dir=out_dir, events=events)
    inputs = {key: fingerprint(path) for key, path in run.inputs.items()}
    JOB_TYPES[job.type].run(job, run)
    report = {
        "job": job.name,
        "type": job.type,
        "status": "ok",
        "config": job.model_dump(mode="json"),
        "inputs": inputs,
        "versions": versions(),
        "timings_s": run.timings,
        "counts": run.counts,
        "metrics": run.metrics,
        "warnings": run.warnings,
        "outputs": run.outputs,
    }
    write_report(out_dir / "report.json", report)
    return report


def start_job_folder(out_dir: Path):
    """Remove the job folder's report.json and any temporary files (``.<name>.tmp-<pid>.<ext>``)
    a killed run left, before a bake writes anything there."""
    (out_dir / "report.json").unlink(missing_ok=True)
    for stale in out_dir.rglob(".*.tmp-*"):
        stale.unlink(missing_ok=True)


def fingerprint(path: Path) -> dict:
    """An input's path, size, modification time (ns) and sha256, as report.json records it."""
    stat = path.stat()
    return {"path": str(path), "size": stat.st_size, "mtime_ns": stat.st_mtime_ns, "sha256": sha256_file(path)}


def up_to_date(job, *, base_dir: Path, out_dir: Path) -> dict | None:
    """The job's last report when re-baking would reproduce it, else None.

    Up to date: the report says ``ok``, was written by this baker version for the same resolved
    config, lists the same input files, and every output it lists is still there; and each input is
    unchanged: the same size and modification time as recorded (the fast path), or else the same
    sha256 (a file touched or copied but not changed).
    """
    try:
        report = read_report(out_dir / "report.json")
    except (OSError, ValueError):
        return None
    inputs = {key: base_dir / path for key, path in job.input_files().items()}
    if (report.get("status") != "ok" or report.get("versions", {}).get("baker") != baker.__version__
            or report.get("config") != job.model_dump(mode="json")
            or report.get("inputs", {}).keys() != inputs.keys()):
        return None
    for key, path in inputs.items():
        recorded = report["inputs"][key]
        try:
            stat = path.stat()
        except OSError:
            return None
        if recorded.get("path") != str(path) or recorded.get("size") != stat.st_size:
            return None
        if recorded.get("mtime_ns") != stat.st_mtime_ns and recorded.get("sha256") != sha256_file(path):
            return None
    if not all((out_dir / file).is_file() for file in _files(report.get("outputs", {}))):
        return None
    return report


def _files(outputs):
    """The relative file paths among a report's outputs (nested dicts and lists flattened)."""
    if isinstance(outputs, dict):
        return [file for value in outputs.values() for file in _files(value)]
    if isinstance(outputs, list):
        return [file for value in outputs for file in _files(value)]
    return [outputs] if isinstance(outputs, str) else []


def verify_job(job, *, base_dir: Path, out_dir: Path) -> dict:
    """Check a job's outputs on disk against its ``verify:`` budgets (the job type's checks).

    Returns {"passed": bool, "checks": [...], "metrics": {...}, "images": {...}, "errors": [...]} and
    writes it into ``out_dir/report.json`` under "verify"; re-render views go to ``out_dir/verify/``.
    A missing or unreadable output is an error (a failed check), never an exception.
    """
    result = {"passed": False, "checks": [], "metrics": {}, "images": {}, "errors": []}
    report_path = out_dir / "report.json"
    try:
        report = read_report(report_path)
    except (OSError, ValueError) as exc:
        result["errors"].append(f"{report_path}: no readable bake report ({type(exc).__name__}); run the job first")
        return result
    if report.get("status") != "ok":
        result["errors"].append(f"{job.name}: the bake failed: {report.get('error')}")
    else:
        try:
            JOB_TYPES[job.type].verify(job, VerifyContext(job, base_dir=base_dir, out_dir=out_dir, report=report,
                                                          result=result))
        except BakerError as exc:
            result["errors"].append(str(exc))
        result["passed"] = not result["errors"] and all(check["passed"] for check in result["checks"])
    report["verify"] = result
    write_report(report_path, report)
    return result


def run_job_isolated(job, *, base_dir: Path, out_dir: Path, on_event=None, task="bake") -> dict:
    """Run ``run_job`` (task "bake") or ``verify_job`` ("verify") in a spawned child process.

    Returns the bake report / the verify result, or a failure report (``status: failed``).

    on_event(kind, *fields) receives the child's stage/progress/warning events as they happen.
    A BakerError becomes ``status: failed`` with its message; a native crash becomes ``status: failed``
    naming the signal and the stage it happened in, with the native stack trace (faulthandler) in
    ``crash_trace``. The failure report is written to report.json.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    stage = [None]

    def events(kind, *fields):
        if kind == "stage":
            stage[0] = fields[0]
        if on_event:
            on_event(kind, *fields)

    try:
        result = run_isolated(run_task, task, job, base_dir, out_dir, on_event=events,
                              trace_path=out_dir / ".crash-trace.txt")
    except ChildFailed as failure:
        result = crash_report(job, failure, stage[0])
    return record_failure(task, job, out_dir, result)


def crash_report(job, failure: ChildFailed, stage: str | None) -> dict:
    """The failure report of a job whose process died (a native crash, a kill, a time-out)."""
    report = failure_report(job, f"baker {failure.how} during stage '{stage}' (a native library failed, or the "
                                 "process was killed; the other jobs are unaffected)", stage)
    if failure.trace:
        report["crash_trace"] = failure.trace
    return report


def record_failure(task, job, out_dir: Path, result: dict) -> dict:
    """A failed bake's report goes to its report.json (a failed verify stays a verify result)."""
    if result.get("status") == "failed" and task == "bake":
        out_dir.mkdir(parents=True, exist_ok=True)
        write_report(out_dir / "report.json", result)
    return result


def run_task(task, job, base_dir, out_dir, *, events):
    """In the child process: the bake ("bake") or the verify ("verify") of one job, with any error
    turned into a failure report."""
    stage = [None]

    def tracked(kind, *fields):
        if kind == "stage":
            stage[0] = fields[0]
        events(kind, *fields)

    try:
        if task == "verify":
            tracked("stage", "verify")
            return verify_job(job, base_dir=base_dir, out_dir=out_dir)
        return run_job(job, base_dir=base_dir, out_dir=out_dir, events=tracked)
    except BakerError as exc:
        return failure_report(job, str(exc), stage[0])
    except Exception as exc:  # noqa: BLE001 - an internal error must still not stop the batch
        report = failure_report(job, f"internal error: {type(exc).__name__}: {exc}", stage[0])
        report["traceback"] = traceback.format_exc()
        print(report["traceback"], file=sys.stderr)
        return report


def warm_up():
    """Before a worker's first job (baker.isolate.ForkServer's or Worker's ``warm``): import what a
    bake needs (trimesh, numba and the compiled kernels' modules), make numba's first dispatch,
    which sets up its type system, and look up the dependency versions report.json records. The
    parent is meanwhile loading the config and checking the inputs, so the two overlap; the fork
    server does it once for all the workers it forks. It starts no thread, casts no ray and
    creates no Embree device (the server forks after it). The imports happen with scipy and cffi
    hidden (``hidden_imports``): a bake job uses neither, and scipy was about half the worker's
    start-up."""
    with hidden_imports("scipy", "cffi"):
        import numpy as np
        import trimesh  # noqa: F401

        from baker import lowpoly, projection, raycast, texels  # noqa: F401
        from baker.mesh import unique_rows

        unique_rows(np.zeros((1, 1), np.int64))
    versions()


@contextmanager
def hidden_imports(*names):
    """While inside, importing any of ``names`` (top-level packages, and their submodules) raises
    ImportError; after, they import as usual. Libraries import these only for features baker does
    not use:
    - scipy: trimesh treats it as optional: each of its modules that uses it (convex hulls, k-d
      trees, sparse graphs) binds the scipy names on import and, without scipy, binds an error
      raised when one of them is used. Mesh loading (``trimesh.load(..., process=False)``,
      baker.io.mesh) uses none of them; a job that did would fail with trimesh's "scipy" error,
      not bake differently. numba's first dispatch imports scipy.linalg to know whether BLAS is
      there for ``np.dot``, ``np.linalg`` and ``np.inner`` inside compiled code; baker's kernels
      use none of them (``np.dot`` and ``np.linalg`` still import scipy themselves when they are
      compiled).
    - cffi: numba's type system imports it and builds an ``FFI()`` (0.05 s, with pycparser) to
      support calling cffi functions from compiled code, which baker's kernels do not.
    Measured (2 cores, loaded): scipy.spatial and scipy.optimize 0.7-1.0 s of ``import trimesh``,
    scipy.linalg 0.4 s of numba's first dispatch. A name already imported is left alone.
    """
    hidden = [name for name in names if name not in sys.modules]
    for name in hidden:
        sys.modules[name] = None  # the import system's "not importable" marker
    try:
        yield
    finally:
        for name in hidden:
            if sys.modules.get(name, 0) is None:
                del sys.modules[name]
