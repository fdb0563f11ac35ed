"""Ambient occlusion: cosine-weighted visibility of a hemisphere at surface points, and AO maps.

ESTIMATOR. The ambient occlusion of a point p with unit normal n, for rays up to ``distance``, is
    AO(p, n) = (1/pi) * integral over the hemisphere H(n) of V(p, w) (n.w) dw,
with V(p, w) = 1 when the segment p + t w, 0 < t <= distance, meets no triangle (0 otherwise).
Sampling directions with the cosine-weighted density pdf(w) = (n.w)/pi cancels the weight:
    AO ~= (1/N) * sum_j V(p, w_j)            (unbiased for every sampling scheme below),
the unoccluded fraction of N rays. An open point is therefore exactly 1.0 and an enclosed one 0.0.
Directions come from points u in [0, 1)^2 through Malley's method (`sample_cosine_hemisphere`: a
uniform point on the unit disk, r = sqrt(u1), phi = 2 pi u2, lifted to z = sqrt(1 - u1)), then turned
into the point's frame (t, b, n) of Duff et al. 2017 ("Building an orthonormal basis, revisited").

SAMPLING SCHEMES (``method``; every one gives each point its own randomisation of the unit square):
- 'sobol' (default): the first N points of the 2-D Sobol' sequence (van der Corput x Sobol' dim 2,
  a (0, 2)-sequence: for N = 2^m every dyadic box of area 1/N holds exactly one point), Owen-scrambled
  per point by the hash-based nested uniform scramble of Burley 2020 ("Practical hash-based Owen
  scrambling", with N. Vegdahl's 2021 hash). Scrambling keeps the net property, so the estimate is
  unbiased and stratified at every scale; variance falls like N^-1.5 for a smooth occluder outline.
- 'r2': Roberts' R2 lattice sequence (the plastic number) with a per-point Cranley-Patterson rotation
  (a random shift mod 1). Cheapest; stratified like a rank-1 lattice, not at every scale.
- 'jittered': an nx x ny jittered grid, nx the largest divisor of N not above sqrt(N), ny = N / nx
  (u1 = radius^2 gets nx strata, u2 = azimuth ny), one uniform jitter per cell. A prime N degenerates
  to 1 x N (stratified in azimuth only).
- 'random': N independent uniform points, the unstratified baseline (error exactly 0.5/sqrt(N) at
  AO = 0.5, sqrt(AO (1 - AO) / N) in general).

SEEDING. Each point has a 64-bit key = mix64(texel_id * phi64 + mix64(seed)) (mix64: splitmix64's
finaliser, a bijection, so distinct ids get distinct keys); the scramble seeds, rotations and jitters
are hashes of that key (and of the sample index). Nothing depends on the order in which points arrive,
their chunking or the thread count: a bake is bit-identical whatever those are.

SELF-INTERSECTION OFFSET. A ray starts at p + offset * n (never along the ray: a grazing ray moves
away from its own surface as slowly as it moves along it). By default
    offset = max(OFFSET_DIAGONAL * diagonal, OFFSET_ULPS * ulp32(max |coordinate|)),
over the caster's vertices and the points: Embree stores the triangles, and receives the origins, in
float32, so both are off by up to half a float32 ulp of the largest coordinate per component, and its
watertight test adds a few ulps more. OFFSET_ULPS = 16 covers that with margin, and the relative term
keeps the offset meaningful for meshes centred on the origin. For the bunny (diagonal 0.25, |x| <=
0.19) it is 2.5e-7 mesh units, 1e-6 of the diagonal: far below any AO feature. A mesh far from the
origin (coordinates 1e4, diagonal 1) gets 16 ulps = 1.6e-2: without it rays would hit their own
triangle (tests/test_ao.py shows both).

MEMORY AND THREADS. `bake_ao` cuts its points into chunks of ``chunk`` rays (points x samples),
each computed end to end (directions, origins, one Embree call) by a pool worker, one per core:
numpy and Embree both release the GIL, so direction generation overlaps tracing. `bake_ao_map`
runs whole tiles in the workers instead (raster, points, then the tile's chunks), with a bounded
look-ahead. Memory is a few chunks or tiles, whatever the map size and sample count.
"""

import time
from functools import lru_cache

import numba
import numpy as np

from baker.conventions import orthonormal_basis
from baker.parallel import default_threads, map_chunks
from baker.raycast import EmbreeCaster
from baker.texels import UVRasterizer, dilate, interpolate, run_tiles, tile_grid

