"""Runs a batch's job tasks (bakes or verifies) where ``baker run`` sends them: on a local pool of
long-lived worker processes, or on a Dask cluster; and which jobs a run takes (``--shard``).

Every job runs isolated (baker.isolate.Worker): a native crash, a kill or a time-out fails that job
with its native stack trace and the batch goes on; the worker is replaced. The local pool's
workers are forked from one warmed process (baker.isolate.ForkServer), so N workers pay for the
imports and the warm-up once. Each job's worker output
(stdout, stderr, one line per stage, progress step and warning) goes to ``<job>/bake.log`` or
``<job>/verify.log``.
"""

import socket
import threading
import time
import uuid
from collections import deque
from multiprocessing.connection import wait
from pathlib import Path

from baker.errors import ConfigError
from baker.io.report import failure_report
from baker.isolate import ForkServer, Worker
from baker.parallel import THREADS_VARIABLE, cores
from baker.pipeline import crash_report, record_failure, run_task

TRACE_FILE = ".crash-trace.txt"
WARM_UP = "baker.pipeline:warm_up"  # what a new worker imports before its first job


class Interrupted(Exception):
    """Ctrl-C during a batch: ``results`` of the jobs that finished, ``cancelled`` (names of the jobs
    that were running and were stopped), ``not_run`` (names of the jobs not started)."""

    def __init__(self, results, cancelled, not_run):
        super().__init__("interrupted")
        self.results, self.cancelled, self.not_run = results, cancelled, not_run


def parse_shard(text: str) -> tuple[int, int]:
    """'K/N' -> (K, N) with 0 <= K < N; ConfigError otherwise."""
    try:
        k, n = (int(part) for part in text.split("/"))
    except ValueError:
        k, n = -1, 0
    if not (n >= 1 and 0 <= k < n):
        raise ConfigError(f"--shard {text!r}: expected K/N with 0 <= K < N, e.g. 0/4 (K is 0-based, as Kubernetes' "
                          "JOB_COMPLETION_INDEX)")
    return k, n


def shard_jobs(jobs, k: int, n: int):
    """The jobs whose index in the config's job list is congruent to k modulo n."""
    return [job for index, job in enumerate(jobs) if index % n == k]


