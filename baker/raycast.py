"""Ray casting against a triangle mesh: Embree for bakes, brute-force numpy for tests.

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

Embree: the library is the ``libembree4`` that the embreex wheel ships, called directly through
ctypes (``_Embree``) rather than through embreex's classes, for two reasons measured on a
4.4M-face high-poly: embreex copies the vertices and indices into Embree one element at a time
at Python level (6-10 s; Embree's own build of the same mesh is a fraction of that), whereas here
the numpy buffers are shared with Embree (``rtcSetSharedGeometryBuffer``: no copy; the caster
keeps them alive); and the per-ray loop is a numba kernel that calls ``rtcIntersect1`` /
``rtcOccluded1`` itself (the ctypes functions are passed to it as arguments, so the kernel is
cached), which other compiled kernels can do too (``intersect1``, ``occluded1``).
- The scene is built ``RTC_SCENE_FLAG_ROBUST`` (as embreex builds it): Embree's triangle test is
  then watertight on shared edges (tests/test_raycast.py casts rays through the shared edges and
  vertices of a grid). Callers still count misses and report them.
- Rays are float32 (Embree's type); tnear and tfar are Embree's own ray bounds.
- One kernel call is single-threaded and releases the GIL, so rays go in chunks of ``chunk`` rays
  to ``baker.parallel.map_chunks`` (one thread per core). Every ray is traced independently, so
  results are bit-identical whatever the chunk size or thread count.
"""

import ctypes
import threading
import time
from pathlib import Path

import numba
import numpy as np

from baker.parallel import default_threads, map_chunks

DEFAULT_CHUNK = 100_000  # rays per kernel call
F32 = np.float32
_INVALID = 0xFFFFFFFF  # RTC_INVALID_GEOMETRY_ID
# RTCRayHit as Embree 4 lays it out, in 4-byte words: ray org 0-2, tnear 3, dir 4-6, time 7,
# tfar 8, mask 9, id 10, flags 11; hit Ng 12-14, u 15, v 16, primID 17, geomID 18, instID 19
# (and instPrimID 20 when built with instance arrays); 96 bytes, 16-byte aligned. RTCRay is its
# first 48 bytes.
_WORDS = 24


class _Embree:
    """The few Embree 4 C functions baker uses, from the library the embreex wheel ships; one
    device per process, made on first use."""

    _instance = None
    _lock = threading.Lock()

    def __init__(self):
        import embreex  # the package that provides Embree

        folder = Path(embreex.__file__).resolve().parent
        candidates = sorted((folder.parent / "embreex.libs").glob("libembree4*")) + sorted(folder.glob("libembree4*"))
        if not candidates:
            raise ImportError(f"no libembree4 shared library beside embreex ({folder})")
        lib = ctypes.CDLL(str(candidates[0]))
        pointer, uint, i32 = ctypes.c_size_t, ctypes.c_uint, ctypes.c_int  # pointers as integers

        def function(name, result, *arguments):
            f = getattr(lib, name)
            f.restype, f.argtypes = result, list(arguments)
            return f

        self.new_device = function("rtcNewDevice", pointer, ctypes.c_char_p)
        self.device_error = function("rtcGetDeviceError", i32, pointer)
        self.new_scene = function("rtcNewScene", pointer, pointer)
        self.scene_flags = function("rtcSetSceneFlags", None, pointer, i32)
        self.new_geometry = function("rtcNewGeometry", pointer, pointer, i32)
        self.shared_buffer = function("rtcSetSharedGeometryBuffer", None, pointer, i32, uint, i32, pointer,
                                      pointer, pointer, pointer)
        self.commit_geometry = function("rtcCommitGeometry", None, pointer)
        self.attach = function("rtcAttachGeometry", uint, pointer, pointer)
        self.release_geometry = function("rtcReleaseGeometry", None, pointer)
        self.commit_scene = function("rtcCommitScene", None, pointer)
        self.release_scene = function("rtcReleaseScene", None, pointer)
        # called from compiled kernels: (scene, RTCRayHit* / RTCRay*, arguments = NULL)
        self.intersect1 = function("rtcIntersect1", None, pointer, pointer, pointer)
        self.occluded1 = function("rtcOccluded1", None, pointer, pointer, pointer)
        self.intersect16 = function("rtcIntersect16", None, pointer, pointer, pointer, pointer)
        self.occluded16 = function("rtcOccluded16", None, pointer, pointer, pointer, pointer)
        # Embree's build threads follow baker's (BAKER_THREADS under `baker run --jobs N`)
        self.device = self.new_device(f"threads={default_threads()}".encode())
        if not self.device:
            raise RuntimeError(f"Embree: rtcNewDevice failed (error {self.device_error(0)})")

    @classmethod
    def get(cls):
        with cls._lock:
            if cls._instance is None:
                cls._instance = cls()
            return cls._instance

    def check(self, what):
        code = self.device_error(self.device)
        if code:
            raise RuntimeError(f"Embree: {what} failed (RTCError {code})")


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


