"""baker run as a batch: the worker pool (parallel, crash isolation, time-outs, per-job logs), Ctrl-C
and kills, incremental re-bakes, sharding, byte-identical outputs whatever the worker count; and
--executor dask on a real distributed.LocalCluster on loopback (outputs byte-identical to a local run,
a failing job does not stop the others, a killed worker fails its job, an input a worker cannot see
is a clear failure)."""

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import dask
import numpy as np
import pytest
from distributed import Client, LocalCluster
from fixtures import arrays, grid, write_obj

from baker.batch import run_on_dask_worker
from baker.config import load_config
from baker.io.html import thumbnail_name

BUMP = 0.05  # height of the high-poly's bumps over the flat low-poly


def bumps(x, y):
    """h = BUMP sin(2 pi x) sin(2 pi y) and its derivatives."""
    w = 2 * np.pi
    return (BUMP * np.sin(w * x) * np.sin(w * y), BUMP * w * np.cos(w * x) * np.sin(w * y),
            BUMP * w * np.sin(w * x) * np.cos(w * y))


# the `baker` command's entry point (baker.__main__, which forks the workers' fork server first thing)
def baker(*args, env=None):
    return subprocess.run([sys.executable, "-m", "baker", *map(str, args)], capture_output=True, text=True,
                          env={**os.environ, **(env or {})}, timeout=600)


def start_baker(*args, env=None, pass_fds=()):
    return subprocess.Popen([sys.executable, "-m", "baker", *map(str, args)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env={**os.environ, **(env or {})}, pass_fds=pass_fds)


HANG_IN_AO = {"BAKER_TEST_HANG_IN_STAGE": "ao"}  # fault injection: a job stops in its AO stage until killed


def batch(tmp_path, names, *, size=64, samples=16, bad=(), only_uv=()):
    """A config of bake jobs, each with its own low-poly (a flat grid; NaN for the names in ``bad``)
    projected from one bumpy high-poly, baking normal + AO (no maps for the names in ``only_uv``)."""
    positions, faces, uv = arrays(grid(8))
    write_obj(tmp_path / "high.obj", *arrays(grid(32, bumps)))
    lines = ["output: out", "jobs:"]
    for name in names:
        low = positions.copy()
        if name in bad:
            low[3, 0] = np.nan
        write_obj(tmp_path / f"{name}.obj", low, faces, uv)
        lines += [f"  - name: {name}", "    type: bake", f"    low: {name}.obj", "    high: high.obj",
                  f"    size: {size}", "    ray: {front: 0.1, back: 0.1}",
                  "    maps: {}" if name in only_uv else f"    maps: {{normal: {{}}, ao: {{samples: {samples}}}}}"]
    path = tmp_path / "bake.yaml"
    path.write_text("\n".join(lines) + "\n")
    return path


def digests(folder):
    """{relative path: sha256} of every output file (not the logs and report.json, which hold times)."""
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.rglob("*"))
            if p.is_file() and p.suffix != ".log" and p.name not in ("report.json", "report.html")}


def report(tmp_path, name):
    path = tmp_path / "out" / name / "report.json"
    return json.loads(path.read_text()) if path.is_file() else None


def wait_for(predicate, timeout_s=120):
    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline, "timed out waiting"
        time.sleep(0.05)


def worker_pid(log):
    """The pid of the worker running a job, from its log's first line ('baker X worker pid N, call started T')."""
    wait_for(lambda: log.is_file() and "worker pid" in log.read_text())
    return int(log.read_text().split("worker pid ")[1].split(",")[0])


def alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def test_batch_of_four_with_a_bad_input_then_incremental_reruns(tmp_path):
    path = batch(tmp_path, ["a", "b", "broken", "d"], bad={"broken"})
    result = baker("run", path, "--jobs", "2")
    assert result.returncode == 1, result.stderr
    assert "3 of 4 jobs succeeded" in result.stderr
    assert "failed broken: " in result.stderr and "broken.obj: 1 vertices have NaN/inf coordinates" in result.stderr
    for name in ("a", "b", "d"):
        assert report(tmp_path, name)["status"] == "ok"
        assert "stage project" in (tmp_path / "out" / name / "bake.log").read_text()  # per-job log
    assert report(tmp_path, "broken")["status"] == "failed"
    assert not [p for p in (tmp_path / "out").rglob("*") if ".tmp-" in p.name or p.name == ".crash-trace.txt"]
    first = digests(tmp_path / "out")
    written = {name: (tmp_path / "out" / name / "report.json").stat().st_mtime_ns for name in ("a", "b", "d")}

    # a rerun skips every complete job (the failed one runs again, and fails again)
    result = baker("run", path)
    assert result.returncode == 1
    assert "3 of 4 jobs succeeded (3 up-to-date)" in result.stderr
    assert all(f"up-to-date {name}" in result.stderr for name in ("a", "b", "d"))
    assert {n: (tmp_path / "out" / n / "report.json").stat().st_mtime_ns for n in written} == written
    assert digests(tmp_path / "out") == first

    # a changed input re-bakes its job only; a file touched but not changed (same sha256) does not
    with open(tmp_path / "b.obj", "a") as f:
        f.write("# edited\n")
    os.utime(tmp_path / "d.obj")
    result = baker("run", path)
    assert "3 of 4 jobs succeeded (2 up-to-date)" in result.stderr
    assert "up-to-date a" in result.stderr and "up-to-date d" in result.stderr and "up-to-date b" not in result.stderr
    assert (tmp_path / "out" / "b" / "report.json").stat().st_mtime_ns > written["b"]
    assert {n: (tmp_path / "out" / n / "report.json").stat().st_mtime_ns for n in "ad"} == \
        {n: written[n] for n in "ad"}
    assert digests(tmp_path / "out") == first  # the comment changes no output

    # so does a changed config field, a deleted output, and --force re-bakes all
    (tmp_path / "out" / "a" / "ao.png").unlink()
    result = baker("run", path, "--only", "a", "d")
    assert "2 of 2 jobs succeeded (1 up-to-date)" in result.stderr and "up-to-date d" in result.stderr
    result = baker("run", path, "--force", "--only", "a", "d")
    assert "2 of 2 jobs succeeded in" in result.stderr and "up-to-date" not in result.stderr
    assert digests(tmp_path / "out") == first


def test_jobs_2_and_jobs_1_give_byte_identical_outputs(tmp_path):
    path = batch(tmp_path, ["a", "b", "c"], size=96)
    assert baker("run", path, "--jobs", "1", "--out", tmp_path / "one").returncode == 0
    result = baker("run", path, "--jobs", "2", "--out", tmp_path / "two")
    assert result.returncode == 0, result.stderr
    one, two = digests(tmp_path / "one"), digests(tmp_path / "two")
    assert len(one) >= 3 * 3 and one == two  # normal.png, ao.png, mesh.glb (and thumbnails) per job
    assert baker("run", path, "--jobs", "2", "--threads", "1", "--out", tmp_path / "three").returncode == 0
    assert digests(tmp_path / "three") == one
    # each map's thumbnail (made from memory, beside the map's own encoding with two threads) is written
    # after the map and before report.json, so report.html takes it as it is instead of reading the map back
    for out in (tmp_path / "one", tmp_path / "three"):  # two threads a job, one
        for job in ("a", "b", "c"):
            folder = out / job
            outputs = json.loads((folder / "report.json").read_text())["outputs"]
            for map_file in (outputs["normal"], outputs["ao"]):
                written = [(folder / name).stat().st_mtime_ns for name in (map_file, thumbnail_name(map_file), "report.json")]
                assert written == sorted(written), (out, job, map_file)


def test_a_killed_worker_fails_its_job_and_is_replaced(tmp_path):
    path = batch(tmp_path, ["a", "b", "c"], size=256, samples=64)
    run = start_baker("run", path, "--jobs", "1")
    pid = worker_pid(tmp_path / "out" / "a" / "bake.log")
    os.kill(pid, signal.SIGKILL)
    _, stderr = run.communicate(timeout=600)
    assert run.returncode == 1, stderr
    assert "2 of 3 jobs succeeded" in stderr and "failed a: baker crashed with SIGKILL" in stderr
    assert report(tmp_path, "a")["status"] == "failed" and "killed" in report(tmp_path, "a")["error"]
    assert report(tmp_path, "b")["status"] == "ok" and report(tmp_path, "c")["status"] == "ok"
    assert f"worker pid {pid}," not in (tmp_path / "out" / "b" / "bake.log").read_text()  # a new worker


