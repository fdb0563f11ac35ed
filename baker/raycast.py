"""Ray casting against a triangle mesh: Embree (embreex) for bakes, brute-force numpy for tests.

Both casters share one signature:

    caster = EmbreeCaster(vertices, faces)            # or ReferenceCaster(vertices, faces)
    hit, t, face, bary = caster.intersect(origins, directions, tnear, tfar)
    occluded = caster.occluded(origins, directions, tnear, tfar)

Semantics (both casters):
- A ray is origin + t * direction; directions need not be unit length and t is in units of the
  direction's length (it is a distance for unit directions). A hit needs tnear <= t <= tfar.
- The closest hit is returned; ``bary`` = (b1, b2) are the weights of the hit face's vertices 1 and 2
  (vertex 0 gets 1 - b1 - b2), as `baker.texels.interpolate` expects. Back faces are hit too.
- Arrays keep their length: rays that miss have hit False, t = inf, face = -1, bary = 0.

Embree specifics (embreex 4.4, read from its Cython source and checked here):
- ``EmbreeScene.run`` takes float32 C-contiguous (R, 3) arrays only, always uses tnear = 0 and takes
  tfar from ``dists``, which it overwrites in place with the hit distance. tnear is therefore applied
  by moving the origin to origin + tnear * direction (in float64) and casting up to tfar - tnear.
- ``run`` releases the GIL while tracing and one call is single-threaded, so rays go in chunks of
  ``chunk`` rays to ``baker.parallel.map_chunks`` (one thread per core). Every ray is traced
  independently, so results are bit-identical whatever the chunk size or thread count.
- ``query='OCCLUDED'`` returns geomID 0 for an occluded ray and -1 otherwise.
- Embree's triangle test is watertight on shared edges (unlike trimesh's Embree wrapper, which
  re-casts from offset points and loses edge hits); tests/test_raycast.py checks rays through shared
  edges and vertices of a grid. Callers still count misses and report them.
"""

import os
import threading
import time

import numpy as np

from baker.parallel import map_chunks

DEFAULT_CHUNK = 100_000  # rays per Embree call


def _ray_arrays(origins, directions, tnear, tfar):
    """Validate and broadcast ray inputs: (R, 3) float origins, directions (float32 inputs are kept
    as they are, anything else becomes float64); (R,) float64 tnear, tfar."""
    origins, directions = (np.asarray(a) for a in (origins, directions))
    origins, directions = (a if a.dtype in (np.float32, np.float64) else a.astype(np.float64)
                           for a in (origins, directions))
    origins, directions = origins.reshape(-1, 3), directions.reshape(-1, 3)
    if directions.shape != origins.shape:
        raise ValueError(f"origins {origins.shape} and directions {directions.shape} differ in shape")
    n = len(origins)
    tnear = np.broadcast_to(np.asarray(tnear, dtype=np.float64), (n,))
    tfar = np.broadcast_to(np.asarray(tfar, dtype=np.float64), (n,))
    return origins, directions, tnear, tfar


def _empty_hits(n):
    """Miss-filled outputs for n rays: hit (n,) bool, t (n,) inf, face (n,) -1, bary (n, 2) zeros."""
    return (np.zeros(n, dtype=bool), np.full(n, np.inf), np.full(n, -1, dtype=np.int64),
            np.zeros((n, 2)))


