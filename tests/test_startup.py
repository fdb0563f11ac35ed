"""Start-up: what a worker and the xatlas child import, and the compiled loops that replaced the
scipy and numpy ones on the way, checked against those (scipy's connected components; the numpy
k-means steps the unwrap used before, kept here as the reference)."""

import ctypes
import gc
import hashlib
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from fixtures import DATA, SAMPLES
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components as scipy_components

from baker import mesh_kernels
from baker.batch import WARM_UP
from baker.config import Config
from baker.io.mesh import load_mesh
from baker.isolate import ChildFailed, ForkServer, Worker
from baker.mesh import connected_components, interior_edges, weld_index
from baker.pipeline import run_job, run_task

SPOT_LOW, SPOT_HIGH = SAMPLES / "spot" / "spot_triangulated.obj", SAMPLES / "spot" / "spot_highres_remesh.obj"


def test_connected_components_match_scipy():
    """Labels identical to scipy.sparse.csgraph.connected_components (components numbered by their
    smallest node) on random graphs (self-loops, repeated edges, isolated nodes) and on a mesh's
    face adjacency."""
    rng = np.random.default_rng(5)
    graphs = [(1, [], []), (6, [], []), (4, [2, 2, 3], [2, 0, 3])]
    for count, edges in ((1000, 700), (20_000, 15_000), (20_000, 40_000)):
        graphs.append((count, rng.integers(0, count, edges), rng.integers(0, count, edges)))
    mesh = load_mesh(SPOT_HIGH)
    corners_a, corners_b = interior_edges(weld_index(mesh.positions)[mesh.faces])
    graphs.append((len(mesh.faces), corners_a[::3, 0] // 3, corners_b[::3, 0] // 3))  # a third of the edges: many parts
    for count, a, b in graphs:
        a, b = np.asarray(a, np.int64), np.asarray(b, np.int64)
        expected = scipy_components(coo_matrix((np.ones(len(a)), (a, b)), shape=(count, count)), directed=False)
        n, labels = connected_components(count, a, b)
        assert n == expected[0]
        np.testing.assert_array_equal(labels, expected[1])
    assert connected_components(0, [], [])[0] == 0


def _nearest_centre_numpy(points, centres):
    """The unwrap's nearest centre before it was compiled (the reference)."""
    distance = (points[:, 0, None] - centres[None, :, 0]) ** 2
    distance += (points[:, 1, None] - centres[None, :, 1]) ** 2
    distance += (points[:, 2, None] - centres[None, :, 2]) ** 2
    return np.argmin(distance, axis=1)


def _farthest_points_numpy(points, first, count):
    """The unwrap's farthest-point seeding before it was compiled (the reference)."""
    seeds = [first]
    nearest = ((points - points[first]) ** 2).sum(1)
    for _ in range(count - 1):
        seeds.append(int(np.argmax(nearest)))
        nearest = np.minimum(nearest, ((points - points[seeds[-1]]) ** 2).sum(1))
    return np.array(seeds)


@pytest.mark.parametrize("name", ["bunny/stanford-bunny_full.obj", "spot/spot_highres_remesh.obj"])
def test_clustering_kernels_equal_the_numpy_steps(name):
    """The compiled k-means steps of baker.unwrap.cluster_faces give the numpy steps' exact labels
    and seeds on real face centroids (the same sums in the same order, the first of equal
    distances), so the clusters, and so the atlases, are unchanged; ties included."""
    mesh = load_mesh(SAMPLES / name)
    centroids = mesh.positions[mesh.faces].mean(axis=1)
    for count in (2, 18, 64):
        seeds = mesh_kernels.farthest_points(centroids, 7, count)
        np.testing.assert_array_equal(seeds, _farthest_points_numpy(centroids, 7, count))
        centres = centroids[seeds] + 1e-4 * np.sin(np.arange(3 * count)).reshape(count, 3)
        np.testing.assert_array_equal(mesh_kernels.nearest_centre(centroids, centres),
                                      _nearest_centre_numpy(centroids, centres))
    tied = np.repeat(np.arange(6.0)[:, None], 3, axis=1)[[0, 1, 2, 3, 4, 5, 0, 1, 2]]
    np.testing.assert_array_equal(mesh_kernels.nearest_centre(tied, tied[[1, 0, 1, 2]]),
                                  _nearest_centre_numpy(tied, tied[[1, 0, 1, 2]]))
    np.testing.assert_array_equal(mesh_kernels.farthest_points(tied, 0, 4), _farthest_points_numpy(tied, 0, 4))


def _modules(worker, names):
    """Which of ``names`` the worker process has imported."""
    return worker.call(eval, f"[m for m in {list(names)!r} if m in __import__('sys').modules]")


def test_a_worker_bakes_without_scipy_and_as_in_process(tmp_path):
    """A worker (warmed as `baker run` warms it) runs a bake job that reaches every graph step a
    job has (auto-sharp low-poly normals, the hard-edge patches, an xatlas unwrap in 2 clusters,
    the chart count, sharp high-poly normals) without importing scipy or cffi, and its outputs are
    byte-identical to the same job run in this process, where scipy is imported."""
    job = Config.model_validate({"jobs": [{
        "name": "spot", "type": "bake", "low": str(SPOT_LOW), "high": str(SPOT_HIGH), "size": 64,
        "low_normals": "auto_sharp", "uv": {"method": "xatlas", "clusters": 2},
        "ray": {"front": "4%", "back": "4%"},
        "maps": {"normal": {"sharp_angle": 30}, "ao": {"samples": 4}, "height": {}}}]}).jobs[0]
    worker = Worker(warm=WARM_UP)
    try:
        assert _modules(worker, ["trimesh", "numba", "baker.projection"]) == ["trimesh", "numba", "baker.projection"]
        report = worker.call(run_task, "bake", job, Path("/"), tmp_path / "worker", on_event=lambda *event: None)
        assert report["status"] == "ok", report.get("error")
        assert report["counts"]["xatlas_clusters"] == 2
        assert _modules(worker, ["scipy", "cffi"]) == []
    finally:
        worker.close()
    assert "scipy" in sys.modules
    run_job(job, base_dir=Path("/"), out_dir=tmp_path / "here")

    def digests(folder):
        return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir())
                if p.is_file() and p.suffix in (".png", ".exr", ".glb")}

    assert len(digests(tmp_path / "here")) >= 4
    assert digests(tmp_path / "worker") == digests(tmp_path / "here")