# --------------------------------------------------------------------------- compiled ray loops
@numba.njit(cache=True, nogil=True)
def ray_buffer():
    """One RTCRayHit (16-byte aligned) for intersect1 / occluded1, as its float32 words and the same
    words as uint32 (made once: a view per ray would cost an atomic reference count); reuse it per ray."""
    raw = np.zeros(_WORDS + 4, np.float32)
    skip = ((16 - raw.ctypes.data % 16) % 16) // 4
    ray = raw[skip:skip + _WORDS]
    return ray, ray.view(np.uint32)


@numba.njit(cache=True, nogil=True, inline="always")
def _set_ray(ray, ints, ox, oy, oz, dx, dy, dz, tnear, tfar):
    ray[0], ray[1], ray[2], ray[3] = ox, oy, oz, tnear
    ray[4], ray[5], ray[6], ray[7] = dx, dy, dz, 0.0
    ray[8] = tfar
    ints[9], ints[10], ints[11] = _INVALID, 0, 0  # mask: every geometry; id; flags
    ints[17], ints[18], ints[19] = _INVALID, _INVALID, _INVALID


@numba.njit(cache=True, nogil=True, inline="always")
def intersect1(rtc_intersect1, scene, ray, ints, ox, oy, oz, dx, dy, dz, tnear, tfar):
    """Closest hit of one ray, from a compiled kernel: (face, t, b1, b2), face -1 for a miss.
    rtc_intersect1 : EmbreeCaster.intersect1; scene : EmbreeCaster.scene; ray, ints : ray_buffer()."""
    _set_ray(ray, ints, ox, oy, oz, dx, dy, dz, tnear, tfar)
    rtc_intersect1(scene, ray.ctypes.data, 0)
    if ints[18] == _INVALID:
        return -1, np.float32(np.inf), np.float32(0.0), np.float32(0.0)
    return np.int64(ints[17]), ray[8], ray[15], ray[16]


@numba.njit(cache=True, nogil=True, inline="always")
def occluded1(rtc_occluded1, scene, ray, ints, ox, oy, oz, dx, dy, dz, tnear, tfar):
    """Whether anything lies on one ray within [tnear, tfar], from a compiled kernel."""
    _set_ray(ray, ints, ox, oy, oz, dx, dy, dz, tnear, tfar)
    rtc_occluded1(scene, ray.ctypes.data, 0)
    return ray[8] < 0  # Embree sets tfar to -inf for an occluded ray


PACKET = 16  # rays per Embree packet call (RTCRayHit16)


@numba.njit(cache=True, nogil=True)
def packet_buffer():
    """One RTCRayHit16 (the RTCRayHit words, each PACKET lanes wide: word w of lane k at
    w * PACKET + k; 64-byte aligned) as float32 and uint32 words, and its valid mask (PACKET,) int32,
    for intersect_packets / occluded_packets; reuse it."""
    raw = np.zeros(_WORDS * PACKET + 16, np.float32)
    skip = ((64 - raw.ctypes.data % 64) % 64) // 4
    words = raw[skip:skip + _WORDS * PACKET]
    return words, words.view(np.uint32), np.zeros(PACKET, np.int32)