def test_a_job_over_its_time_out_fails_with_where_it_was(tmp_path):
    """'slow' hangs in its AO stage (fault injection); 'fast' has no AO stage and runs after it on a new
    worker."""
    path = batch(tmp_path, ["slow", "fast"], only_uv={"fast"})
    result = baker("run", path, "--jobs", "1", "--timeout", "20", env={"BAKER_TEST_HANG_IN_STAGE": "ao"})
    assert result.returncode == 1, result.stderr
    assert "failed slow: baker timed out after 20 s during stage 'ao'" in result.stderr
    failed = report(tmp_path, "slow")
    assert 'in stage' in failed["crash_trace"] and "pipeline.py" in failed["crash_trace"]  # where it hung (SIGABRT)
    assert report(tmp_path, "fast")["status"] == "ok"


def test_a_killed_run_leaves_no_job_looking_complete(tmp_path):
    path = batch(tmp_path, ["a", "b"])
    assert baker("run", path).returncode == 0
    with open(tmp_path / "a.obj", "a") as f:  # a changes, so the next run re-bakes it
        f.write("# edited\n")
    log = tmp_path / "out" / "a" / "bake.log"
    log.unlink()
    run = start_baker("run", path, "--jobs", "1", env=HANG_IN_AO)
    pid = worker_pid(log)
    wait_for(lambda: "stage ao" in log.read_text())
    run.kill()  # SIGKILL: no clean-up in the parent; the worker exits by itself (its lifeline pipe closes)
    run.wait()
    wait_for(lambda: not alive(pid), timeout_s=30)
    assert report(tmp_path, "a") is None  # the old report went before the bake started writing
    result = baker("run", path)
    assert result.returncode == 0 and "up-to-date b" in result.stderr and "up-to-date a" not in result.stderr
    assert report(tmp_path, "a")["status"] == "ok"
    assert not [p for p in (tmp_path / "out").rglob("*") if ".tmp-" in p.name]


def parent_pid(pid):
    with open(f"/proc/{pid}/stat") as file:
        return int(file.read().rsplit(")", 1)[1].split()[1])


def test_the_baker_command_forks_its_server_bare_and_in_a_session_of_its_own(tmp_path):
    """`baker run` forks the workers' fork server from itself before its own imports: the server is
    the command's child, in a session of its own (a Ctrl-C at the terminal reaches only the
    command), reads /dev/null and holds no file but the standard streams, its socket and its
    SIGCHLD wake-up pipe (not a pipe the command inherited); the job runs in the server's child;
    killing the command ends both."""
    path = batch(tmp_path, ["a"])
    inherited, keep = os.pipe()
    run = start_baker("run", path, "--jobs", "1", env=HANG_IN_AO, pass_fds=(inherited,))
    try:
        worker = worker_pid(tmp_path / "out" / "a" / "bake.log")
        server = parent_pid(worker)
        assert parent_pid(server) == run.pid
        assert os.getsid(server) == server != os.getsid(run.pid)
        files = {int(fd): os.readlink(f"/proc/{server}/fd/{fd}") for fd in os.listdir(f"/proc/{server}/fd")}
        assert files[0] == os.devnull
        assert os.readlink(f"/proc/{run.pid}/fd/{inherited}") == os.readlink(f"/proc/self/fd/{inherited}")
        others = sorted(target.split(":")[0] for fd, target in files.items() if fd > 2)
        assert others == ["pipe", "pipe", "socket"], files
    finally:
        os.close(inherited)
        os.close(keep)
        run.kill()  # also when an assert failed: the job hangs until its command is gone
        run.communicate()
    wait_for(lambda: not alive(server) and not alive(worker), timeout_s=30)