def test_pool_workers_are_forked_warm_from_one_server_and_crashes_keep_their_status(tmp_path):
    """`baker run`'s workers come from one ForkServer: each is its child (not this process's), has
    the warm-up's modules before its first call (frozen out of its garbage collections) and its own
    environment; the server holds no
    thread (the one it forks from is its only one: no pool, no Embree device). A forked worker's
    segfault, exit and time-out are reported as a fresh worker's are (signal, code, native trace).
    Once the server is closed a worker starts afresh, as a child of this process."""
    server = ForkServer(warm=WARM_UP)
    workers = [Worker(server=server, env={"BAKER_THREADS": str(k + 1)}) for k in range(2)]
    try:
        for k, worker in enumerate(workers):
            assert worker.call(os.getppid) == server.process.pid
            assert _modules(worker, ["trimesh", "numba", "baker.projection"]) == ["trimesh", "numba", "baker.projection"]
            assert worker.call(eval, "__import__('os').environ['BAKER_THREADS']") == str(k + 1)
            # the warm-up ran with the collector off; its objects are frozen, the worker collects the rest
            assert worker.call(gc.isenabled) and worker.call(gc.get_freeze_count) > 50_000
        assert len(os.listdir(f"/proc/{server.process.pid}/task")) == 1
        trace = tmp_path / "trace.txt"
        with pytest.raises(ChildFailed, match="crashed with SIGSEGV") as crash:
            workers[0].call(ctypes.string_at, 0, trace_path=trace)
        assert "Segmentation fault" in crash.value.trace
        with pytest.raises(ChildFailed, match="exited with code 3"):
            workers[1].call(os._exit, 3)
        worker = Worker(server=server)  # a replacement, forked as the first were
        assert worker.call(os.getppid) == server.process.pid
        with pytest.raises(ChildFailed, match="timed out after 0.5 s") as hang:
            worker.call(eval, "__import__('time').sleep(60)", timeout_s=0.5, trace_path=trace)
        assert "Aborted" in hang.value.trace
    finally:
        for worker in workers:
            worker.kill()
        server.close()
    assert server.process.returncode == 0
    fresh = Worker(server=server, warm=WARM_UP)
    try:
        assert fresh.call(os.getppid) == os.getpid()
    finally:
        fresh.close()