@numba.njit(cache=True, nogil=True)
def intersect_packets(rtc_intersect16, scene, packet, origins, directions, tfar, count, face, b1, b2, back):
    """Closest hits of rays 0..count-1 (float32 origins, directions (3, >= count): x, y, z rows;
    tfar (>= count,); tnear 0) in packets of PACKET, from a compiled kernel: face (-1: miss), b1, b2
    and back (the ray met the face's back: Embree's geometric normal cross(v1 - v0, v2 - v0) points
    along the ray; False where it missed) written for each. rtc_intersect16 :
    EmbreeCaster.intersect16; packet : packet_buffer(). The same hits as intersect1 ray by ray
    (Embree's packet and single-ray triangle tests agree)."""
    _packets(rtc_intersect16, scene, packet, origins, directions, tfar, count, True, face, b1, b2, back)


@numba.njit(cache=True, nogil=True)
def occluded_packets(rtc_occluded16, scene, packet, origins, directions, tfar, count, out):
    """Whether anything lies on rays 0..count-1 within [0, tfar] (as intersect_packets): out[i]."""
    # out stands in for the closest-hit outputs too, which this query never writes: empty arrays
    # made per call cost ~2% of a 16-sample light stage (allocations and their reference counts)
    _packets(rtc_occluded16, scene, packet, origins, directions, tfar, count, False, out, out, out, out)


@numba.njit(cache=True, nogil=True)
def _packets(rtc_call16, scene, packet, origins, directions, tfar, count, closest, face, b1, b2, flag):
    """intersect_packets (closest: face, b1, b2, flag = back) and occluded_packets (flag = occluded).
    The fill is in this loop, not a function of its own: inlined by numba or called, that cost a
    reference count of each array it took, per packet (NRT_incref and NRT_decref: ~7% of the light
    stage's time, by perf). Each word's lanes are a contiguous run of the (3, N) rows, so the copy
    is vector loads and stores."""
    words, ints, valid = packet
    valid_at, words_at = valid.ctypes.data, words.ctypes.data
    for start in range(0, count, PACKET):
        for k in range(PACKET):
            valid[k] = -1 if start + k < count else 0
        for k in range(min(PACKET, count - start)):
            i = np.uint64(start + k)  # unsigned: no negative-index wrap, so contiguous vector loads, not gathers
            words[k], words[PACKET + k], words[2 * PACKET + k] = origins[0, i], origins[1, i], origins[2, i]
            words[3 * PACKET + k], words[7 * PACKET + k] = 0.0, 0.0  # tnear, time
            words[4 * PACKET + k], words[5 * PACKET + k] = directions[0, i], directions[1, i]
            words[6 * PACKET + k] = directions[2, i]
            words[8 * PACKET + k] = tfar[i]
            ints[9 * PACKET + k], ints[10 * PACKET + k], ints[11 * PACKET + k] = _INVALID, 0, 0  # mask, id, flags
            ints[17 * PACKET + k], ints[18 * PACKET + k], ints[19 * PACKET + k] = _INVALID, _INVALID, _INVALID
        rtc_call16(valid_at, scene, words_at, 0)
        if not closest:
            for k in range(min(PACKET, count - start)):
                flag[start + k] = words[8 * PACKET + k] < 0  # Embree sets tfar to -inf for an occluded ray
            continue
        for k in range(min(PACKET, count - start)):
            i = start + k
            if ints[18 * PACKET + k] == _INVALID:
                face[i], b1[i], b2[i], flag[i] = -1, 0.0, 0.0, False
            else:
                face[i], b1[i], b2[i] = ints[17 * PACKET + k], words[15 * PACKET + k], words[16 * PACKET + k]
                flag[i] = (words[12 * PACKET + k] * words[4 * PACKET + k] + words[13 * PACKET + k] * words[5 * PACKET + k]
                           + words[14 * PACKET + k] * words[6 * PACKET + k]) > 0


@numba.njit(cache=True, nogil=True)
def _intersect_rays(rtc_intersect1, scene, origins, directions, tnear, tfar, face, t, b1, b2):
    """Closest hits of rays i (float32 origins, directions (R, 3); tnear, tfar (R,)) into face
    (-1: miss), t (tfar where missed), b1, b2 (0 where missed)."""
    ray, ints = ray_buffer()
    for i in range(len(origins)):
        f, hit_t, u, v = intersect1(rtc_intersect1, scene, ray, ints, origins[i, 0], origins[i, 1], origins[i, 2],
                                    directions[i, 0], directions[i, 1], directions[i, 2], tnear[i], tfar[i])
        face[i] = f
        if f >= 0:
            t[i], b1[i], b2[i] = hit_t, u, v
        else:
            t[i], b1[i], b2[i] = tfar[i], 0.0, 0.0