class EmbreeCaster:
    """Embree BVH over one triangle mesh, built once, traced in chunks on a thread pool.

    vertices : (V, 3) float, faces : (F, 3) int.
    threads  : threads per call (default: one per core, os.cpu_count()).
    chunk    : rays per Embree call (results do not depend on it).
    After each call, ``embree_seconds`` (summed over workers: wall time inside Embree calls) and
    ``rays_cast`` accumulate, and ``intersect_raw`` also adds the CPU time of its calls to
    ``embree_cpu_seconds`` (thread CPU time: what the calls cost on a machine shared with other
    jobs); reset them with ``reset_counters()``. ``build_seconds`` is the wall time of the BVH
    build (geometry upload and commit, in the constructor).
    """

    def __init__(self, vertices, faces, *, threads=None, chunk=DEFAULT_CHUNK):
        from embreex import mesh_construction, rtcore_scene

        self.vertices = np.ascontiguousarray(vertices, dtype=np.float64).reshape(-1, 3)
        self.faces = np.ascontiguousarray(faces, dtype=np.int64).reshape(-1, 3)
        self.threads = max(1, int(threads or os.cpu_count() or 1))
        self.chunk = max(1, int(chunk))
        began = time.perf_counter()
        self._scene = rtcore_scene.EmbreeScene()
        # float32 only here, at the Embree boundary
        self._mesh = mesh_construction.TriangleMesh(
            scene=self._scene,
            vertices=np.ascontiguousarray(self.vertices, dtype=np.float32),
            indices=np.ascontiguousarray(self.faces, dtype=np.int32))
        # commit the BVH now (the first run() builds it), so timings of later calls are pure tracing
        self._scene.run(np.zeros((1, 3), np.float32), np.array([[0, 0, 1]], np.float32),
                        dists=np.zeros(1, np.float32))
        self.build_seconds = time.perf_counter() - began
        self._lock = threading.Lock()
        self.reset_counters()

    def reset_counters(self):
        """Zero ``embree_seconds``, ``embree_cpu_seconds`` and ``rays_cast``."""
        self.embree_seconds = 0.0
        self.embree_cpu_seconds = 0.0
        self.rays_cast = 0

    def intersect(self, origins, directions, tnear=0.0, tfar=np.inf, *, threads=None):
        """Closest hits. origins, directions : (R, 3); tnear, tfar : scalar or (R,).

        threads : threads for this call (default: the caster's; 1 traces in the calling thread).
        Returns hit (R,) bool, t (R,) float64, face (R,) int64, bary (R, 2) float64 (see module doc).
        """
        origins, directions, tnear, tfar = _ray_arrays(origins, directions, tnear, tfar)
        out = _empty_hits(len(origins))
        self._map(self._intersect_chunk, (origins, directions, tnear, tfar), out, threads)
        return out

    def intersect_raw(self, origins, directions, tfar):
        """Closest hits in Embree's own types, traced in the calling thread (the bakes' per-tile
        path: no conversions, no pool).

        origins, directions : (R, 3) float32 C-contiguous (tnear is 0: move the origin instead).
        tfar : (R,) float32 C-contiguous, **overwritten** with the hit distance (left as it was
        where the ray missed), as embreex does.
        Returns face (R,) int32 (-1: miss), t (the tfar array), b1, b2 (R,) float32 (the hit face's
        vertex 1 and 2 weights; undefined where the ray missed).
        """
        n = len(origins)
        if not (origins.dtype == directions.dtype == tfar.dtype == np.float32):
            raise TypeError("intersect_raw takes float32 origins, directions and tfar")
        chunks = [slice(a, min(a + self.chunk, n)) for a in range(0, n, self.chunk)] or [slice(0, 0)]
        if len(chunks) > 1:
            face = np.empty(n, dtype=np.int32)
            b1 = np.empty(n, dtype=np.float32)
            b2 = np.empty(n, dtype=np.float32)
        seconds = cpu = 0.0
        for s in chunks:
            began, began_cpu = time.perf_counter(), time.thread_time()
            result = self._scene.run(origins[s], directions[s], dists=tfar[s], output=1)
            seconds += time.perf_counter() - began
            cpu += time.thread_time() - began_cpu
            if len(chunks) > 1:
                face[s], b1[s], b2[s] = result["primID"], result["u"], result["v"]
            else:  # one call: its own output arrays
                face, b1, b2 = result["primID"], result["u"], result["v"]
        with self._lock:
            self.embree_seconds += seconds
            self.embree_cpu_seconds += cpu
            self.rays_cast += n
        return face, tfar, b1, b2

    def occluded_raw(self, origins, directions, tfar):
        """Any-hit test in Embree's own types, in the calling thread (see intersect_raw): origins,
        directions (R, 3), tfar (R,) float32 C-contiguous. Returns (R,) bool."""
        if not (origins.dtype == directions.dtype == tfar.dtype == np.float32):
            raise TypeError("occluded_raw takes float32 origins, directions and tfar")
        began, began_cpu = time.perf_counter(), time.thread_time()
        result = self._scene.run(origins, directions, dists=tfar, query="OCCLUDED")
        seconds, cpu = time.perf_counter() - began, time.thread_time() - began_cpu
        with self._lock:
            self.embree_seconds += seconds
            self.embree_cpu_seconds += cpu
            self.rays_cast += len(origins)
        return np.asarray(result) != -1

    def occluded(self, origins, directions, tnear=0.0, tfar=np.inf, *, threads=None):
        """Any-hit test. Same inputs as intersect. Returns (R,) bool: something lies in [tnear, tfar]."""
        origins, directions, tnear, tfar = _ray_arrays(origins, directions, tnear, tfar)
        out = (np.zeros(len(origins), dtype=bool),)
        self._map(self._occluded_chunk, (origins, directions, tnear, tfar), out, threads)
        return out[0]

    def _map(self, work, rays, out, threads):
        """Run work(rays[chunk], out[chunk]) over chunks of ``chunk`` rays with ``map_chunks`` on
        ``threads`` threads (None: the caster's); each chunk writes its own slice of out."""
        n = len(rays[0])
        slices = [slice(a, min(a + self.chunk, n)) for a in range(0, n, self.chunk)]
        threads = self.threads if threads is None else max(1, int(threads))
        seconds = sum(map_chunks(lambda s: work([r[s] for r in rays], [o[s] for o in out]), slices,
                                 threads=threads))
        with self._lock:
            self.embree_seconds += seconds
            self.rays_cast += n

    def _embree_inputs(self, origins, directions, tnear, tfar):
        """float32 origins moved to tnear, directions, and the remaining extent (Embree: tnear = 0)."""
        if tnear.strides == (0,) and tfar.strides == (0,):  # scalar bounds: no per-ray work
            extent = np.full(len(origins), min(max(tfar[0] - tnear[0], 0.0), np.finfo(np.float32).max),
                             dtype=np.float32)
        else:
            extent = np.minimum(np.maximum(tfar - tnear, 0.0), np.finfo(np.float32).max).astype(np.float32)
        if tnear.any():
            origins = origins + tnear[:, None] * directions.astype(np.float64)
        return (np.ascontiguousarray(origins, dtype=np.float32),
                np.ascontiguousarray(directions, dtype=np.float32), extent)

    def _intersect_chunk(self, rays, out):
        origins, directions, tnear, tfar = rays
        hit, t, face, bary = out
        o32, d32, extent = self._embree_inputs(origins, directions, tnear, tfar)
        began = time.perf_counter()
        result = self._scene.run(o32, d32, dists=extent, output=1)
        seconds = time.perf_counter() - began
        prim = result["primID"]
        np.greater_equal(prim, 0, out=hit)
        if not (tfar.strides == (0,) and tnear.strides == (0,) and tfar[0] >= tnear[0]):
            hit &= tfar >= tnear
        miss = ~hit
        t[:] = result["tfar"]
        if tnear.any():
            t += tnear
        t[miss] = np.inf
        face[:] = prim
        face[miss] = -1
        bary[:, 0] = result["u"]
        bary[:, 1] = result["v"]
        bary[miss] = 0.0
        return seconds

    def _occluded_chunk(self, rays, out):
        origins, directions, tnear, tfar = rays
        o32, d32, extent = self._embree_inputs(origins, directions, tnear, tfar)
        began = time.perf_counter()
        result = self._scene.run(o32, d32, dists=extent, query="OCCLUDED")
        seconds = time.perf_counter() - began
        out[0][:] = (result != -1) & (tfar >= tnear)
        return seconds