def test_a_worker_loads_every_format_as_this_process_does(tmp_path):
    """trimesh imported with scipy hidden (the worker's) reads OBJ, PLY, STL, OFF and glTF binary into
    the same arrays as trimesh with scipy."""
    import trimesh

    spot = trimesh.load(SPOT_LOW, process=False)
    for ext in ("ply", "stl", "off"):
        spot.export(tmp_path / f"spot.{ext}")
    paths = [SPOT_LOW, SAMPLES / "featuretype" / "featuretype.STL", DATA / "NormalTangentMirrorTest.glb",
             SAMPLES / "multipart" / "multipart_low.obj", *(tmp_path / f"spot.{ext}" for ext in ("ply", "stl", "off"))]
    worker = Worker(warm=WARM_UP)
    try:
        loaded = [worker.call(load_mesh, path) for path in paths]
        assert _modules(worker, ["scipy"]) == []
    finally:
        worker.close()
    for path, theirs in zip(paths, loaded):
        ours = load_mesh(path)
        for name in ("positions", "faces", "normals", "uv", "tangents", "part"):
            a, b = getattr(ours, name), getattr(theirs, name)
            assert (a is None) == (b is None), (path, name)
            if a is not None:
                np.testing.assert_array_equal(a, b, err_msg=f"{path}: {name}")
        assert ours.part_names == theirs.part_names


def test_the_xatlas_child_imports_only_numpy_and_xatlas():
    """The xatlas child unpickles baker.xatlas_child.generate by its module: importing that module
    must not bring in baker.unwrap's pydantic, numba or trimesh (each child pays for them)."""
    code = ("import sys, baker.xatlas_child; "
            "print(','.join(m for m in ('pydantic', 'numba', 'trimesh', 'scipy', 'baker.unwrap') if m in sys.modules))")
    loaded = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert loaded == ""


def test_no_kernel_depends_on_numba_probing_blas():
    """A worker sets numba up with scipy hidden, so numba's BLAS probe says "none": ``np.inner`` in a
    kernel compiled there would take numba's loop instead of BLAS (other sums), and ``np.dot``,
    ``np.vdot``, ``np.linalg`` or ``@`` would import scipy again. No baker kernel uses them."""
    import importlib
    import inspect
    import pkgutil
    import re

    import baker
    from numba.core.registry import CPUDispatcher

    kernels, uses = 0, []
    for info in pkgutil.walk_packages(baker.__path__, "baker."):
        module = importlib.import_module(info.name)
        for name, value in vars(module).items():
            if isinstance(value, CPUDispatcher) and value.py_func.__module__ == module.__name__:
                kernels += 1
                body = inspect.getsource(value.py_func).split('"""')[-1]  # the code after the docstring
                if re.search(r"np\.(inner|dot|vdot|linalg)\b|\w\s*@\s*\w", body):
                    uses.append(f"{info.name}.{name}")
    assert kernels >= 40  # the walk found the kernels (54 when this was written)
    assert uses == []