METHODS = ("sobol", "r2", "jittered", "random")
RAYS_PER_CHUNK = 1 << 16  # rays per worker task (points x samples); results do not depend on it
OFFSET_DIAGONAL = 1e-6    # self-intersection offset, relative part (fraction of the bbox diagonal)
OFFSET_ULPS = 16          # self-intersection offset, float32 part (ulps of the largest coordinate)
SAMPLES_PER_TILE = 1 << 14  # map tiles hold this many texel sub-samples (tile edge 128 at S = 1)

_PHI64 = 0x9E3779B97F4A7C15  # 2^64 / golden ratio, odd
_TO_UNIT = np.float32(2.0 ** -24)  # 24-bit fixed point -> float32 in [0, 1), exact
_PLASTIC = 1.32471795724474602596  # R2's generator: the real root of x^3 = x + 1


# ----------------------------------------------------------------------------------------------
# cosine-weighted hemisphere: sample / pdf / invert

def sample_cosine_hemisphere(u):
    """Cosine-weighted directions about +z (Malley's method, polar disk mapping).

    u : (..., 2) float in [0, 1)^2. Returns (..., 3) unit directions, z > 0 for u1 < 1:
    x = sqrt(u1) cos(2 pi u2), y = sqrt(u1) sin(2 pi u2), z = sqrt(1 - u1); pdf = z / pi.
    """
    u = np.asarray(u)
    r = np.sqrt(u[..., 0])
    phi = (2.0 * np.pi) * u[..., 1]
    return np.stack([r * np.cos(phi), r * np.sin(phi), np.sqrt(np.maximum(1.0 - u[..., 0], 0.0))], axis=-1)


def cosine_hemisphere_pdf(directions):
    """Solid-angle density of `sample_cosine_hemisphere`: (...,) = max(z, 0) / pi for (..., 3) unit."""
    return np.maximum(np.asarray(directions)[..., 2], 0.0) / np.pi


def invert_cosine_hemisphere(directions):
    """Inverse of `sample_cosine_hemisphere`: (..., 3) unit directions with z >= 0 -> (..., 2) u."""
    d = np.asarray(directions)
    u1 = d[..., 0] ** 2 + d[..., 1] ** 2
    u2 = np.mod(np.arctan2(d[..., 1], d[..., 0]) / (2.0 * np.pi), 1.0)
    return np.stack([u1, u2], axis=-1)


# ----------------------------------------------------------------------------------------------
# hashing and per-point keys

def _mix64(x):
    """splitmix64's finaliser: a bijection of uint64 arrays with full avalanche (wrapping multiplies)."""
    x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return x ^ (x >> np.uint64(31))


def point_keys(seed, texel_ids):
    """64-bit randomisation key of every point: (T,) uint64 = mix64(id * phi64 + mix64(seed)).

    seed : int (any sign; taken mod 2^64). texel_ids : (T,) int >= 0.
    """
    base = _mix64(np.array([int(seed) % (1 << 64)], dtype=np.uint64))
    ids = np.asarray(texel_ids).astype(np.uint64)
    return _mix64(ids * np.uint64(_PHI64) + base)


# ----------------------------------------------------------------------------------------------
# point sets on the unit square (tables shared by every point, then a per-point randomisation)

def sobol_2d(n):
    """The first n points of the 2-D Sobol' sequence as 32-bit fixed point: (n, 2) uint32.

    Dimension 0 is van der Corput (the bit-reversed index), dimension 1 uses the direction numbers
    v_0 = 2^31, v_k = v_{k-1} ^ (v_{k-1} >> 1) (primitive polynomial x + 1). Value / 2^32 is in [0, 1).
    """
    index = np.arange(n, dtype=np.uint64)
    out = np.zeros((n, 2), dtype=np.uint64)
    v0, v1 = 1 << 31, 1 << 31
    for k in range(32):  # a loop over bits, not samples
        bit = ((index >> np.uint64(k)) & np.uint64(1)).astype(bool)
        out[bit, 0] ^= np.uint64(v0)
        out[bit, 1] ^= np.uint64(v1)
        v0 >>= 1
        v1 ^= v1 >> 1
    return out.astype(np.uint32)