@numba.njit(cache=True, nogil=True)
def _occluded_rays(rtc_occluded1, scene, origins, directions, tnear, tfar, out):
    ray, ints = ray_buffer()
    for i in range(len(origins)):
        out[i] = occluded1(rtc_occluded1, scene, ray, ints, origins[i, 0], origins[i, 1], origins[i, 2],
                           directions[i, 0], directions[i, 1], directions[i, 2], tnear[i], tfar[i])


def _triangle_scene(embree, vertices, faces, first=0, count=None):
    """A committed RTCScene over faces[first:first + count] (uint32, C-contiguous; all of them by
    default) of vertices ((V + 1, 3) float32: one spare row), both shared with Embree, not copied."""
    count = len(faces) - first if count is None else count
    scene = embree.new_scene(embree.device)
    embree.scene_flags(scene, 4)  # RTC_SCENE_FLAG_ROBUST
    geometry = embree.new_geometry(embree.device, 0)  # RTC_GEOMETRY_TYPE_TRIANGLE
    embree.shared_buffer(geometry, 1, 0, 0x9003, vertices.ctypes.data, 0, 12, len(vertices) - 1)  # VERTEX, FLOAT3
    embree.shared_buffer(geometry, 0, 0, 0x5003, faces.ctypes.data, 12 * first, 12, count)  # INDEX, UINT3
    embree.commit_geometry(geometry)
    embree.attach(scene, geometry)
    embree.release_geometry(geometry)
    embree.commit_scene(scene)
    embree.check("building the scene")
    return scene


