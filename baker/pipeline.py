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
    out_dir.mkdir(parents=True, exist_ok=True)
    run = JobRun(job, base_dir=base_dir, out_dir=out_dir, events=events)
    JOB_TYPES[job.type].run(job, run)
    report = {
        "job": job.name,
        "type": job.type,
        "status": "ok",
        "config": job.model_dump(mode="json"),
        "inputs": {key: {"path": str(path), "sha256": sha256_file(path)} for key, path in run.inputs.items()},
        "versions": versions(),
        "timings_s": run.timings,
        "counts": run.counts,
        "metrics": run.metrics,
        "warnings": run.warnings,
        "outputs": run.outputs,
    }
    write_report(out_dir / "report.json", report)
    return report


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
        result = run_isolated(_task, task, job, base_dir, out_dir, on_event=events, trace_path=out_dir / ".crash-trace.txt")
    except ChildFailed as failure:
        result = failure_report(job, f"baker {failure.how} during stage '{stage[0]}' (a native library failed; "
                                     "the other jobs are unaffected)", stage[0])
        if failure.trace:
            result["crash_trace"] = failure.trace
    if result.get("status") == "failed" and task == "bake":
        write_report(out_dir / "report.json", result)
    return result


def _task(task, job, base_dir, out_dir, *, events):
    """In the child: the bake or the verify, with any error turned into a failure report."""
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