def threads_per_worker(workers: int) -> int:
    """Ray/tile threads each of ``workers`` concurrent jobs gets so that workers x threads <= cores
    (at least 1)."""
    return max(1, cores() // max(1, workers))


def _sweep_temporary(out_dir: Path, pid: int):
    """Remove the temporary files (``.<name>.tmp-<pid>.<ext>``) a killed process left in a job folder."""
    for stale in out_dir.rglob(f".*.tmp-{pid}*"):
        stale.unlink(missing_ok=True)


class LocalPool:
    """Up to ``size`` worker processes on this machine, forked from a warmed ForkServer when first
    needed and kept for the next job (and the next task: ``run --verify`` verifies on the same
    workers); a worker that died is replaced by a new fork.

    threads : BAKER_THREADS of each worker (its jobs' ray/tile threads).
    timeout_s : seconds a job may take before its worker is stopped and the job fails (0 = none).
    server : the ForkServer (e.g. started early by the caller, adopted: closed with the pool); None:
        one is started now.
    """

    def __init__(self, size: int, *, threads: int, timeout_s: float = 0, server=None):
        self.size, self.threads, self.timeout_s = max(1, size), threads, timeout_s
        self.server = server if server is not None else ForkServer(warm=WARM_UP)
        self.workers: list[Worker] = []

    def run(self, task, jobs, base_dir, output, *, on_event=None, on_done=None) -> dict:
        """Run ``task`` ("bake" or "verify") for every job; returns {job name: report or verify result}.

        on_event(job, kind, *fields): a job's stage / progress / warning events as they happen.
        on_done(job, result, seconds): as each job finishes, in completion order.
        Raises Interrupted on Ctrl-C, after stopping the running jobs and removing their temporary files.
        """
        queue, running, results = deque(jobs), {}, {}
        try:
            while queue or running:
                while queue and (worker := self._idle_worker()) is not None:
                    job = queue.popleft()
                    out_dir = output / job.name
                    out_dir.mkdir(parents=True, exist_ok=True)
                    worker.submit(run_task, task, job, base_dir, out_dir, trace_path=out_dir / TRACE_FILE,
                                  log_path=out_dir / f"{task}.log", timeout_s=self.timeout_s,
                                  env={THREADS_VARIABLE: str(self.threads)})
                    running[worker] = [job, time.perf_counter(), None]
                deadlines = [w.deadline for w in running if w.deadline is not None]
                timeout = max(0.0, min(deadlines) - time.monotonic()) if deadlines else None
                ready = set(wait([w.connection for w in running], timeout))
                for worker in list(running):
                    job, started, stage = running[worker]
                    if worker.connection in ready:
                        kind, value = worker.receive()
                    elif worker.expired():
                        kind, value = "failed", worker.abort(f"timed out after {self.timeout_s:g} s")
                    else:
                        continue
                    if kind == "event":
                        if value[0] == "stage":
                            running[worker][2] = value[1]
                        if on_event:
                            on_event(job, *value)
                        continue
                    if kind == "failed":  # the worker died: the job fails, a new worker takes the next one
                        self.workers.remove(worker)
                        _sweep_temporary(output / job.name, worker.pid)
                        value = crash_report(job, value, stage)
                    elif kind == "error":
                        value = failure_report(job, f"internal error: {type(value).__name__}: {value}", stage)
                    del running[worker]
                    results[job.name] = record_failure(task, job, output / job.name, value)
                    if on_done:
                        on_done(job, results[job.name], time.perf_counter() - started)
        except KeyboardInterrupt:
            for worker, (job, _, _) in running.items():
                worker.kill()
                self.workers.remove(worker)
                _sweep_temporary(output / job.name, worker.pid)
                (output / job.name / TRACE_FILE).unlink(missing_ok=True)
            raise Interrupted(results, [job.name for job, _, _ in running.values()],
                              [job.name for job in queue]) from None
        return results

    def _idle_worker(self):
        for worker in self.workers:
            if not worker.busy:
                return worker
        if len(self.workers) < self.size:
            self.workers.append(Worker(env={THREADS_VARIABLE: str(self.threads)}, warm=WARM_UP, server=self.server))
            return self.workers[-1]
        return None

    def close(self):
        for worker in self.workers:
            worker.close(wait=False)
        for worker in self.workers:
            worker.close()
        self.workers = []
        self.server.close()


class DaskExecutor:
    """Jobs sent to a Dask distributed cluster (``pip install 'baker[dask]'``), one task per job; on
    the Dask worker each job still runs isolated in a baker worker process. Inputs are read and
    outputs written by path: the client and every worker must see the same files at the same paths
    (shared storage, docs/farm.md).
    """

    def __init__(self, scheduler: str, *, timeout_s: float = 0):
        try:
            from distributed import Client
        except ImportError:
            raise ConfigError("--executor dask needs Dask's distributed scheduler: pip install 'baker[dask]'") from None
        try:
            self.client = Client(scheduler, timeout="10s")
        except (OSError, TimeoutError) as exc:
            raise ConfigError(f"--scheduler {scheduler}: cannot connect to a Dask scheduler ({exc})") from None
        self.timeout_s = timeout_s

    def run(self, task, jobs, base_dir, output, *, on_event=None, on_done=None) -> dict:
        """As LocalPool.run; on_event only sees when each job starts ("stage", "sent to Dask")."""
        from distributed import Event, as_completed

        stop = Event(f"baker-stop-{uuid.uuid4().hex}", client=self.client)
        started, results = time.perf_counter(), {}
        futures = {self.client.submit(run_on_dask_worker, task, job, base_dir, output / job.name, stop.name,
                                      self.timeout_s, key=f"baker-{task}-{job.name}-{uuid.uuid4().hex[:8]}",
                                      pure=False): job for job in jobs}
        for job in jobs:
            if on_event:
                on_event(job, "stage", "sent to Dask")
        try:
            for future in as_completed(futures):
                job = futures[future]
                try:
                    result, seconds = future.result()
                except Exception as exc:  # noqa: BLE001 - e.g. KilledWorker: the Dask worker died
                    result = record_failure(task, job, output / job.name, failure_report(
                        job, f"the Dask worker running it failed: {type(exc).__name__}: {exc}", None))
                    seconds = time.perf_counter() - started
                results[job.name] = result
                if on_done:
                    on_done(job, result, seconds)
        except KeyboardInterrupt:
            from distributed import wait as wait_futures

            stop.set()  # each task stops its job (or does not start it), removes its temporary files, returns
            unfinished = [f for f in futures if futures[f].name not in results]
            wait_futures(unfinished, timeout=30)
            started = {futures[f].name for f in unfinished if f.status == "finished" and f.result()[0].get("started")}
            self.client.cancel(unfinished)
            names = [futures[f].name for f in unfinished]
            raise Interrupted(results, [n for n in names if n in started], [n for n in names if n not in started]) from None
        return results

    def close(self):
        self.client.close()


_idle_workers: list[Worker] = []  # a Dask worker process's baker workers between tasks
_idle_lock = threading.Lock()


def run_on_dask_worker(task, job, base_dir, out_dir, stop_name, timeout_s):
    """On a Dask worker: ``run_task`` in an isolated baker worker (kept for the next task); a crash, a
    kill or a time-out is a failed job. An input the worker cannot see is a failed job naming it.
    Returns (result, seconds)."""
    from distributed import Event, get_worker

    where = f"Dask worker {get_worker().address} on {socket.gethostname()}"
    for key, relative in job.input_files().items():
        path = Path(base_dir) / relative
        if not path.is_file():
            report = failure_report(job, f"{path}: input '{key}' not found on {where}: baker's Dask executor reads "
                                         "inputs by path, so every worker must see the client's files at the same "
                                         "paths (shared storage, docs/farm.md)", "load")
            return record_failure(task, job, Path(out_dir), report), 0.0
    stop, stage, started = Event(stop_name), [None], time.perf_counter()
    if stop.is_set():  # the client was stopped before this task started
        return {"status": "cancelled"}, 0.0
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    with _idle_lock:
        worker = _idle_workers.pop() if _idle_workers else None
    if worker is None:
        worker = Worker(env={THREADS_VARIABLE: str(threads_per_worker(get_worker().state.nthreads))}, warm=WARM_UP)
    worker.submit(run_task, task, job, base_dir, out_dir, trace_path=out_dir / TRACE_FILE,
                  log_path=out_dir / f"{task}.log", timeout_s=timeout_s)
    result = None
    while result is None:
        if worker.connection.poll(1.0):
            kind, value = worker.receive()
            if kind == "event":
                stage[0] = value[1] if value[0] == "stage" else stage[0]
                continue
            if kind == "failed":
                _sweep_temporary(out_dir, worker.pid)
                value = crash_report(job, value, stage[0])
            elif kind == "error":
                value = failure_report(job, f"internal error: {type(value).__name__}: {value}", stage[0])
            result = value
        elif worker.expired():
            _sweep_temporary(out_dir, worker.pid)
            result = crash_report(job, worker.abort(f"timed out after {timeout_s:g} s"), stage[0])
        elif stop.is_set():
            worker.kill()
            _sweep_temporary(out_dir, worker.pid)
            (out_dir / TRACE_FILE).unlink(missing_ok=True)
            return {"status": "cancelled", "started": True}, time.perf_counter() - started
    if worker.process.poll() is None:
        with _idle_lock:
            _idle_workers.append(worker)
    return record_failure(task, job, out_dir, result), time.perf_counter() - started
