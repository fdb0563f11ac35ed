"""baker.parallel.map_chunks: item order, results equal to the serial loop, exceptions, the calling
thread for one thread or one item, the bound on items in flight, shutdown on early close."""

import os
import threading

import numpy as np
import pytest

from baker.parallel import map_chunks

BARRIER_TIMEOUT = 60  # s; only so a broken pool fails instead of hanging (no timing is asserted)


def _square_rows(seed):
    """A little numpy work per item: (64,) float64 from its own generator."""
    x = np.random.default_rng(seed).standard_normal((64, 64))
    return (x @ x.T).sum(axis=1)


@pytest.mark.parametrize("threads", [None, 1, 2, 3, 8])
def test_results_in_item_order_equal_to_the_serial_loop(threads):
    items = list(range(37))
    serial = [_square_rows(i) for i in items]
    results = list(map_chunks(_square_rows, items, threads=threads))
    assert len(results) == len(serial)
    for got, want in zip(results, serial):
        assert np.array_equal(got, want)


def test_order_kept_when_later_items_finish_first():
    # item k waits for item k + 1 to finish, so they complete in reverse order
    n = 4
    done = [threading.Event() for _ in range(n + 1)]
    done[n].set()

    def work(k):
        assert done[k + 1].wait(BARRIER_TIMEOUT)
        done[k].set()
        return k

    assert list(map_chunks(work, range(n), threads=n)) == list(range(n))


def test_any_iterable_and_no_items():
    assert list(map_chunks(lambda x: 2 * x, iter(range(5)), threads=2)) == [0, 2, 4, 6, 8]
    assert list(map_chunks(lambda x: 2 * x, (x for x in range(5)), threads=2)) == [0, 2, 4, 6, 8]
    assert list(map_chunks(lambda x: x, [], threads=4)) == []


def test_one_thread_or_one_item_runs_in_the_calling_thread():
    caller = threading.get_ident()
    assert set(map_chunks(lambda _: threading.get_ident(), range(10), threads=1)) == {caller}
    assert list(map_chunks(lambda _: threading.get_ident(), [0], threads=4)) == [caller]
    assert list(map_chunks(lambda _: threading.get_ident(), iter([0]), threads=4)) == [caller]


def test_several_threads_run_items_concurrently_off_the_calling_thread():
    threads = 3
    barrier = threading.Barrier(threads, timeout=BARRIER_TIMEOUT)  # only passes with 3 items at once

    def work(_):
        barrier.wait()
        return threading.get_ident()

    idents = list(map_chunks(work, range(2 * threads), threads=threads))
    assert threading.get_ident() not in idents
    assert len(set(idents)) == threads


def test_exception_in_work_is_raised_from_the_iteration():
    def work(k):
        if k == 5:
            raise ValueError("item 5")
        return k

    got = []
    with pytest.raises(ValueError, match="item 5"):
        for result in map_chunks(work, range(20), threads=3):
            got.append(result)
    assert got == [0, 1, 2, 3, 4]  # results before the failing item still come, in order
    with pytest.raises(ValueError, match="item 5"):
        list(map_chunks(work, range(20), threads=1))


@pytest.mark.parametrize("threads", [1, 2, 4])
def test_at_most_two_times_threads_items_in_flight(threads):
    # in flight: drawn from items (submitted) and not yet handed to the consumer
    lock = threading.Lock()
    state = {"in_flight": 0, "most": 0}

    def items():
        for k in range(50):
            with lock:
                state["in_flight"] += 1
                state["most"] = max(state["most"], state["in_flight"])
            yield k

    results = []
    for result in map_chunks(lambda k: k * k, items(), threads=threads):
        with lock:
            state["in_flight"] -= 1
        results.append(result)
    assert results == [k * k for k in range(50)]
    assert state["in_flight"] == 0
    assert 1 <= state["most"] <= 2 * threads


def test_items_are_drawn_ahead_of_the_consumer_up_to_the_bound():
    # the consumer holds the first result until 2 * threads items have been drawn: the pool
    # fills its look-ahead while the consumer works, and never goes past it
    threads = 2
    lock = threading.Lock()
    drawn = []

    def items():
        for k in range(20):
            with lock:
                drawn.append(k)
            yield k

    results = map_chunks(lambda k: k, items(), threads=threads)
    assert next(results) == 0
    assert len(drawn) == 2 * threads  # drawn before the first result is yielded
    assert list(results) == list(range(1, 20))


def test_closing_early_shuts_the_pool_down():
    threads = 2
    lock = threading.Lock()
    started, finished = [], []

    def work(k):
        with lock:
            started.append(k)
        with lock:
            finished.append(k)
        return k

    before = set(threading.enumerate())
    results = map_chunks(work, range(1000), threads=threads)
    assert [next(results) for _ in range(3)] == [0, 1, 2]
    results.close()
    # no item is started after close, every started item has finished, no worker thread is left
    with lock:
        count = len(started)
    assert count <= 3 + 2 * threads
    assert sorted(started) == sorted(finished)
    assert {t for t in threading.enumerate() if t.name.startswith("map_chunks")} - before == set()
    assert len(started) == count


def test_cores_follow_the_cpu_affinity_and_the_cgroup_quota(tmp_path):
    """A process limited to one CPU (taskset: as Slurm or a static CPU manager do) sizes its
    default threads and a batch's --jobs to it; a cgroup quota caps the count, rounded up."""
    import shutil
    import subprocess
    import sys

    from baker.parallel import _cgroup_quota, cores, quota_cores

    if shutil.which("taskset") is None:
        pytest.skip("taskset (util-linux) is not installed")
    script = "from baker.parallel import cores, default_threads; print(cores(), default_threads())"
    env = {k: v for k, v in os.environ.items() if k != "BAKER_THREADS"}
    one = subprocess.run(["taskset", "-c", "0", sys.executable, "-c", script], capture_output=True, text=True, env=env)
    assert one.stdout.split() == ["1", "1"], one.stderr
    assert 1 <= cores() <= (os.cpu_count() or 1)
    assert quota_cores("max", "100000") is None and quota_cores("-1", "100000") is None
    assert quota_cores("150000", "100000") == 2 and quota_cores("50000", "100000") == 1
    (tmp_path / "cpu.max").write_text("250000 100000\n")
    assert _cgroup_quota(str(tmp_path)) == 3
    (tmp_path / "cpu.max").write_text("max 100000\n")
    assert _cgroup_quota(str(tmp_path)) is None
    (tmp_path / "cpu.max").unlink()
    (tmp_path / "cpu").mkdir()
    (tmp_path / "cpu" / "cpu.cfs_quota_us").write_text("100000\n")
    (tmp_path / "cpu" / "cpu.cfs_period_us").write_text("100000\n")
    assert _cgroup_quota(str(tmp_path)) == 1