@pytest.mark.parametrize("stop", [signal.SIGINT, signal.SIGTERM], ids=["ctrl-c", "sigterm"])
def test_ctrl_c_stops_cleanly_and_says_what_was_not_run(tmp_path, stop):
    path = batch(tmp_path, ["a", "b", "c"])
    run = start_baker("run", path, "--jobs", "1", env=HANG_IN_AO)
    log = tmp_path / "out" / "a" / "bake.log"
    pid = worker_pid(log)
    wait_for(lambda: "stage ao" in log.read_text())
    run.send_signal(stop)
    _, stderr = run.communicate(timeout=60)
    assert run.returncode == 130, stderr
    assert "stopped (Ctrl-C or SIGTERM)" in stderr and "cancelled a: stopped while running" in stderr
    assert "not run b" in stderr and "not run c" in stderr
    assert not alive(pid)
    assert report(tmp_path, "a") is None and not (tmp_path / "out" / "b").exists()
    assert not [p for p in (tmp_path / "out").rglob("*") if ".tmp-" in p.name or p.name == ".crash-trace.txt"]


def test_shards_split_the_jobs_by_index(tmp_path):
    names = ["j0", "j1", "j2", "j3", "j4"]
    path = batch(tmp_path, names, size=32, samples=4)
    result = baker("run", path, "--shard", "1/2", "--quiet")
    assert result.returncode == 0, result.stderr
    assert sorted(p.name for p in (tmp_path / "out").iterdir() if p.is_dir()) == ["j1", "j3"]
    assert (tmp_path / "out" / "report-shard-1-of-2.html").is_file()
    result = baker("run", path, "--shard", "0/2", "--quiet")
    assert "3 of 3 jobs succeeded" in result.stderr
    assert sorted(p.name for p in (tmp_path / "out").iterdir() if p.is_dir()) == names
    for bad in ("2/2", "x", "1/0"):
        result = baker("run", path, "--shard", bad)
        assert result.returncode == 2 and "--shard" in result.stderr


def test_verify_writes_the_report_naming_a_truncated_map(tmp_path):
    path = batch(tmp_path, ["a"], size=64, samples=4)
    assert baker("run", path).returncode == 0
    normal = tmp_path / "out" / "a" / "normal.png"
    normal.write_bytes(normal.read_bytes()[:400])
    result = baker("verify", path)
    assert result.returncode == 1, result.stderr
    assert "Traceback" not in result.stderr
    assert "normal.png" in result.stderr  # the failed check names it
    page = (tmp_path / "out" / "report.html").read_text()
    assert "unreadable: normal.png" in page and "0 of 1 jobs passed" in page


# ---------------------------------------------------------------------------------- --executor dask

@pytest.fixture(scope="module")
def cluster():
    # a Dask worker that dies fails its task at once (the default reschedules it up to 3 times)
    with dask.config.set({"distributed.scheduler.allowed-failures": 0}), \
            LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                         dashboard_address=None) as local:
        yield local


def test_dask_outputs_match_a_local_run_and_a_failing_job_does_not_stop_the_others(tmp_path, cluster):
    path = batch(tmp_path, ["a", "b", "broken", "d"], bad={"broken"}, size=96)
    result = baker("run", path, "--executor", "dask", "--scheduler", cluster.scheduler_address)
    assert result.returncode == 1, result.stderr
    assert "3 of 4 jobs succeeded" in result.stderr and "failed broken: " in result.stderr
    assert report(tmp_path, "broken")["status"] == "failed"
    assert (tmp_path / "out" / "report.html").is_file() and (tmp_path / "out" / "a" / "bake.log").is_file()
    assert baker("run", path, "--jobs", "2", "--out", tmp_path / "local").returncode == 1
    remote = digests(tmp_path / "out")
    assert len(remote) >= 9 and remote == digests(tmp_path / "local")
    # incremental over Dask too: nothing changed, nothing sent
    result = baker("run", path, "--executor", "dask", "--scheduler", cluster.scheduler_address)
    assert "3 of 4 jobs succeeded (3 up-to-date)" in result.stderr