def reverse_bits(x):
    """Reverse the 32 bits of uint32 values (swap bits, pairs, nibbles; then the byte order)."""
    x = np.asarray(x, dtype=np.uint32)
    x = ((x >> np.uint32(1)) & np.uint32(0x55555555)) | ((x & np.uint32(0x55555555)) << np.uint32(1))
    x = ((x >> np.uint32(2)) & np.uint32(0x33333333)) | ((x & np.uint32(0x33333333)) << np.uint32(2))
    x = ((x >> np.uint32(4)) & np.uint32(0x0F0F0F0F)) | ((x & np.uint32(0x0F0F0F0F)) << np.uint32(4))
    return x.byteswap()


def _owen_reversed(x, seed):
    """Hash-based nested uniform scramble in bit-reversed form (Vegdahl's LK hash): uint32 arrays.

    Each step changes bit k only as a function of bits below k, which in reversed form are the
    more significant digits of the value: the definition of an Owen scramble (one random
    permutation of the two halves at every node of the binary interval tree).
    """
    x = x ^ (x * np.uint32(0x3D20ADEA))
    x = x + seed
    x = x * ((seed >> np.uint32(16)) | np.uint32(1))
    x = x ^ (x * np.uint32(0x05526C56))
    return x ^ (x * np.uint32(0x53A22864))


def owen_scramble(x, seed):
    """Owen-scramble 32-bit fixed-point values: x (...) uint32, seed broadcastable uint32."""
    x = np.asarray(x, dtype=np.uint32)
    return reverse_bits(_owen_reversed(reverse_bits(x), np.asarray(seed, dtype=np.uint32)))


def r2_points(n):
    """Roberts' R2 sequence x_j = frac(0.5 + (j + 1) (1/g, 1/g^2)), g the plastic number:
    (n, 2) uint32 fixed point (value / 2^32)."""
    j = np.arange(1, n + 1, dtype=np.float64)[:, None]
    alpha = np.array([1.0 / _PLASTIC, 1.0 / _PLASTIC ** 2])
    frac = np.mod(0.5 + j * alpha, 1.0)
    return np.minimum(np.floor(frac * 2.0 ** 32), 2.0 ** 32 - 1).astype(np.uint32)


def jitter_grid(n):
    """The strata of the 'jittered' scheme: nx, ny with nx * ny = n, nx the largest divisor <= sqrt(n)."""
    nx = max(d for d in range(1, int(np.sqrt(n)) + 1) if n % d == 0)
    return nx, n // nx


