"""The one thread-pool loop of the package: ``map_chunks``.

Every parallel loop in baker maps a function over independent chunks of work (tiles, ray chunks,
row chunks, blocks of orders) whose results are written to disjoint places or combined in item
order, so outputs never depend on the thread count. The chunks run on Python threads: the work
releases the GIL (numpy, BLAS, Embree, numba nogil kernels).

The default thread count is one per core, or ``BAKER_THREADS`` where that is set: ``baker run
--jobs N`` sets it in each of its N worker processes (cores // N), so N jobs at once do not
oversubscribe the machine. "Cores" are those this process may use (``cores``): its CPU affinity
(taskset, Slurm, Kubernetes' static CPU manager) and its cgroup's CPU quota (Docker ``--cpus``,
Kubernetes ``resources.limits.cpu``), not the machine's count.
"""

import itertools
import os
from collections import deque
from concurrent.futures import ThreadPoolExecutor

__all__ = ["cores", "default_threads", "map_chunks"]

THREADS_VARIABLE = "BAKER_THREADS"

_END = object()  # marks an exhausted iterator


def default_threads() -> int:
    """Threads a parallel loop uses when not told: ``BAKER_THREADS`` if set (a positive integer),
    else one per core."""
    value = os.environ.get(THREADS_VARIABLE, "")
    if value:
        try:
            threads = int(value)
        except ValueError:
            threads = 0
        if threads < 1:
            raise ValueError(f"{THREADS_VARIABLE}={value!r}: not a positive integer")
        return threads
    return cores()


def cores() -> int:
    """The cores this process may use: its CPU affinity, capped by its cgroup's CPU quota (rounded
    up; cgroup v2 ``cpu.max``, else v1 ``cpu.cfs_quota_us`` / ``cpu.cfs_period_us``), at least 1."""
    count = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    quota = _cgroup_quota()
    return max(1, min(count, quota) if quota else count)


def _cgroup_quota(root="/sys/fs/cgroup"):
    """The CPU quota of this process's cgroup in cores (rounded up), or None when it has none."""
    for path, parse in ((f"{root}/cpu.max", lambda text: text.split()),
                        (f"{root}/cpu/cpu.cfs_quota_us", lambda text: [text.strip(), _read(f"{root}/cpu/cpu.cfs_period_us")])):
        text = _read(path)
        if text is None:
            continue
        quota = quota_cores(*parse(text))
        if quota:
            return quota
    return None


def quota_cores(quota, period):
    """Cores of a CFS quota (``max`` or a negative quota: none, None), rounded up."""
    try:
        quota, period = int(quota), int(period)
    except (TypeError, ValueError):
        return None
    return -(-quota // period) if quota > 0 and period > 0 else None


def _read(path):
    try:
        with open(path) as file:
            return file.read()
    except OSError:
        return None


def map_chunks(work, items, *, threads=None):
    """Yield work(item) for each item, in item order, computed by `threads` worker threads
    (default: ``default_threads()``); at most 2 * threads items in flight, so memory stays
    bounded; with threads == 1 or a single item, in the calling thread, no pool.

    An exception in work is raised from the iteration (items not yet started are cancelled and the
    pool is shut down first). items is any iterable, consumed lazily in the calling thread.
    Closing the generator early (``close()``, ``break`` out of a for loop that then drops it)
    cancels the items not yet started and waits for the running ones, so no worker outlives it.
    A generator: wrap it in list() for a list of the results.
    """
    threads = max(1, int(threads or default_threads()))
    items = iter(items)
    if threads == 1:
        for item in items:
            yield work(item)
        return
    first = next(items, _END)
    if first is _END:
        return
    second = next(items, _END)
    if second is _END:  # a single item: no pool
        yield work(first)
        return
    pool = ThreadPoolExecutor(max_workers=threads, thread_name_prefix="map_chunks")
    pending = deque()
    items = itertools.chain((first, second), items)
    try:
        while True:
            if len(pending) == 2 * threads:  # draw the next item only once one is handed out
                yield pending.popleft().result()
            item = next(items, _END)
            if item is _END:
                break
            pending.append(pool.submit(work, item))
        while pending:
            yield pending.popleft().result()
    finally:
        pool.shutdown(wait=True, cancel_futures=True)