class EmbreeCaster:
    """Embree BVH over one triangle mesh, built once, traced in chunks on a thread pool.

    vertices : (V, 3) float, faces : (F, 3) int.
    threads  : threads per call (default: baker.parallel.default_threads()).
    chunk    : rays per kernel call (results do not depend on it).
    After each call, ``embree_seconds`` (summed over workers: wall time inside the ray loops) and
    ``rays_cast`` accumulate, and ``intersect_raw`` also adds the CPU time of its calls to
    ``embree_cpu_seconds`` (thread CPU time: what the calls cost on a machine shared with other
    jobs); reset them with ``reset_counters()``. ``build_seconds`` is the wall time of the BVH
    build. For compiled kernels of other modules: ``scene`` (the RTCScene as an integer),
    ``intersect1`` / ``occluded1`` (the C functions, to pass to `intersect1` / `occluded1`),
    ``intersect16`` / ``occluded16`` (for `intersect_packets` / `occluded_packets`).
    """

    def __init__(self, vertices, faces, *, threads=None, chunk=DEFAULT_CHUNK):
        embree = _Embree.get()
        vertices = np.asarray(vertices).reshape(-1, 3)
        faces = np.asarray(faces).reshape(-1, 3)
        if len(vertices) >= 2**32 or len(faces) >= 2**32:
            raise ValueError(f"Embree indexes with 32 bits: {len(vertices)} vertices, {len(faces)} faces")
        self.threads = max(1, int(threads or default_threads()))
        self.chunk = max(1, int(chunk))
        began = time.perf_counter()
        # the buffers Embree reads in place: float32 positions, one spare vertex (Embree reads the
        # last one with a 16-byte load), uint32 indices
        self.vertices = np.zeros((len(vertices) + 1, 3), F32)
        self.vertices[:-1] = vertices
        self.faces = np.ascontiguousarray(faces, dtype=np.uint32)
        self.scene = _triangle_scene(embree, self.vertices, self.faces)
        self.build_seconds = time.perf_counter() - began
        self.intersect1, self.occluded1 = embree.intersect1, embree.occluded1
        self.intersect16, self.occluded16 = embree.intersect16, embree.occluded16
        self._release = embree.release_scene
        self._lock = threading.Lock()
        self.reset_counters()

    def __del__(self):
        scene = getattr(self, "scene", None)
        if scene:
            self._release(scene)

    def reset_counters(self):
        """Zero ``embree_seconds``, ``embree_cpu_seconds``, ``rays_cast`` and ``rays_by_kind``."""
        self.embree_seconds = 0.0
        self.embree_cpu_seconds = 0.0
        self.rays_cast = 0
        self.rays_by_kind = {"intersect": 0, "occluded": 0}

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
        where the ray missed).
        Returns face (R,) int32 (-1: miss), t (the tfar array), b1, b2 (R,) float32 (the hit face's
        vertex 1 and 2 weights; 0 where the ray missed).
        """
        if not (origins.dtype == directions.dtype == tfar.dtype == np.float32):
            raise TypeError("intersect_raw takes float32 origins, directions and tfar")
        n = len(origins)
        face = np.empty(n, np.int32)
        b1, b2 = np.empty(n, F32), np.empty(n, F32)
        began, began_cpu = time.perf_counter(), time.thread_time()
        _intersect_rays(self.intersect1, self.scene, origins, directions, np.zeros(n, F32), tfar, face, tfar, b1, b2)
        self.count(n, "intersect", time.perf_counter() - began, time.thread_time() - began_cpu)
        return face, tfar, b1, b2

    def occluded_raw(self, origins, directions, tfar):
        """Any-hit test in Embree's own types, in the calling thread (see intersect_raw): origins,
        directions (R, 3), tfar (R,) float32 C-contiguous. Returns (R,) bool."""
        if not (origins.dtype == directions.dtype == tfar.dtype == np.float32):
            raise TypeError("occluded_raw takes float32 origins, directions and tfar")
        n = len(origins)
        out = np.empty(n, bool)
        began, began_cpu = time.perf_counter(), time.thread_time()
        _occluded_rays(self.occluded1, self.scene, origins, directions, np.zeros(n, F32), tfar.copy(), out)
        self.count(n, "occluded", time.perf_counter() - began, time.thread_time() - began_cpu)
        return out

    def occluded(self, origins, directions, tnear=0.0, tfar=np.inf, *, threads=None):
        """Any-hit test. Same inputs as intersect. Returns (R,) bool: something lies in [tnear, tfar]."""
        origins, directions, tnear, tfar = _ray_arrays(origins, directions, tnear, tfar)
        out = (np.zeros(len(origins), dtype=bool),)
        self._map(self._occluded_chunk, (origins, directions, tnear, tfar), out, threads)
        return out[0]

    def count(self, rays, kind, seconds=0.0, cpu=0.0):
        """Add ``rays`` of ``kind`` ('intersect' or 'occluded') to the counters (thread-safe); for
        compiled kernels that trace through ``scene`` too."""
        with self._lock:
            self.rays_by_kind[kind] += rays
            self.embree_seconds += seconds
            self.embree_cpu_seconds += cpu
            self.rays_cast += rays

    def _map(self, work, rays, out, threads):
        """Run work(rays[chunk], out[chunk]) over chunks of ``chunk`` rays with ``map_chunks`` on
        ``threads`` threads (None: the caster's); each chunk writes its own slice of out; work is
        _intersect_chunk or _occluded_chunk."""
        n = len(rays[0])
        slices = [slice(a, min(a + self.chunk, n)) for a in range(0, n, self.chunk)]
        threads = self.threads if threads is None else max(1, int(threads))
        seconds = sum(map_chunks(lambda s: work([r[s] for r in rays], [o[s] for o in out]), slices,
                                 threads=threads))
        self.count(n, "intersect" if work == self._intersect_chunk else "occluded", seconds)

    @staticmethod
    def _embree_inputs(origins, directions, tnear, tfar):
        """float32 C-contiguous origins, directions and bounds (tnear <= tfar, both within float32)."""
        big = np.finfo(F32).max
        near = np.clip(tnear, 0.0, big).astype(F32)
        far = np.minimum(tfar, big).astype(F32)
        return (np.ascontiguousarray(origins, dtype=F32), np.ascontiguousarray(directions, dtype=F32),
                near, np.maximum(far, near))

    def _intersect_chunk(self, rays, out):
        origins, directions, tnear, tfar = rays
        hit, t, face, bary = out
        o32, d32, near, far = self._embree_inputs(origins, directions, tnear, tfar)
        n = len(o32)
        face32, t32, b1, b2 = np.empty(n, np.int32), np.empty(n, F32), np.empty(n, F32), np.empty(n, F32)
        began = time.perf_counter()
        _intersect_rays(self.intersect1, self.scene, o32, d32, near, far, face32, t32, b1, b2)
        seconds = time.perf_counter() - began
        np.greater_equal(face32, 0, out=hit)
        hit &= tfar >= tnear
        face[:] = np.where(hit, face32, -1)
        t[:] = np.where(hit, t32, np.inf)
        bary[:, 0] = np.where(hit, b1, 0.0)
        bary[:, 1] = np.where(hit, b2, 0.0)
        return seconds

    def _occluded_chunk(self, rays, out):
        origins, directions, tnear, tfar = rays
        o32, d32, near, far = self._embree_inputs(origins, directions, tnear, tfar)
        began = time.perf_counter()
        _occluded_rays(self.occluded1, self.scene, o32, d32, near, far, out[0])
        seconds = time.perf_counter() - began
        out[0] &= tfar >= tnear
        return seconds


@numba.njit(cache=True, nogil=True)
def _intersect_grouped(rtc_intersect1, scenes, first, face_ids, groups, origins, directions, tfar, face, b1, b2):
    """_intersect_rays with tnear 0 and t written into tfar, each ray i in scenes[groups[i]] only
    (a miss where groups[i] < 0 or the scene is 0: a group without faces); face is the mesh's own
    index, face_ids[first[g] + the scene's primID]."""
    ray, ints = ray_buffer()
    for i in range(len(origins)):
        g = groups[i]
        f = -1
        if g >= 0 and scenes[g] != 0:
            f, hit_t, u, v = intersect1(rtc_intersect1, scenes[g], ray, ints, origins[i, 0], origins[i, 1], origins[i, 2],
                                        directions[i, 0], directions[i, 1], directions[i, 2], np.float32(0.0), tfar[i])
        if f >= 0:
            face[i], tfar[i], b1[i], b2[i] = face_ids[first[g] + f], hit_t, u, v
        else:
            face[i], b1[i], b2[i] = -1, 0.0, 0.0


class GroupedCaster(EmbreeCaster):
    """Embree over one triangle mesh split into groups, one scene per group: a ray sees only the
    faces of the group it is cast for (bake groups: a low-poly part's rays see only its own
    high-poly parts).

    vertices : (V, 3) float, faces : (F, 3) int, groups : (F,) int, each face's group in [0, G)
    (G = the largest + 1 unless ``count`` says more; a group without faces is a scene of none, where
    every ray misses). The vertices are shared by the G scenes; the faces are stored once, sorted by
    group (stable). ``intersect_raw`` takes each ray's group; the counters are EmbreeCaster's.
    """

    def __init__(self, vertices, faces, groups, *, count=None, threads=None, chunk=DEFAULT_CHUNK):
        embree = _Embree.get()
        vertices = np.asarray(vertices).reshape(-1, 3)
        faces = np.asarray(faces).reshape(-1, 3)
        groups = np.asarray(groups, np.int64).reshape(-1)
        if len(groups) != len(faces) or (len(groups) and groups.min() < 0):
            raise ValueError(f"groups: one label >= 0 per face ({len(faces)}); got {len(groups)}")
        if len(vertices) >= 2**32 or len(faces) >= 2**32:
            raise ValueError(f"Embree indexes with 32 bits: {len(vertices)} vertices, {len(faces)} faces")
        self.threads = max(1, int(threads or default_threads()))
        self.chunk = max(1, int(chunk))
        began = time.perf_counter()
        count = int(groups.max(initial=-1)) + 1 if count is None else int(count)
        self.face_ids = np.argsort(groups, kind="stable").astype(np.int64)  # scene g's face k: face_ids[first[g] + k]
        self.first = np.searchsorted(groups[self.face_ids], np.arange(count + 1)).astype(np.int64)
        self.vertices = np.zeros((len(vertices) + 1, 3), F32)
        self.vertices[:-1] = vertices
        self.faces = np.ascontiguousarray(faces[self.face_ids], dtype=np.uint32)
        self.scenes = np.array([_triangle_scene(embree, self.vertices, self.faces, a, b - a) if b > a else 0
                                for a, b in zip(self.first[:-1], self.first[1:])], np.uint64).reshape(-1)
        self.scene = None  # no scene of every face: rays go through intersect_raw with their groups
        self.build_seconds = time.perf_counter() - began
        self.intersect1, self.occluded1 = embree.intersect1, embree.occluded1
        self.intersect16, self.occluded16 = embree.intersect16, embree.occluded16
        self._release = embree.release_scene
        self._lock = threading.Lock()
        self.reset_counters()

    def __del__(self):
        for scene in getattr(self, "scenes", ()):
            if scene:
                self._release(int(scene))

    def intersect_raw(self, origins, directions, tfar, groups=None):
        """EmbreeCaster.intersect_raw, each ray in its group's scene only: groups (R,) int32, the
        group of each ray (< 0: a miss). Faces are the mesh's own indices."""
        if groups is None:
            raise TypeError("a GroupedCaster traces rays of a group: intersect_raw needs groups")
        if not (origins.dtype == directions.dtype == tfar.dtype == np.float32):
            raise TypeError("intersect_raw takes float32 origins, directions and tfar")
        n = len(origins)
        face = np.empty(n, np.int32)
        b1, b2 = np.empty(n, F32), np.empty(n, F32)
        began, began_cpu = time.perf_counter(), time.thread_time()
        _intersect_grouped(self.intersect1, self.scenes, self.first, self.face_ids,
                           np.ascontiguousarray(groups, np.int32), origins, directions, tfar, face, b1, b2)
        self.count(n, "intersect", time.perf_counter() - began, time.thread_time() - began_cpu)
        return face, tfar, b1, b2

    def occluded(self, origins, directions, tnear=0.0, tfar=np.inf, *, threads=None, groups=None):
        """EmbreeCaster.occluded, each ray in its group's scene only: groups (R,) int32, the group
        of each ray (< 0: nothing occludes it)."""
        if groups is None:
            raise TypeError("a GroupedCaster traces rays of a group: occluded needs groups")
        origins, directions, tnear, tfar = _ray_arrays(origins, directions, tnear, tfar)
        out = (np.zeros(len(origins), dtype=bool),)
        self._map(self._occluded_grouped_chunk, (origins, directions, tnear, tfar,
                                                  np.ascontiguousarray(groups, np.int32)), out, threads)
        return out[0]

    def _occluded_grouped_chunk(self, rays, out):
        origins, directions, tnear, tfar, groups = rays
        o32, d32, near, far = self._embree_inputs(origins, directions, tnear, tfar)
        began = time.perf_counter()
        _occluded_grouped(self.occluded1, self.scenes, groups, o32, d32, near, far, out[0])
        seconds = time.perf_counter() - began
        out[0] &= tfar >= tnear
        return seconds

    def occluded_raw(self, origins, directions, tfar, groups=None):
        """EmbreeCaster.occluded_raw, each ray in its group's scene only: groups (R,) int32, the
        group of each ray (< 0: nothing occludes it)."""
        if groups is None:
            raise TypeError("a GroupedCaster traces rays of a group: occluded_raw needs groups")
        if not (origins.dtype == directions.dtype == tfar.dtype == np.float32):
            raise TypeError("occluded_raw takes float32 origins, directions and tfar")
        n = len(origins)
        out = np.empty(n, bool)
        began, began_cpu = time.perf_counter(), time.thread_time()
        _occluded_grouped(self.occluded1, self.scenes, np.ascontiguousarray(groups, np.int32), origins, directions,
                          np.zeros(n, F32), tfar.copy(), out)
        self.count(n, "occluded", time.perf_counter() - began, time.thread_time() - began_cpu)
        return out

    def intersect(self, *args, **kwargs):
        raise TypeError("a GroupedCaster traces rays of a group: use intersect_raw with groups")


@numba.njit(cache=True, nogil=True)
def _occluded_grouped(rtc_occluded1, scenes, groups, origins, directions, tnear, tfar, out):
    """_occluded_rays, each ray i in scenes[groups[i]] only (never occluded where groups[i] < 0 or
    the scene is 0: a group without faces)."""
    ray, ints = ray_buffer()
    for i in range(len(origins)):
        g = groups[i]
        out[i] = False
        if g >= 0 and scenes[g] != 0:
            out[i] = occluded1(rtc_occluded1, scenes[g], ray, ints, origins[i, 0], origins[i, 1], origins[i, 2],
                               directions[i, 0], directions[i, 1], directions[i, 2], tnear[i], tfar[i])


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