@lru_cache(maxsize=16)
def _sample_table(method, samples):
    """What a scheme's points share: a read-only table per (method, samples)."""
    if method == "sobol":
        table = sobol_2d(samples)
        table[:, 1] = reverse_bits(table[:, 1])  # kept bit-reversed for the scramble;
        # dimension 0 reversed is the index itself (van der Corput)
        table[:, 0] = np.arange(samples, dtype=np.uint32)
    elif method == "r2":
        table = r2_points(samples)
    elif method == "jittered":
        nx, ny = jitter_grid(samples)
        j = np.arange(samples)
        table = np.stack([j % nx, j // nx], axis=-1).astype(np.float32)
        table = (table, np.array([1.0 / nx, 1.0 / ny], np.float32))
    else:  # 'random': the per-sample counter, pre-multiplied by phi64
        table = (np.arange(1, samples + 1, dtype=np.uint64) * np.uint64(_PHI64))
    for a in table if isinstance(table, tuple) else (table,):
        a.setflags(write=False)
    return table


def _uniform_bits(keys, samples):
    """Per (point, sample) 64 random bits: (P, S) uint64 = mix64(key + (j + 1) phi64)."""
    return _mix64(keys[:, None] + _sample_table("random", samples)[None, :])


def _to_unit(x32):
    """32-bit fixed point -> float32 in [0, 1 - 2^-24] (top 24 bits, exact)."""
    return (x32 >> np.uint32(8)).astype(np.float32) * _TO_UNIT


@numba.njit(cache=True, nogil=True, inline="always")
def sobol_unit(x, seed):
    """One (bit-reversed) Sobol' coordinate x Owen-scrambled by a 32-bit seed, as float32 in [0, 1):
    ``_owen_reversed``, ``reverse_bits`` and ``_to_unit`` in 32-bit arithmetic (numba widens
    integers, so every step is masked back to 32 bits). For compiled kernels."""
    m32 = np.uint64(0xFFFFFFFF)
    multiplier = (seed >> np.uint64(16)) | np.uint64(1)
    x = np.uint64(x)
    x = (x ^ (x * np.uint64(0x3D20ADEA))) & m32
    x = (x + seed) & m32
    x = (x * multiplier) & m32
    x = (x ^ (x * np.uint64(0x05526C56))) & m32
    x = (x ^ (x * np.uint64(0x53A22864))) & m32
    x = ((x >> np.uint64(1)) & np.uint64(0x55555555)) | ((x & np.uint64(0x55555555)) << np.uint64(1))
    x = ((x >> np.uint64(2)) & np.uint64(0x33333333)) | ((x & np.uint64(0x33333333)) << np.uint64(2))
    x = ((x >> np.uint64(4)) & np.uint64(0x0F0F0F0F)) | ((x & np.uint64(0x0F0F0F0F)) << np.uint64(4))
    x = (((x & np.uint64(0xFF)) << np.uint64(24)) | ((x & np.uint64(0xFF00)) << np.uint64(8))
         | ((x >> np.uint64(8)) & np.uint64(0xFF00)) | ((x >> np.uint64(24)) & np.uint64(0xFF)))
    return np.float32(x >> np.uint64(8)) * np.float32(2.0 ** -24)


@numba.njit(cache=True, nogil=True, inline="always")
def mix64(x):
    """``_mix64`` of one uint64, for compiled kernels (numba's uint64 multiplies wrap)."""
    x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return x ^ (x >> np.uint64(31))


@numba.njit(cache=True, nogil=True, inline="always")
def random_unit(key):
    """``sample_unit_square('random', [key], 1)`` for one key, in a compiled kernel: (u1, u2) float32."""
    bits = mix64(key + np.uint64(_PHI64))
    return (np.float32(bits >> np.uint64(40)) * np.float32(2.0 ** -24),
            np.float32((bits >> np.uint64(8)) & np.uint64(0xFFFFFF)) * np.float32(2.0 ** -24))


@numba.njit(cache=True, nogil=True)
def _sobol_scrambled(table, keys):
    """u1, u2 (P, N) float32: the table's (bit-reversed) Sobol' points Owen-scrambled per point by
    its key's low (u1) and high (u2) 32 bits (``sobol_unit``)."""
    p, n = len(keys), len(table)
    u1 = np.empty((p, n), np.float32)
    u2 = np.empty((p, n), np.float32)
    for i in range(p):
        low, high = keys[i] & np.uint64(0xFFFFFFFF), keys[i] >> np.uint64(32)
        for j in range(n):
            u1[i, j] = sobol_unit(table[j, 0], low)
            u2[i, j] = sobol_unit(table[j, 1], high)
    return u1, u2


def sample_unit_square(method, keys, samples):
    """Each point's N samples on [0, 1)^2 (see SAMPLING SCHEMES in the module doc).

    method : one of METHODS; keys : (P,) uint64 from `point_keys`; samples : N.
    Returns u1, u2 : (P, N) float32 each, in [0, 1 - 2^-24].
    """
    keys = np.asarray(keys, dtype=np.uint64)
    if method == "sobol":  # one compiled pass: the same bits as owen_scramble, reverse_bits and _to_unit
        return _sobol_scrambled(_sample_table("sobol", samples), keys)
    if method == "r2":
        table = _sample_table("r2", samples)
        shift0 = (keys & np.uint64(0xFFFFFFFF)).astype(np.uint32)[:, None]
        shift1 = (keys >> np.uint64(32)).astype(np.uint32)[:, None]
        return _to_unit(table[None, :, 0] + shift0), _to_unit(table[None, :, 1] + shift1)
    bits = _uniform_bits(keys, samples)
    xi1 = (bits >> np.uint64(40)).astype(np.float32) * _TO_UNIT
    xi2 = ((bits >> np.uint64(8)) & np.uint64(0xFFFFFF)).astype(np.float32) * _TO_UNIT
    if method == "random":
        return xi1, xi2
    if method == "jittered":
        cells, scale = _sample_table("jittered", samples)
        # (cell + xi) / n can round up to 1.0 in float32 for the last cell: clamp below 1
        u1 = np.minimum((cells[None, :, 0] + xi1) * scale[0], np.float32(1.0 - 2.0 ** -24))
        u2 = np.minimum((cells[None, :, 1] + xi2) * scale[1], np.float32(1.0 - 2.0 ** -24))
        return u1, u2
    raise ValueError(f"unknown AO sampling method {method!r} (one of {', '.join(METHODS)})")


# ----------------------------------------------------------------------------------------------
# the self-intersection offset

def self_intersection_offset(positions, points=None):
    """Ray-origin offset along the normal, in mesh units (see SELF-INTERSECTION OFFSET).

    positions : (V, 3) the caster's vertices; points : optional (T, 3) ray start points.
    Returns max(OFFSET_DIAGONAL * bbox diagonal, OFFSET_ULPS * ulp32(max |coordinate|)).
    """
    positions = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    diagonal = float(np.linalg.norm(positions.max(axis=0) - positions.min(axis=0))) if len(positions) else 0.0
    largest = float(np.abs(positions).max(initial=0.0))
    if points is not None and len(points):
        largest = max(largest, float(np.abs(np.asarray(points, dtype=np.float64)).max()))
    ulp = float(np.spacing(np.float32(largest)))
    return max(OFFSET_DIAGONAL * diagonal, OFFSET_ULPS * ulp)


# ----------------------------------------------------------------------------------------------
# AO at points

def bake_ao(points, normals, caster, *, samples=64, distance=np.inf, seed=0, texel_ids=None,
            method="sobol", offset=None, chunk=RAYS_PER_CHUNK, threads=None):
    """Ambient occlusion at surface points (see ESTIMATOR), 1 = unoccluded.

    points    : (T, 3) float, ray start points on the surface (mesh units).
    normals   : (T, 3) float, the hemisphere axes (normalised here; must be non-zero and finite).
    caster    : baker.raycast.EmbreeCaster (or ReferenceCaster) over the occluding mesh.
    samples   : N >= 1 rays per point. distance : > 0, ray length in mesh units (np.inf: unlimited).
    seed      : int, the bake's seed. texel_ids : (T,) int >= 0 identifying each point (default:
                0..T-1); a point's rays depend only on (seed, its id), see SEEDING.
    method    : one of METHODS (see SAMPLING SCHEMES).
    offset    : origin offset along the normal in mesh units (default `self_intersection_offset`).
    chunk     : rays per worker task; threads : workers (default one per core). Neither changes
                the result.
    Returns ao : (T,) float64, the unoccluded fraction k / N of each point's rays (exact multiples
    of 1/N).
    """
    points, normals, ids = _check_points(points, normals, texel_ids, samples, distance, method)
    if offset is None:
        offset = self_intersection_offset(caster.vertices, points)
    visible = _visible_counts(points, normals, ids, caster, samples=int(samples), distance=float(distance),
                              seed=seed, method=method, offset=float(offset), chunk=chunk, threads=threads)
    return visible / float(samples)


def _check_points(points, normals, texel_ids, samples, distance, method):
    """Every argument is read and checked; returns float64 points, unit normals, int64 ids."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    normals = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    if normals.shape != points.shape:
        raise ValueError(f"bake_ao: points {points.shape} and normals {normals.shape} differ in shape")
    ids = (np.arange(len(points), dtype=np.int64) if texel_ids is None
           else np.asarray(texel_ids).reshape(-1))
    if ids.shape != (len(points),) or not np.issubdtype(ids.dtype, np.integer) or (ids < 0).any():
        raise ValueError(f"bake_ao: texel_ids must be {len(points)} integers >= 0 (got {ids.dtype} {ids.shape})")
    if method not in METHODS:
        raise ValueError(f"bake_ao: method must be one of {', '.join(METHODS)} (got {method!r})")
    if int(samples) != samples or samples < 1:
        raise ValueError(f"bake_ao: samples must be an integer >= 1 (got {samples})")
    if not distance > 0:
        raise ValueError(f"bake_ao: distance must be > 0 mesh units, or inf (got {distance})")
    if not np.all(np.isfinite(points)):
        raise ValueError("bake_ao: points must be finite")
    length = np.linalg.norm(normals, axis=1)
    bad = ~(np.isfinite(length) & (length > 0))
    if bad.any():
        raise ValueError(f"bake_ao: {int(bad.sum())} normals are zero or not finite "
                         f"(first: point {int(np.flatnonzero(bad)[0])})")
    return points, normals / length[:, None], ids.astype(np.int64)


def _visible_counts(points, normals, ids, caster, *, samples, distance, seed, method, offset,
                    chunk, threads):
    """Unoccluded rays per point: (T,) int64. Inputs checked (unit normals), see bake_ao."""
    keys = point_keys(seed, ids)
    visible = np.zeros(len(points), dtype=np.int64)
    step = max(1, int(chunk) // samples)
    slices = [slice(a, min(a + step, len(points))) for a in range(0, len(points), step)]
    work = dict(caster=caster, samples=samples, distance=distance, method=method, offset=offset)

    def run(s):
        visible[s] = _chunk_visible(points[s], normals[s], keys[s], **work)

    for _ in map_chunks(run, slices, threads=threads):
        pass
    return visible


def _chunk_visible(points, normals, keys, *, caster, samples, distance, method, offset):
    """One chunk of P points, end to end. Returns (P,) int64 unoccluded ray counts."""
    p = len(points)
    # 1. each point's samples on the unit square -> cosine-weighted local directions (float32:
    #    these only go to Embree, which takes float32)
    u1, u2 = sample_unit_square(method, keys, samples)  # (P, S) each
    r = np.sqrt(u1)
    phi = u2 * np.float32(2.0 * np.pi)
    lx, ly, lz = r * np.cos(phi), r * np.sin(phi), np.sqrt(np.float32(1.0) - u1)
    del u1, u2, r, phi

    # 2. into each point's frame (t, b, n)
    n32 = normals.astype(np.float32)
    t, b = orthonormal_basis(normals)
    t, b = t.astype(np.float32), b.astype(np.float32)
    directions = np.empty((p, samples, 3), dtype=np.float32)
    for c in range(3):  # a loop over xyz
        directions[:, :, c] = lx * t[:, None, c] + ly * b[:, None, c] + lz * n32[:, None, c]

    # 3. origins offset along the normal (float64, then float32 at the Embree boundary)
    origins = np.repeat((points + offset * normals).astype(np.float32), samples, axis=0)

    # 4. one occlusion query per ray, counted per point
    occluded = caster.occluded(origins, directions.reshape(-1, 3), 0.0, distance, threads=1)
    return samples - np.count_nonzero(occluded.reshape(p, samples), axis=1)


# ----------------------------------------------------------------------------------------------
# AO maps

def bake_ao_map(low, high=None, *, height, width, supersample=1, samples=64, distance, seed=0,
                padding=16, method="sobol", offset=None, progress=None, threads=None, caster=None,
                tile=None):
    """Bake an ambient-occlusion map of the low-poly's own surface onto the UV layout of ``low``.

    AO is taken at each low-poly surface point with its interpolated normal, so this is the bake for
    a low-poly that is the surface (high None, or ``high`` an occluder around it). For AO on a
    high-poly's surface, project first and bake at its hits: baker.projection.project(...,
    supersample=1, padding=0, hits=True), then `bake_ao_at_hits` (as baker.pipeline does).

    low   : dict of arrays: positions (V, 3), faces (F, 3), normals (V, 3), uv (V, 2) bottom-left.
    high  : optional dict: positions (Vh, 3), faces (Fh, 3), the occluding mesh (include the
            low-poly's triangles in it if they should occlude too); None: the low-poly occludes itself.
    height, width : map size in texels. supersample : S, AO is evaluated at the S x S sub-sample
            points of each texel (`samples` rays each) and averaged over the covered ones.
    samples, distance, seed, method, offset : as for `bake_ao` (distance in mesh units, np.inf ok).
    padding : dilation rings (texels) outside the UV islands. progress : callable(done, total) tiles.
    threads : workers (default one per core); caster : optional EmbreeCaster over the occluder;
    tile : tile edge in texels (default: SAMPLES_PER_TILE sub-samples a tile). Results depend on
            none of threads, tile or chunking: sub-sample k of texel (i, j) has id (i W + j) S^2 + k.

    Returns
      ao      : (H, W) float32 in [0, 1], 1 = unoccluded (row 0 = top); 1.0 outside the padded islands;
      covered : (H, W) bool, texels the UV layout covers (any sub-sample);
      metrics : dict samples, supersample, method, seed, distance, offset, covered_texels,
                sample_points (covered sub-samples), ao_points (baked), missed_points (sub-samples
                not baked: their interpolated normal is zero), missed_texels (covered texels with no
                baked point, filled from neighbours inside the islands), unfilled_texels, ao_rays,
                rays (all cast), occluded_fraction (occluded / AO rays),
                rays_per_s (rays / wall), embree_time_s (summed over workers), wall_s, threads.
    """
    began = time.perf_counter()
    s = int(supersample)
    if s < 1 or int(padding) < 0:
        raise ValueError(f"bake_ao_map: supersample must be >= 1 and padding >= 0 (got {supersample}, {padding})")
    if method not in METHODS:
        raise ValueError(f"bake_ao_map: method must be one of {', '.join(METHODS)} (got {method!r})")
    if int(samples) != samples or samples < 1 or not distance > 0:
        raise ValueError(f"bake_ao_map: samples must be an integer >= 1 and distance > 0 "
                         f"(got {samples}, {distance})")
    threads = max(1, int(threads or default_threads()))
    tile = int(tile or max(16, int(np.sqrt(SAMPLES_PER_TILE)) // s))

    # 1. tables computed once: the UV raster, the meshes, the BVH, the offset
    raster = UVRasterizer(low["uv"], low["faces"], height, width, supersample=s)
    low_positions = np.asarray(low["positions"], np.float64)
    low_faces = np.asarray(low["faces"], np.int64)
    low_normals = np.asarray(low["normals"], np.float64)
    occluder = high if high is not None else low
    occ_positions = np.asarray(occluder["positions"], np.float64)
    occ_faces = np.asarray(occluder["faces"], np.int64)
    if caster is None:
        caster = EmbreeCaster(occ_positions, occ_faces, threads=threads)
    if offset is None:
        offset = self_intersection_offset(np.concatenate([occ_positions, low_positions]))
    embree_before, rays_before = caster.embree_seconds, caster.rays_cast

    # 2. tiles in parallel (each end to end: raster, points, AO); each fills its window
    sums = np.zeros((height, width), np.float64)
    counts = np.zeros((height, width), np.int32)
    coverage = np.zeros((height, width), np.float32)
    tally = dict(sample_points=0, ao_points=0, missed_points=0, visible=0)
    context = dict(raster=raster, width=width, s=s, low=(low_positions, low_faces, low_normals),
                   caster=caster, samples=int(samples), distance=float(distance), seed=seed, method=method,
                   offset=float(offset))
    tiles = tile_grid(height, width, tile)

    def store(result):
        (row0, col0, h, w), tile_sums, tile_counts, tile_coverage, tile_tally = result
        window = (slice(row0, row0 + h), slice(col0, col0 + w))
        sums[window], counts[window], coverage[window] = tile_sums, tile_counts, tile_coverage
        for key, value in tile_tally.items():
            tally[key] += value

    run_tiles(_bake_tile, tiles, context, store, threads=threads, progress=progress)

    # 3. texel means; unbaked texels filled from neighbours inside the islands; then padding outside
    covered = coverage > 0
    baked = counts > 0
    ao_map = np.where(baked, sums / np.maximum(counts, 1), 0.0).astype(np.float32)
    ao_map, filled = dilate(ao_map, baked, pixels=None, within=covered)
    missed_texels = int(np.count_nonzero(covered & ~baked))
    unfilled = int(np.count_nonzero(covered & ~filled))
    if padding:
        ao_map, filled = dilate(ao_map, filled, pixels=int(padding))
    ao_map = np.where(filled, ao_map, np.float32(1.0)).astype(np.float32)

    wall = time.perf_counter() - began
    ao_rays = tally["ao_points"] * int(samples)
    rays = int(caster.rays_cast - rays_before)
    metrics = dict(
        samples=int(samples), supersample=s, method=method, seed=int(seed), distance=float(distance),
        offset=float(offset), covered_texels=int(np.count_nonzero(covered)),
        sample_points=tally["sample_points"], ao_points=tally["ao_points"],
        missed_points=tally["missed_points"], missed_texels=missed_texels, unfilled_texels=unfilled,
        ao_rays=ao_rays, rays=rays,
        occluded_fraction=(ao_rays - tally["visible"]) / ao_rays if ao_rays else 0.0,
        rays_per_s=rays / wall if wall > 0 else 0.0,
        embree_time_s=float(caster.embree_seconds - embree_before), wall_s=wall, threads=threads)
    return ao_map, covered, metrics


def _bake_tile(window, ctx):
    """One map tile, in one thread. Returns the window, per-texel AO sums (h, w) float64 and baked
    point counts (h, w) int32, coverage (h, w) float32 and a tally dict."""
    row0, col0, h, w = window
    s, width = ctx["s"], ctx["width"]
    texels = ctx["raster"].tile(row0, col0, h, w)
    index, face, px, py = texels.covered_samples()  # (N,) each
    tally = dict(sample_points=len(index), ao_points=0, missed_points=0, visible=0)
    if len(index) == 0:
        return window, np.zeros((h, w)), np.zeros((h, w), np.int32), texels.coverage, tally

    # 1. the low-poly at each covered sub-sample, and its id
    positions, faces, vertex_normals = ctx["low"]
    m = ctx["raster"].bary_maps[face]  # (N, 2, 3)
    bary = m[:, :, 0] * px[:, None] + m[:, :, 1] * py[:, None] + m[:, :, 2]
    points = interpolate(positions, faces, face, bary)
    normals = _unit(interpolate(vertex_normals, faces, face, bary))
    texel, sub = np.divmod(index, s * s)
    row, col = np.divmod(texel, w)
    ids = ((row0 + row) * width + (col0 + col)) * (s * s) + sub

    # 2. AO at the points with a normal (a zero interpolated normal has no hemisphere), summed per
    #    texel (bincount: a fixed order)
    valid = np.linalg.norm(normals, axis=1) > 0
    visible = _visible_counts(points[valid], normals[valid], ids[valid], ctx["caster"],
                              samples=ctx["samples"], distance=ctx["distance"], seed=ctx["seed"],
                              method=ctx["method"], offset=ctx["offset"], chunk=RAYS_PER_CHUNK,
                              threads=1)
    t = texel[valid]
    sums = np.bincount(t, weights=visible / float(ctx["samples"]), minlength=h * w).reshape(h, w)
    counts = np.bincount(t, minlength=h * w).astype(np.int32).reshape(h, w)
    tally.update(ao_points=int(valid.sum()), missed_points=int((~valid).sum()),
                 visible=int(visible.sum()))
    return window, sums, counts, texels.coverage, tally


def _unit(v):
    """Normalise rows of (N, 3); zero rows stay zero."""
    length = np.linalg.norm(v, axis=1, keepdims=True)
    return np.where(length > 0, v / np.maximum(length, 1e-300), 0.0)


def bake_ao_at_hits(hits, caster, *, samples=64, distance, seed=0, method="sobol", padding=16, offset=None,
                    threads=None):
    """AO map at the high-poly hit points of a projection (`baker.projection.project(..., hits=True)`).

    hits : project()'s result with hit_position, hit_normal, hit_valid, covered (H, W) maps; one hit per
           texel (supersample=1) puts every point exactly on the high-poly surface, so the AO rays
           leave the surface they start on (a mean of several hits could sit below a curved one).
    Texel (i, j) has id i W + j (see SEEDING); texels whose projection missed are filled from
    neighbours inside the UV islands, then ``padding`` rings outside. Returns (ao (H, W) float32,
    1 = unoccluded and outside the padded islands, metrics dict).
    """
    began = time.perf_counter()
    valid, covered = hits.hit_valid, hits.covered
    height, width = covered.shape
    rows, cols = np.nonzero(valid)
    embree_before = getattr(caster, "embree_seconds", 0.0)
    values = bake_ao(hits.hit_position[valid].astype(np.float64), hits.hit_normal[valid].astype(np.float64),
                     caster, samples=samples, distance=distance, seed=seed, texel_ids=rows * width + cols,
                     method=method, offset=offset, threads=threads)
    ao = np.ones((height, width), np.float32)
    ao[valid] = values
    ao, filled = dilate(ao, valid, pixels=None, within=covered)
    if padding:
        ao, filled = dilate(ao, filled, pixels=int(padding))
    ao = np.where(filled, ao, np.float32(1.0))
    wall = time.perf_counter() - began
    points = int(len(values))
    return ao, dict(samples=int(samples), method=method, seed=int(seed), distance=float(distance),
                    covered_texels=int(covered.sum()), ao_points=points,
                    missed_texels=int((covered & ~valid).sum()), ao_rays=points * int(samples),
                    occluded_fraction=float(1.0 - values.mean()) if points else 0.0,
                    embree_time_s=float(getattr(caster, "embree_seconds", 0.0) - embree_before), wall_s=wall,
                    rays_per_s=points * int(samples) / wall if wall > 0 else 0.0)