class ReferenceCaster:
    """Brute-force Moller-Trumbore over every (ray, face) pair in float64. For tests only.

    vertices : (V, 3) float, faces : (F, 3) int. chunk : (ray, face) pairs evaluated at once.
    Same intersect / occluded signature and semantics as EmbreeCaster; ties in t go to the lowest
    face index; a hit needs b1 >= 0, b2 >= 0, b1 + b2 <= 1 (edges inclusive).
    """

    def __init__(self, vertices, faces, *, chunk=2_000_000, **_ignored_pool_options):
        self.vertices = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
        self.faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
        self.chunk = int(chunk)
        tri = self.vertices[self.faces]  # (F, 3, 3)
        self._v0 = tri[:, 0]
        self._e1 = tri[:, 1] - tri[:, 0]
        self._e2 = tri[:, 2] - tri[:, 0]

    def intersect(self, origins, directions, tnear=0.0, tfar=np.inf, **_ignored):
        """Closest hits, see EmbreeCaster.intersect."""
        origins, directions, tnear, tfar = _ray_arrays(origins, directions, tnear, tfar)
        origins, directions = origins.astype(np.float64), directions.astype(np.float64)
        hit, t, face, bary = _empty_hits(len(origins))
        step = max(1, self.chunk // max(1, len(self.faces)))
        for a in range(0, len(origins), step):
            s = slice(a, a + step)
            ts, b1, b2 = self._moller_trumbore(origins[s], directions[s])  # (r, F) each
            ok = np.isfinite(ts) & (ts >= tnear[s, None]) & (ts <= tfar[s, None])
            ts = np.where(ok, ts, np.inf)
            best = np.argmin(ts, axis=1)  # first (lowest) face among equal t
            rows = np.arange(len(best))
            hit[s] = ok[rows, best]
            t[s] = np.where(hit[s], ts[rows, best], np.inf)
            face[s] = np.where(hit[s], best, -1)
            bary[s, 0] = np.where(hit[s], b1[rows, best], 0.0)
            bary[s, 1] = np.where(hit[s], b2[rows, best], 0.0)
        return hit, t, face, bary

    def occluded(self, origins, directions, tnear=0.0, tfar=np.inf, **_ignored):
        """Any-hit test, see EmbreeCaster.occluded."""
        return self.intersect(origins, directions, tnear, tfar)[0]

    def _moller_trumbore(self, origins, directions):
        """t, b1, b2 of every (ray, face) pair: (r, F) float64, t = nan where the ray misses the face."""
        d = directions[:, None, :]
        p = np.cross(d, self._e2[None])  # (r, F, 3)
        det = np.einsum("rfk,fk->rf", p, self._e1)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / det
            s = origins[:, None, :] - self._v0[None]
            b1 = np.einsum("rfk,rfk->rf", s, p) * inv
            q = np.cross(s, self._e1[None])
            b2 = np.einsum("rk,rfk->rf", directions, q) * inv
            t = np.einsum("rfk,fk->rf", q, self._e2) * inv
        inside = (det != 0) & (b1 >= 0) & (b2 >= 0) & (b1 + b2 <= 1)
        return np.where(inside, t, np.nan), b1, b2