def test_a_killed_baker_worker_on_dask_fails_its_job(tmp_path, cluster):
    path = batch(tmp_path, ["a", "b"], size=256, samples=64)
    run = start_baker("run", path, "--executor", "dask", "--scheduler", cluster.scheduler_address)
    os.kill(worker_pid(tmp_path / "out" / "a" / "bake.log"), signal.SIGKILL)
    _, stderr = run.communicate(timeout=600)
    assert run.returncode == 1, stderr
    assert "failed a: baker crashed with SIGKILL" in stderr and "1 of 2 jobs succeeded" in stderr
    assert report(tmp_path, "b")["status"] == "ok"


def test_a_killed_dask_worker_fails_its_job(tmp_path, cluster):
    path = batch(tmp_path, ["a", "b"], size=256, samples=64)
    run = start_baker("run", path, "--executor", "dask", "--scheduler", cluster.scheduler_address)
    log = tmp_path / "out" / "a" / "bake.log"
    baker_pid = worker_pid(log)
    wait_for(lambda: "stage load" in log.read_text())
    dask_worker = int((Path("/proc") / str(baker_pid) / "stat").read_text().rsplit(")", 1)[1].split()[1])  # its parent
    os.kill(dask_worker, signal.SIGKILL)
    _, stderr = run.communicate(timeout=600)
    assert run.returncode == 1, stderr
    assert "failed a: the Dask worker running it failed: KilledWorker" in stderr, stderr
    assert report(tmp_path, "a")["status"] == "failed" and report(tmp_path, "b")["status"] == "ok"
    with Client(cluster) as client:
        wait_for(lambda: len(client.scheduler_info()["workers"]) == 2)  # the nanny restarts it


def test_an_input_the_worker_cannot_see_is_a_clear_failure(tmp_path, cluster):
    path = batch(tmp_path, ["a"], size=32, samples=4)
    config, base_dir = load_config(path)
    (tmp_path / "a.obj").unlink()  # gone after the client checked it: as if the worker had other storage
    with Client(cluster) as client:
        result, _ = client.submit(run_on_dask_worker, "bake", config.jobs[0], base_dir, tmp_path / "out" / "a",
                                  "unused", 0).result()
    assert result["status"] == "failed"
    assert f"{tmp_path / 'a.obj'}: input 'low' not found on Dask worker tcp://127.0.0.1:" in result["error"]
    assert "shared storage" in result["error"]
    assert json.loads((tmp_path / "out" / "a" / "report.json").read_text())["error"] == result["error"]


def test_ctrl_c_on_dask_cancels_the_running_jobs_and_leaves_nothing_half_written(tmp_path):
    """Ctrl-C in `baker run --executor dask`: each running task stops its baker worker and sweeps its
    temporary files, the tasks not started do not start, the summary lists them; exit 130."""
    path = batch(tmp_path, ["a", "b", "c"])
    with dask.config.set({"distributed.scheduler.allowed-failures": 0}), \
            LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None,
                         env=HANG_IN_AO) as hanging:
        run = start_baker("run", path, "--executor", "dask", "--scheduler", hanging.scheduler_address)
        log = tmp_path / "out" / "a" / "bake.log"
        if not log.parent.exists():  # the scheduler may start any of the three first
            wait_for(lambda: any((tmp_path / "out" / n / "bake.log").is_file() for n in "abc"))
            log = next(tmp_path / "out" / n / "bake.log" for n in "abc" if (tmp_path / "out" / n / "bake.log").is_file())
        pid = worker_pid(log)
        wait_for(lambda: "stage ao" in log.read_text())
        run.send_signal(signal.SIGINT)
        _, stderr = run.communicate(timeout=120)
        assert run.returncode == 130, stderr
        assert "stopped (Ctrl-C or SIGTERM)" in stderr
        running = log.parent.name  # one Dask worker with one thread: one job ran, two waited
        assert f"cancelled {running}: stopped while running" in stderr, stderr
        assert sum(f"not run {n}" in stderr for n in "abc" if n != running) == 2, stderr
        wait_for(lambda: not alive(pid), timeout_s=30)
        assert report(tmp_path, running) is None
        assert not any(report(tmp_path, n) for n in "abc")
        assert not [p for p in (tmp_path / "out").rglob("*") if ".tmp-" in p.name or p.name == ".crash-trace.txt"]
