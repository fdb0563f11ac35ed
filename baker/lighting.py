"""Light maps: the irradiance at surface points of a static scene, from suns, point, spot and rect
lights (Embree shadow rays), a sky, and light bounced off the scene's surfaces (path tracing with
their albedo). The array-level core of the ``type: lightmap`` job (baker.jobs.lightmap).

E (linear RGB, irradiance: W/m² per channel, not divided by pi) at a point x with unit shading
normal n; rays leave from x moved along the geometric normal by
baker.occlusion.self_intersection_offset (scale-aware, so large coordinates do not self-shadow):

  sun   (travel direction d, irradiance E_perp on a surface facing it, colour c, apparent diameter
        alpha): E = E_perp c mean_k (n.w_k)+ V(w_k), w_k uniform over the cone of half-angle alpha/2
        about -d (alpha = 0: the one direction -d);
  point (position p, intensity I per steradian, radius r): E = I c mean_k (n.w_k)+ V_k / |p_k - x|^2,
        p_k = p (r = 0) or points of the disc of radius r about p facing x (soft shadows);
  spot  a point light times the cone factor: 1 inside the half-angle cone (1 - blend) / 2, 0 outside
        cone / 2, smoothstep between (of the cosine of the angle to the spot's axis);
  rect  (centre, facing direction a, size w x h along the basis of a, radiance L): E = L c A mean_k
        (n.w_k)+ (a.-w_k)+ V_k / r_k^2 over stratified points of the rectangle (two_sided: |a.w_k|);
  sky and bounces: E_ind = pi mean_s L_in(w_s) over ``samples`` cosine-weighted rays; a ray that
        escapes sees the sky's radiance, one that hits y (with bounces >= 1) the Lambertian radiance
        rho(y) / pi (E_direct(y) + E_ind(y)), E_direct(y) by one sample of each light, E_ind(y) by one
        cosine ray, down to ``bounces`` levels (path tracing with next-event estimation).

Light samples are stratified (Owen-scrambled Sobol', baker.occlusion) and seeded per texel, a
bounce's rays per (texel, sample), so results are bit-identical whatever the thread count or chunk.

SEAMS. Two charts that meet in 3D should agree where they meet: ``seam_jumps`` measures the jump
across every atlas seam against the jump between neighbouring texels inside the charts, and
``blend_seams`` pulls both sides to their mean where the job's budget is exceeded.

LEAKS. A texel whose sample point lies inside other geometry (a ground texel under a box resting on
it) sees the back faces of that geometry: when more than LEAK_BACKFACE_SHARE of its hemisphere rays
hit back faces it is marked a leak (``leaked``), left out, and filled from its neighbours by the
job; the share of covered texels is the ``leak_fraction`` metric (Bakery's and Godot's
backface test). Where the other geometry is closed, libigl's winding number decides as well
(``inside_closed``): a point inside a closed object is a leak whatever its rays saw.
"""

from dataclasses import dataclass

import numba
import numpy as np
from llvmlite import ir as llvm_ir
from numba.core import cgutils
from numba.extending import intrinsic

from baker.conventions import orthonormal_basis
from baker.occlusion import (
    _mix64,
    _sample_table,
    mix64,
    point_keys,
    random_unit,
    self_intersection_offset,
    sobol_unit,
)
from baker.parallel import map_chunks
from baker.raycast import intersect_packets, occluded_packets, packet_buffer
from baker.shading import lerp, unit

# The per-ray kernels (_gather, _direct, _light_samples, _surfaces_into) compile with numpy's error
# model: a float division by zero gives inf / nan (which the job's nan_fraction counts) where
# Python's model checks every division and raises, and those checks kept the sample loops from
# becoming vector code.
LEAK_BACKFACE_SHARE = 0.5
DENOISE_MARGIN = 16  # texels of context around each chart for the denoiser
# a thread-pool task: 64-1024 texels, about RAYS_PER_CHUNK cosine rays (so that at high sample counts
# the tasks are many and the threads finish together); results do not depend on it
TEXELS_PER_CHUNK = 1024
RAYS_PER_CHUNK = 65536
RAYS_PER_BLOCK = 1024  # _gather's cosine rays in one block of points (the paths' rays fill packets across them)
F32 = np.float32


@dataclass
class Scene:
    """Every object in world space, concatenated.

    positions (V, 3), faces (F, 3), normals (V, 3) unit shading normals; albedo (F, 3) linear RGB per
    face, or with ``textures`` the face's object's texture sampled at its uv0 (V, 2); face_object (F,)
    the object each face belongs to; textures {object: (H, W, 3) linear RGB}; caster an
    EmbreeCaster over (positions, faces).
    """

    positions: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    albedo: np.ndarray
    face_object: np.ndarray
    caster: object
    uv0: np.ndarray | None = None
    textures: dict | None = None

    def __post_init__(self):
        self.positions = np.ascontiguousarray(self.positions, np.float64)
        self.faces = np.ascontiguousarray(self.faces, np.int64)
        self.normals = np.ascontiguousarray(self.normals, np.float64)
        self.albedo = np.ascontiguousarray(self.albedo, np.float64)
        self.face_object = np.ascontiguousarray(self.face_object, np.int64)
        corners = self.positions[self.faces]
        self.face_normals = unit(np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]))
        self.offset = self_intersection_offset(self.positions)
        # the textures as one flat table for the kernels: object -> (start, height, width), start -1: none
        self.texture_table = np.full((int(self.face_object.max(initial=0)) + 1, 3), -1, np.int64)
        pieces, start = [], 0
        for index, texture in sorted((self.textures or {}).items()):
            texture = np.asarray(texture, np.float64)[..., :3]
            self.texture_table[index] = start, texture.shape[0], texture.shape[1]
            pieces.append(texture.ravel())
            start += texture.size
        self.texels = np.concatenate(pieces) if pieces else np.zeros(1)
        self.uv = np.zeros((1, 2)) if self.uv0 is None else np.ascontiguousarray(self.uv0, np.float64)
        self.records = face_records(self.positions, self.faces, self.normals, self.face_normals, self.albedo,
                                    self.texture_table[self.face_object, 0] >= 0)

    def albedo_at(self, face, bary):
        """(N, 3) albedo at (face, barycentrics): the face's, or its object's texture at uv0."""
        return _albedos(self.geometry, np.asarray(face, np.int64), np.asarray(bary, np.float64))

    def surface(self, face, bary, towards):
        """Points, shading and geometric normals at (face, barycentrics (N, 2)), both normals
        turned to face ``towards`` (N, 3) (the side the ray came from)."""
        return _surfaces(self.geometry, np.asarray(face, np.int64), np.asarray(bary, np.float64),
                         np.asarray(towards, np.float64))

    @property
    def geometry(self):
        """What the kernels read of the scene, as one tuple."""
        return (self.records, self.faces, self.face_object, self.uv, self.texels, self.texture_table)


RECORD = 32  # float32 words per face record: two 64-byte cache lines


def face_records(positions, faces, normals, face_normals, albedo, textured):
    """What a hit reads of its face, in one place: (F, RECORD) float32, rows 128-byte aligned:
    the corners' positions (words 0-8), their shading normals (9-17), the unit face normal (18-20),
    the face's albedo (21-23) and 1 where its object's albedo is a texture (24; textured (F,) bool).
    A hit then loads two cache lines, not a line from each of seven arrays (the faces' vertex rows
    scatter across the vertex arrays on large meshes). float32 is what Embree traces the positions in."""
    raw = np.zeros(len(faces) * RECORD + 32, np.float32)
    skip = ((128 - raw.ctypes.data % 128) % 128) // 4  # a record is one 128-byte pair of lines, fetched together
    records = raw[skip:skip + len(faces) * RECORD].reshape(len(faces), RECORD)
    records[:, 0:9] = positions[faces].reshape(-1, 9)
    records[:, 9:18] = normals[faces].reshape(-1, 9)
    records[:, 18:21] = face_normals
    records[:, 21:24] = albedo
    records[:, 24] = textured
    return records


@intrinsic
def _prefetch(typingctx, address):
    """Ask the core to fetch the cache line at an address (an unsigned integer) ahead of its use:
    LLVM's prefetch (read, keep in all cache levels), which numba does not offer."""
    def codegen(context, builder, signature, args):
        i32 = llvm_ir.IntType(32)
        # named for a typed i8* (older LLVMs); newer ones read it as their opaque pointer, as they
        # do numba's own memset and memcpy
        function = cgutils.get_or_insert_function(builder.module, llvm_ir.FunctionType(
            llvm_ir.VoidType(), [cgutils.voidptr_t, i32, i32, i32]), "llvm.prefetch.p0i8")
        builder.call(function, [builder.inttoptr(args[0], cgutils.voidptr_t), i32(0), i32(3), i32(1)])
        return context.get_dummy_value()
    return numba.types.void(numba.types.uintp), codegen


@numba.njit(nogil=True, cache=True, error_model="numpy")
def _surfaces_into(geometry, face, b1, b2, towards, sign, count, point, shading, facing):
    """For samples m < count at (face[m], barycentrics b1[m], b2[m]): the point, unit shading
    normal and face normal, both normals flipped to the side of sign * towards[m] (the side the ray
    came from), into point, shading, facing (>= count, 3)."""
    r = geometry[0]  # indexed in two dimensions: a row view per hit would cost two reference counts
    for m in range(count):
        f, u, v = face[m], np.float64(b1[m]), np.float64(b2[m])
        w = 1.0 - u - v
        tx, ty, tz = sign * np.float64(towards[m, 0]), sign * np.float64(towards[m, 1]), sign * np.float64(towards[m, 2])
        flip = -1.0 if r[f, 18] * tx + r[f, 19] * ty + r[f, 20] * tz < 0 else 1.0
        for c in range(3):
            point[m, c] = w * np.float64(r[f, c]) + u * np.float64(r[f, 3 + c]) + v * np.float64(r[f, 6 + c])
            shading[m, c] = (w * np.float64(r[f, 9 + c]) + u * np.float64(r[f, 12 + c])
                             + v * np.float64(r[f, 15 + c])) * flip
            facing[m, c] = np.float64(r[f, 18 + c]) * flip
    for m in range(count):  # made unit in a loop of their own, which the compiler makes vector code
        sx, sy, sz = shading[m, 0], shading[m, 1], shading[m, 2]
        scale = 1.0 / max(np.sqrt(sx * sx + sy * sy + sz * sz), 1e-300)
        shading[m, 0], shading[m, 1], shading[m, 2] = sx * scale, sy * scale, sz * scale


@numba.njit(nogil=True, cache=True, inline="always")
def _prefetch_record(records_at, f):
    """Prefetch face f's record (its two cache lines) from face_records' data at records_at: a
    bounce hit's first read of it is otherwise a cache miss (the records of a scene's faces do not
    fit the core's cache), the slowest load of the light stage."""
    _prefetch(records_at + np.uint64(f) * np.uint64(4 * RECORD))
    _prefetch(records_at + np.uint64(f) * np.uint64(4 * RECORD) + np.uint64(64))


@numba.njit(nogil=True, cache=True)
def _albedos_into(geometry, face, b1, b2, count, out, index, row):
    """The albedo at samples m < count (as _surfaces_into) into out[index[m], row] (3,): the face's, or its
    object's texture (bilinear, clamp to edge, texel centres at +0.5, wrapped uv0) as
    baker.shading.sample_bilinear."""
    records, faces, face_object, uv, texels, table = geometry
    for m in range(count):
        f = face[m]
        if records[f, 24] == 0.0:  # the face's own albedo, in the record the hit has read already
            out[index[m], row, 0], out[index[m], row, 1], out[index[m], row, 2] = records[f, 21], records[f, 22], records[f, 23]
            continue
        start, height, width = table[face_object[f], 0], table[face_object[f], 1], table[face_object[f], 2]
        b1m, b2m = np.float64(b1[m]), np.float64(b2[m])
        v0, v1, v2 = faces[f, 0], faces[f, 1], faces[f, 2]
        u = (uv[v0, 0] + b1m * (uv[v1, 0] - uv[v0, 0]) + b2m * (uv[v2, 0] - uv[v0, 0])) % 1.0
        v = (uv[v0, 1] + b1m * (uv[v1, 1] - uv[v0, 1]) + b2m * (uv[v2, 1] - uv[v0, 1])) % 1.0
        out[index[m], row, 0], out[index[m], row, 1], out[index[m], row, 2] = _bilinear(texels, start, height, width, u, v)


@numba.njit(nogil=True, cache=True, inline="always")
def _bilinear(texels, start, height, width, u, v):
    """sample_bilinear of an (height, width, 3) image stored flat from ``start``, at one (u, v)."""
    x, y = u * width - 0.5, (1.0 - v) * height - 0.5
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = x - x0, y - y0
    xa, ya = min(max(np.int64(x0), 0), width - 1), min(max(np.int64(y0), 0), height - 1)
    xb, yb = min(max(np.int64(x0) + 1, 0), width - 1), min(max(np.int64(y0) + 1, 0), height - 1)
    a, b, c, d = start + (ya * width + xa) * 3, start + (ya * width + xb) * 3, start + (yb * width + xa) * 3, start + (yb * width + xb) * 3
    wa, wb, wc, wd = (1 - fx) * (1 - fy), fx * (1 - fy), (1 - fx) * fy, fx * fy
    return (wa * texels[a] + wb * texels[b] + wc * texels[c] + wd * texels[d],
            wa * texels[a + 1] + wb * texels[b + 1] + wc * texels[c + 1] + wd * texels[d + 1],
            wa * texels[a + 2] + wb * texels[b + 2] + wc * texels[c + 2] + wd * texels[d + 2])


@numba.njit(nogil=True, cache=True)
def _surfaces(geometry, face, bary, towards):
    """Scene.surface over N samples."""
    n = len(face)
    points, shading, facing = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3))
    _surfaces_into(geometry, face, bary[:, 0], bary[:, 1], towards, 1.0, n, points, shading, facing)
    return points, shading, facing


@numba.njit(nogil=True, cache=True)
def _albedos(geometry, face, bary):
    """Scene.albedo_at over N samples."""
    out = np.empty((len(face), 1, 3))
    _albedos_into(geometry, face, bary[:, 0], bary[:, 1], len(face), out, np.arange(len(face)), 0)
    return out[:, 0]


def irradiance(scene, points, normals, geometric, ids, lights, sky, *, bounces=1, samples=256, light_samples=16,
               seed=0, threads=None, progress=None):
    """Irradiance at T points: (E (T, 3) float64, leaked (T,) bool, rays cast).

    points, normals (shading, unit), geometric (unit, on the normal's side): (T, 3); ids (T,) int >= 0
    (a point's samples depend only on its id and ``seed``); lights: the job's light models (type,
    colour and their parameters, see the module docstring); sky: baker.lighting.Sky or None (black);
    samples may be 0 (direct light only).
    """
    points, normals, geometric = (np.ascontiguousarray(a, np.float64) for a in (points, normals, geometric))
    ids = np.ascontiguousarray(ids, np.int64)
    per_chunk = min(TEXELS_PER_CHUNK, max(64, RAYS_PER_CHUNK // max(samples, 1)))
    chunks = [slice(a, min(a + per_chunk, len(points))) for a in range(0, len(points), per_chunk)]
    energy = np.zeros((len(points), 3))
    leaked = np.zeros(len(points), bool)
    rays = 0
    caster = scene.caster
    light = _light_table(lights, light_samples)
    sky_kind, sky_color, sky_texels, sky_size, sky_turn, sky_intensity = _sky_table(sky)
    # the key of each bounce's rays: point_keys(seed * 7919 + depth, ray id) = mix64(id phi64 + base[depth])
    bases = _mix64(np.array([(seed * 7919 + depth) % (1 << 64) for depth in range(bounces + 1)], np.uint64))
    tables = (_sample_table("sobol", max(light_samples, 1)), _sample_table("sobol", max(samples, 1)))

    def work(chunk):
        keys = point_keys(seed, ids[chunk])
        e, leak, occluded, intersected = _gather(
            points[chunk], normals[chunk], geometric[chunk], keys, ids[chunk], scene.geometry, scene.offset, *light,
            tables[0], sky_kind, sky_color, sky_texels, sky_size, sky_turn, sky_intensity, samples, tables[1],
            bounces, bases, caster.occluded16, caster.intersect16, caster.scene)
        caster.count(occluded, "occluded")
        caster.count(intersected, "intersect")
        return chunk, e, leak, occluded + intersected

    for done, (chunk, e, leak, count) in enumerate(map_chunks(work, chunks, threads=threads), start=1):
        energy[chunk], leaked[chunk] = e, leak
        rays += count
        if progress is not None:
            progress(done, len(chunks))
    return energy, leaked, rays


SUN, POINT, SPOT, RECT = 0, 1, 2, 3


def _light_table(lights, light_samples):
    """The lights for the kernels: kinds (L,), params (L, 16) (``_light_sample``), colours (L, 3),
    samples (L,) (light_samples for a sized light, else 1) and key salts (L,) uint64."""
    kinds, params, counts = np.zeros(len(lights), np.int64), np.zeros((len(lights), 16)), np.ones(len(lights), np.int64)
    colors = np.array([light.color for light in lights], np.float64).reshape(-1, 3)
    salts = np.array([0x9E3779B97F4A7C15 * (index + 1) % (1 << 64) for index in range(len(lights))], np.uint64)
    for index, light in enumerate(lights):
        kinds[index], params[index], sized = _light_params(light)
        counts[index] = light_samples if sized else 1
    return kinds, params, colors, counts, salts


def _light_params(light):
    """A light as (kind, params (16,) float64, sized) for ``_light_sample`` (see the module docstring)."""
    p = np.zeros(16)
    if light.type == "sun":
        toward = -unit(np.asarray(light.direction, np.float64)[None])
        t, b = orthonormal_basis(toward)
        p[0:3], p[3], p[4], p[5:8], p[8:11] = toward[0], 1.0 - np.cos(np.radians(light.angle) / 2), light.irradiance, t[0], b[0]
        return SUN, p, light.angle > 0
    if light.type in ("point", "spot"):
        p[0:3], p[3], p[4] = light.position, light.radius, light.intensity
        if light.type == "spot":
            p[5:8] = unit(np.asarray(light.direction, np.float64)[None])[0]
            p[8], p[9] = np.cos(np.radians(light.cone) / 2), np.cos(np.radians(light.cone) * (1 - light.blend) / 2)
        return (SPOT if light.type == "spot" else POINT), p, light.radius > 0
    facing = unit(np.asarray(light.direction, np.float64)[None])
    t, b = orthonormal_basis(facing)
    p[0:3], (p[3], p[4]), p[5:8], p[8:11], p[11:14] = light.position, light.size, t[0], b[0], facing[0]
    p[14], p[15] = light.radiance, float(light.two_sided)
    return RECT, p, True


@numba.njit(nogil=True, cache=True, inline="always")
def _light_sample(kind, p, ox, oy, oz, a, c):
    """A sample (a, c) in [0, 1)^2 of one light (its params row as a 16-tuple) seen from (ox, oy, oz):
    the unit direction to it, its radiometric weight (irradiance on a surface facing it, before the
    cosine) and the distance (inf for a sun)."""
    distance = np.inf
    if kind == 0:  # a cone of directions about the sun
        cos_t = 1.0 - a * p[3]
        sin_t = np.sqrt(max(1.0 - cos_t * cos_t, 0.0))
        cp, sp = _sincos_turn(c)
        dx = cos_t * p[0] + sin_t * (cp * p[5] + sp * p[8])
        dy = cos_t * p[1] + sin_t * (cp * p[6] + sp * p[9])
        dz = cos_t * p[2] + sin_t * (cp * p[7] + sp * p[10])
        w = p[4]
    elif kind == 3:  # a point of the rectangle
        tx = p[0] + (a - 0.5) * p[3] * p[5] + (c - 0.5) * p[4] * p[8]
        ty = p[1] + (a - 0.5) * p[3] * p[6] + (c - 0.5) * p[4] * p[9]
        tz = p[2] + (a - 0.5) * p[3] * p[7] + (c - 0.5) * p[4] * p[10]
        dx, dy, dz = tx - ox, ty - oy, tz - oz
        distance = np.sqrt(dx * dx + dy * dy + dz * dz)
        dx, dy, dz = dx / distance, dy / distance, dz / distance
        emitted = -(dx * p[11] + dy * p[12] + dz * p[13])
        emitted = abs(emitted) if p[15] > 0 else max(emitted, 0.0)
        w = p[14] * p[3] * p[4] * emitted / (distance * distance)
    else:  # a point of the disc of the light's radius facing the origin
        cx, cy, cz = p[0] - ox, p[1] - oy, p[2] - oz
        length = np.sqrt(cx * cx + cy * cy + cz * cz)
        nx, ny, nz = cx / length, cy / length, cz / length
        sign = 1.0 if nz >= 0 else -1.0
        q = -1.0 / (sign + nz)
        e = nx * ny * q
        r = p[3] * np.sqrt(a)
        cp, sp = _sincos_turn(c)
        dx = cx + r * (cp * (1.0 + sign * nx * nx * q) + sp * e)
        dy = cy + r * (cp * sign * e + sp * (sign + ny * ny * q))
        dz = cz + r * (cp * -sign * nx + sp * -ny)
        distance = np.sqrt(dx * dx + dy * dy + dz * dz)
        dx, dy, dz = dx / distance, dy / distance, dz / distance
        w = p[4] / (distance * distance)
        if kind == 2:
            x = (-(dx * p[5] + dy * p[6] + dz * p[7]) - p[8]) / max(p[9] - p[8], 1e-12)
            x = min(max(x, 0.0), 1.0)
            w *= x * x * (3.0 - 2.0 * x)
    return dx, dy, dz, w, distance


@numba.njit(nogil=True, cache=True, inline="always")
def _sincos_turn(u):
    """(cos 2 pi u, sin 2 pi u) for u in [0, 1]: the quadrant, then Taylor polynomials on
    [-pi/4, pi/4] (error < 2e-9, below the float32 the directions are traced in), branch-free;
    libm's sincos was a tenth of the light stage."""
    t = 4.0 * u
    q = np.floor(t + 0.5)
    x = (t - q) * (np.pi / 2)
    x2 = x * x
    s = x * (1.0 + x2 * (-1.0 / 6.0 + x2 * (1.0 / 120.0 + x2 * (-1.0 / 5040.0 + x2 * (1.0 / 362880.0)))))
    c = 1.0 + x2 * (-0.5 + x2 * (1.0 / 24.0 + x2 * (-1.0 / 720.0 + x2 * (1.0 / 40320.0 + x2 * (-1.0 / 3628800.0)))))
    quadrant = np.int64(q) & 3
    swap = (quadrant & 1) == 1
    cos_v, sin_v = (s if swap else c), (c if swap else s)
    return (-cos_v if quadrant == 1 or quadrant == 2 else cos_v), (-sin_v if quadrant >= 2 else sin_v)


@numba.njit(nogil=True, cache=True, error_model="numpy")
def _light_samples(kind, p, inputs, n, offset, origins, directions, tfar, weight, start):
    """Samples s < n of one light (kind, its params as a 16-tuple) from inputs (8, >= n): the ray's
    origin (rows 0-2), the unit shading normal there (3-5) and the sample's point in [0, 1)^2 (6, 7);
    into column start + s of the shadow rays (origins, directions (3, ...) and tfar float32, as
    the packets read them; weight float64): ``_shadow_ray``'s ray and weight. A sample that casts
    nothing (weight < 0) gets tfar -1, which Embree skips as an inactive lane (its result reads as
    blocked). The loop is inlined once per kind with the kind a constant, so that its branches fold
    away and the compiler makes the loop vector code."""
    if kind == SUN:
        _light_sample_loop(SUN, p, inputs, n, offset, origins, directions, tfar, weight, start)
    elif kind == RECT:
        _light_sample_loop(RECT, p, inputs, n, offset, origins, directions, tfar, weight, start)
    else:
        _light_sample_loop(kind, p, inputs, n, offset, origins, directions, tfar, weight, start)


@numba.njit(nogil=True, cache=True, inline="always", error_model="numpy")
def _light_sample_loop(kind, p, inputs, n, offset, origins, directions, tfar, weight, start):
    """_light_samples' loop (the loop body takes and returns scalars only: a helper taking the
    arrays would count references to them on every sample)."""
    for s in range(n):
        t = np.uint64(start + s)
        ox, oy, oz = inputs[0, s], inputs[1, s], inputs[2, s]
        dx, dy, dz, w, end = _shadow_ray(kind, p, ox, oy, oz, inputs[3, s], inputs[4, s], inputs[5, s],
                                         inputs[6, s], inputs[7, s], offset)
        origins[0, t], origins[1, t], origins[2, t] = ox, oy, oz
        directions[0, t], directions[1, t], directions[2, t] = dx, dy, dz
        tfar[t], weight[t] = end if w >= 0.0 else -1.0, w


@numba.njit(nogil=True, cache=True, inline="always")
def _shadow_ray(kind, p, ox, oy, oz, nx, ny, nz, a, c, offset):
    """The shadow ray of a light's sample (a, c) from origin o with unit shading normal n: the unit
    direction to the light, the weight w (n.w) (-1 where the surface faces away or the light sends
    nothing) and the segment's end (short of the light; inf for a sun)."""
    dx, dy, dz, w, distance = _light_sample(kind, p, ox, oy, oz, a, c)
    facing = nx * dx + ny * dy + nz * dz
    weight = w * facing if facing > 0.0 and w > 0.0 else -1.0
    end = np.inf if distance == np.inf else max(distance * (1.0 - 1e-6) - offset, 0.0)
    return dx, dy, dz, weight, end


@numba.njit(nogil=True, cache=True, error_model="numpy")
def _direct(kinds, params, colors, counts, salts, table_u1, table_u2, keys, points, normals, geometric, count, offset,
            shadow, packet, rtc_occluded16, embree_scene, energy):
    """Direct irradiance of every light at points m < count (points, unit shading normals, geometric
    normals (>= count, 3), keys (>= count,)) into energy[m] (3,): counts[l] shadow rays of light l
    per point, its Sobol' points (the table's columns table_u1, table_u2) Owen-scrambled by
    key ^ salts[l] (float32, Embree's type; the segment ends short of the light), the rays of all
    the points traced together in packets. Returns the shadow rays cast (samples the surface faces
    and the light sends light to; the others cast nothing). shadow: scratch (origins, directions,
    tfar, weight, blocked of each sample; the samples' inputs (8, room)) with room for
    count * sum(counts) rays.

    The samples are made a light at a time (``_light_samples``, all the points' samples of the light
    in one vector loop, straight into the rays), traced, and summed point by point in (light,
    sample) order."""
    origins, directions, tfar, weight, blocked, inputs = shadow
    per_point = np.sum(counts)
    start = 0  # the light's first ray: its samples point by point
    for light in range(len(kinds)):
        p = (params[light, 0], params[light, 1], params[light, 2], params[light, 3], params[light, 4],
             params[light, 5], params[light, 6], params[light, 7], params[light, 8], params[light, 9],
             params[light, 10], params[light, 11], params[light, 12], params[light, 13], params[light, 14],
             params[light, 15])
        salt, samples = salts[light], counts[light]
        # the samples' inputs, in loops the compiler makes vector code: over the points where each
        # has one sample (a path's), else over each point's samples
        first_u1, first_u2 = table_u1[0], table_u2[0]  # loaded once: the loop's stores might alias them
        for m in range(count if samples == 1 else 0):
            k = keys[m] ^ salt
            inputs[6, m] = np.float64(sobol_unit(first_u1, k & np.uint64(0xFFFFFFFF)))
            inputs[7, m] = np.float64(sobol_unit(first_u2, k >> np.uint64(32)))
            for c in range(3):
                inputs[c, m] = points[m, c] + offset * geometric[m, c]
                inputs[3 + c, m] = normals[m, c]
        for m in range(count if samples > 1 else 0):
            k = keys[m] ^ salt
            low, high = k & np.uint64(0xFFFFFFFF), k >> np.uint64(32)
            row = m * samples
            for j in range(samples):
                s = np.uint64(row + j)
                inputs[6, s] = np.float64(sobol_unit(table_u1[j], low))
                inputs[7, s] = np.float64(sobol_unit(table_u2[j], high))
            ox, oy, oz = (points[m, 0] + offset * geometric[m, 0], points[m, 1] + offset * geometric[m, 1],
                          points[m, 2] + offset * geometric[m, 2])
            nx, ny, nz = normals[m, 0], normals[m, 1], normals[m, 2]
            for j in range(samples):
                s = np.uint64(row + j)
                inputs[0, s], inputs[1, s], inputs[2, s] = ox, oy, oz
                inputs[3, s], inputs[4, s], inputs[5, s] = nx, ny, nz
        _light_samples(kinds[light], p, inputs, count * samples, offset, origins, directions, tfar, weight, start)
        start += count * samples
    # every sample goes to Embree in its light's run (a point's samples of a light are consecutive
    # rays from one origin, a path's one per light are runs of the same light); the ones that cast
    # nothing are inactive lanes, so no pass packs the rays that are cast
    rays = count * per_point
    occluded_packets(rtc_occluded16, embree_scene, packet, origins, directions, tfar, rays, blocked)
    n = 0
    for t in range(rays):  # the rays cast (vector code)
        n += weight[t] >= 0.0
    for m in range(count):
        er, eg, eb = 0.0, 0.0, 0.0
        start = 0
        for light in range(len(kinds)):
            samples = counts[light]
            seen = 0.0
            row = start + m * samples
            for j in range(samples):
                t = np.uint64(row + j)
                if weight[t] >= 0.0 and not blocked[t]:
                    seen += weight[t]
            if samples > 1:  # x / 1 is x: a path's one sample of each light needs no division
                seen /= samples
            er += colors[light, 0] * seen
            eg += colors[light, 1] * seen
            eb += colors[light, 2] * seen
            start += count * samples
        energy[m, 0], energy[m, 1], energy[m, 2] = er, eg, eb
    return n


@numba.njit(nogil=True, cache=True, inline="always")
def _frame(nx, ny, nz):
    """The tangent and bitangent (6 floats) of baker.conventions.orthonormal_basis (Duff et al.)
    about a unit normal."""
    sign = 1.0 if nz >= 0 else -1.0
    a = -1.0 / (sign + nz)
    c = nx * ny * a
    return 1.0 + sign * nx * nx * a, sign * c, -sign * nx, c, sign + ny * ny * a, -ny


@numba.njit(nogil=True, cache=True, inline="always")
def _cosine_in_frame(tx, ty, tz, bx, by, bz, nx, ny, nz, u1, u2):
    """The cosine-weighted direction of (u1, u2) float32 in the frame (t, b, n), float32 (Embree's type)."""
    r = np.sqrt(u1)
    cos_phi, sin_phi = _sincos_turn(np.float64(u2))
    x, y, z = r * cos_phi, r * sin_phi, np.sqrt(max(1.0 - u1, 0.0))
    return (np.float32(x * tx + y * bx + z * nx), np.float32(x * ty + y * by + z * ny),
            np.float32(x * tz + y * bz + z * nz))


@numba.njit(nogil=True, cache=True)
def _sky_radiance(kind, color, texels, size, turn, intensity, dx, dy, dz):
    """The sky's radiance (3-tuple) towards a direction: black (kind 0), ``color`` (1), or the
    equirect image (2) turned by ``turn`` (3, 3) (as Sky.radiance)."""
    if kind == 0:
        return 0.0, 0.0, 0.0
    if kind == 1:
        return color[0], color[1], color[2]
    x = dx * turn[0, 0] + dy * turn[1, 0] + dz * turn[2, 0]
    y = dx * turn[0, 1] + dy * turn[1, 1] + dz * turn[2, 1]
    z = dx * turn[0, 2] + dy * turn[1, 2] + dz * turn[2, 2]
    length = max(np.sqrt(x * x + y * y + z * z), 1e-300)
    x, y, z = x / length, y / length, z / length
    u = (np.pi + np.arctan2(x, z)) / (2.0 * np.pi)
    v = np.arccos(min(max(y, -1.0), 1.0)) / np.pi
    r, g, b = _bilinear(texels, 0, size[0], size[1], u % 1.0, 1.0 - v)
    return intensity * r, intensity * g, intensity * b


def _sky_table(sky):
    """The sky for the kernels: (kind, colour (3,), texels (flat), size (2,), turn (3, 3), intensity)."""
    if sky is None:
        return 0, np.zeros(3), np.zeros(1), np.ones(2, np.int64), np.eye(3), 1.0
    if sky.image is None:
        return 1, np.asarray(sky.color, np.float64), np.zeros(1), np.ones(2, np.int64), np.eye(3), 1.0
    angle = np.radians(sky.rotate)
    c, s = np.cos(angle), np.sin(angle)
    image = np.ascontiguousarray(np.asarray(sky.image, np.float64)[..., :3])
    return (2, np.zeros(3), image.ravel(), np.array(image.shape[:2], np.int64),
            np.array([[c, 0, -s], [0, 1, 0], [s, 0, c]]), float(sky.intensity))


@numba.njit(nogil=True, cache=True, error_model="numpy")
def _gather(points, normals, geometric, keys, ids, geometry, offset, kinds, params, colors, counts, salts, light_table,
            sky_kind, sky_color, sky_texels, sky_size, sky_turn, sky_intensity, samples, table, bounces, bases,
            rtc_occluded16, rtc_intersect16, embree_scene):
    """The irradiance of P points (the module docstring's estimators): direct light (``_direct``),
    then ``samples`` cosine rays per point (Sobol', scrambled by the point's key); an escaped ray
    sees the sky, one that hits a surface (with bounces >= 1) the surface's Lambertian radiance, by
    a path of up to ``bounces`` levels: at each, one sample of each light and one cosine ray onwards
    (random, keyed by the ray's id and the level). The points go in blocks of about RAYS_PER_BLOCK
    cosine rays, and a block's rays go to Embree together, in packets: its points' shadow rays,
    their cosine rays, then level by level the paths' shadow and onward rays. So the packets are
    full and each step is one call (and one long loop) per block, not one per point. Each point's
    and each path's sums are made in the order of a point traced alone, so the result does not
    depend on the blocks or the packets. Returns E (P, 3), leak flags (P,) (share of rays hitting
    back faces over LEAK_BACKFACE_SHARE), and the shadow and closest-hit rays cast."""
    count = len(points)
    energy = np.zeros((count, 3))
    leaked = np.zeros(count, np.bool_)
    records_at = geometry[0].ctypes.data
    packet = packet_buffer()
    # a block's cosine rays about RAYS_PER_BLOCK, its points' shadow rays at most 4x that (many light samples)
    block = max(min(RAYS_PER_BLOCK // max(samples, 1), 4 * RAYS_PER_BLOCK // max(np.sum(counts), 1)), 1)
    width = block * max(samples, 1)
    room = max(block * np.sum(counts), width * len(kinds), 1)
    shadow = (np.empty((3, room), np.float32), np.empty((3, room), np.float32), np.empty(room, np.float32),
              np.empty(room), np.empty(room, np.bool_), np.empty((8, room)))
    # a block's rays (by point-major sample g = point * samples + sample), and its live paths (by
    # slot): the path's number k (the block's first hits in order, so a point's paths are
    # consecutive and in sample order; its levels' sums are kept by k), the ray that reached its
    # current hit (direction, face, barycentrics), the surface there, its key
    origins, directions = np.empty((3, width), np.float32), np.empty((3, width), np.float32)
    u1s, u2s = np.empty(width, np.float32), np.empty(width, np.float32)  # the block's Sobol' points
    table_u1, table_u2 = np.ascontiguousarray(table[:, 0]), np.ascontiguousarray(table[:, 1])
    light_u1, light_u2 = np.ascontiguousarray(light_table[:, 0]), np.ascontiguousarray(light_table[:, 1])
    tfar = np.full(width, np.inf, np.float32)
    face, b1, b2 = np.empty(width, np.int64), np.empty(width, np.float32), np.empty(width, np.float32)
    back = np.empty(width, np.bool_)
    path, path_id = np.empty(width, np.int64), np.empty(width, np.uint64)
    path_direction = np.empty((width, 3), np.float32)
    path_face, path_b1, path_b2 = np.empty(width, np.int64), np.empty(width, np.float32), np.empty(width, np.float32)
    at, shading, side = np.empty((width, 3)), np.empty((width, 3)), np.empty((width, 3))
    path_keys, lit = np.empty(width, np.uint64), np.empty((width, 3))
    levels = np.empty(width, np.int64)
    level_energy = np.empty((width, max(bounces, 1), 3))
    level_albedo = np.empty((width, max(bounces, 1), 3))
    one_each = np.ones_like(counts)  # a bounce samples each light once
    direct, sky_sum = np.empty((block, 3)), np.empty((block, 3))
    escaped, backfacing = np.empty(block, np.int64), np.empty(block, np.int64)
    started, first_path = np.empty(block, np.int64), np.empty(block, np.int64)
    occluded, intersected = 0, 0
    for first in range(0, count, block):
        n_points = min(block, count - first)
        last = first + n_points
        occluded += _direct(kinds, params, colors, counts, salts, light_u1, light_u2, keys[first:last],
                            points[first:last], normals[first:last], geometric[first:last], n_points, offset, shadow,
                            packet, rtc_occluded16, embree_scene, direct)
        if samples == 0:
            for t in range(n_points):
                for c in range(3):
                    energy[first + t, c] = direct[t, c]
            continue
        for t in range(n_points):
            i = first + t
            ox, oy, oz = (np.float32(points[i, 0] + offset * geometric[i, 0]),
                          np.float32(points[i, 1] + offset * geometric[i, 1]),
                          np.float32(points[i, 2] + offset * geometric[i, 2]))
            nx, ny, nz = normals[i, 0], normals[i, 1], normals[i, 2]
            tx, ty, tz, bx, by, bz = _frame(nx, ny, nz)
            low, high = keys[i] & np.uint64(0xFFFFFFFF), keys[i] >> np.uint64(32)
            row = t * samples
            # two plain loops over contiguous rows, which the compiler turns into vector code (one
            # loop doing both, or rays as (N, 3) rows, is scalar and 8x slower); the index unsigned,
            # which spares numba's negative-index wrap (that would keep the loops scalar)
            for j in range(samples):
                g = np.uint64(row + j)
                u1s[g], u2s[g] = sobol_unit(table_u1[j], low), sobol_unit(table_u2[j], high)
            for j in range(samples):
                g = np.uint64(row + j)
                origins[0, g], origins[1, g], origins[2, g] = ox, oy, oz
                directions[0, g], directions[1, g], directions[2, g] = _cosine_in_frame(
                    tx, ty, tz, bx, by, bz, nx, ny, nz, u1s[g], u2s[g])
        rays = n_points * samples
        intersect_packets(rtc_intersect16, embree_scene, packet, origins, directions, tfar, rays, face, b1, b2, back)
        intersected += rays
        live = 0
        for t in range(n_points):
            row = t * samples
            sky_r, sky_g, sky_b = 0.0, 0.0, 0.0
            escaped_t, backfacing_t, started_t = 0, 0, live
            for j in range(samples):  # counts over the point's rays (vector code; a miss is never a back face)
                g = np.uint64(row + j)
                escaped_t += face[g] < 0
                backfacing_t += back[g]
            if sky_kind == 2:  # the image's radiance towards each escaped ray, in sample order
                for j in range(samples):
                    g = np.uint64(row + j)
                    if face[g] < 0:
                        r, gr, b = _sky_radiance(sky_kind, sky_color, sky_texels, sky_size, sky_turn, sky_intensity,
                                                 np.float64(directions[0, g]), np.float64(directions[1, g]),
                                                 np.float64(directions[2, g]))
                        sky_r += r
                        sky_g += gr
                        sky_b += b
            for j in range(samples if bounces > 0 else 0):  # the hits start paths, in sample order
                g = np.uint64(row + j)
                f = face[g]
                if f >= 0:
                    _prefetch_record(records_at, f)
                    path[live], levels[live] = live, 0
                    path_face[live], path_b1[live], path_b2[live] = f, b1[g], b2[g]
                    path_id[live] = np.uint64(ids[first + t] * samples + j) * np.uint64(0x9E3779B97F4A7C15)
                    path_direction[live, 0], path_direction[live, 1] = directions[0, g], directions[1, g]
                    path_direction[live, 2] = directions[2, g]
                    live += 1
            sky_sum[t, 0], sky_sum[t, 1], sky_sum[t, 2] = sky_r, sky_g, sky_b
            escaped[t], backfacing[t], started[t], first_path[t] = escaped_t, backfacing_t, live - started_t, started_t
        # the paths from the hits, level k at depth bounces - k, all of the block's paths a level at a time
        for level in range(bounces):
            if live == 0:
                break
            depth = bounces - level
            _surfaces_into(geometry, path_face, path_b1, path_b2, path_direction, -1.0, live, at, shading, side)
            for q in range(live):
                path_keys[q] = mix64(path_id[q] + bases[depth])
            _albedos_into(geometry, path_face, path_b1, path_b2, live, level_albedo, path, level)
            occluded += _direct(kinds, params, colors, one_each, salts, light_u1, light_u2, path_keys, at, shading,
                                side, live, offset, shadow, packet, rtc_occluded16, embree_scene, lit)
            for q in range(live):  # as the points' own rays: plain loops, vector code
                u1s[q], u2s[q] = random_unit(path_keys[q])
            for q in range(live):
                origins[0, q], origins[1, q], origins[2, q] = (np.float32(at[q, 0] + offset * side[q, 0]),
                                                               np.float32(at[q, 1] + offset * side[q, 1]),
                                                               np.float32(at[q, 2] + offset * side[q, 2]))
                nx, ny, nz = shading[q, 0], shading[q, 1], shading[q, 2]
                tx, ty, tz, bx, by, bz = _frame(nx, ny, nz)
                directions[0, q], directions[1, q], directions[2, q] = _cosine_in_frame(
                    tx, ty, tz, bx, by, bz, nx, ny, nz, u1s[q], u2s[q])
            if depth > 1:
                intersect_packets(rtc_intersect16, embree_scene, packet, origins, directions, tfar, live, face, b1, b2,
                                  back)
                intersected += live
            else:  # the last level's rays only see the sky or not: Embree's any-hit query, cheaper than the closest
                occluded_packets(rtc_occluded16, embree_scene, packet, origins, directions, tfar, live, back)
                occluded += live
                for q in range(live):
                    face[q] = 0 if back[q] else -1
            onward = 0
            for q in range(live):
                k = path[q]
                lr, lg, lb = lit[q, 0], lit[q, 1], lit[q, 2]
                levels[k] += 1
                if face[q] < 0 and sky_kind != 0:
                    if sky_kind == 1:
                        r, gr, b = sky_color[0], sky_color[1], sky_color[2]
                    else:
                        r, gr, b = _sky_radiance(sky_kind, sky_color, sky_texels, sky_size, sky_turn, sky_intensity,
                                                 np.float64(directions[0, q]), np.float64(directions[1, q]),
                                                 np.float64(directions[2, q]))
                    lr += np.pi * r
                    lg += np.pi * gr
                    lb += np.pi * b
                level_energy[k, level, 0], level_energy[k, level, 1], level_energy[k, level, 2] = lr, lg, lb
                if face[q] >= 0 and depth > 1:  # the path goes on: keep it, in order
                    _prefetch_record(records_at, face[q])
                    path[onward], path_id[onward] = k, path_id[q]
                    path_face[onward], path_b1[onward], path_b2[onward] = face[q], b1[q], b2[q]
                    path_direction[onward, 0] = directions[0, q]
                    path_direction[onward, 1] = directions[1, q]
                    path_direction[onward, 2] = directions[2, q]
                    onward += 1
            live = onward
        for t in range(n_points):
            bounced_r, bounced_g, bounced_b = 0.0, 0.0, 0.0
            # the point's paths in sample order (its other rays add 0), each folded from its deepest level
            for k in range(first_path[t], first_path[t] + started[t]):
                deepest = levels[k] - 1
                rr, rg, rb = 0.0, 0.0, 0.0
                for level in range(deepest, -1, -1):  # each level adds the one below it
                    er, eg, eb = level_energy[k, level, 0], level_energy[k, level, 1], level_energy[k, level, 2]
                    if level < deepest:
                        er += np.pi * rr
                        eg += np.pi * rg
                        eb += np.pi * rb
                    rr = level_albedo[k, level, 0] / np.pi * er
                    rg = level_albedo[k, level, 1] / np.pi * eg
                    rb = level_albedo[k, level, 2] / np.pi * eb
                bounced_r += rr
                bounced_g += rg
                bounced_b += rb
            for c in range(3):
                total = 0.0
                if sky_kind == 1:
                    total += escaped[t] * sky_color[c]
                elif sky_kind == 2:
                    total += sky_sum[t, c]
                if bounces > 0:
                    total += (bounced_r, bounced_g, bounced_b)[c]
                energy[first + t, c] = direct[t, c] + np.pi * total / samples
            leaked[first + t] = backfacing[t] / samples > LEAK_BACKFACE_SHARE
    return energy, leaked, occluded, intersected


def inside_closed(scene, points, geometric, owner):
    """(P,) bool: the points (moved off their surface by the ray offset) that lie inside another
    object of the scene that is closed (every edge shared by exactly two faces): libigl's fast
    winding number over that object > 0.5. owner (P,): the object each point lies on."""
    import igl  # the winding number's native code: only when a light map asks

    from baker.mesh import interior_edges, weld_index

    origins = points + scene.offset * geometric
    inside = np.zeros(len(points), bool)
    welded = weld_index(scene.positions)
    for k in np.unique(scene.face_object):  # a loop over the scene's objects
        faces = scene.faces[scene.face_object == k]
        others = owner != k
        if not others.any() or 2 * len(interior_edges(welded[faces])[0]) != 3 * len(faces):
            continue  # open: the backface test alone decides
        winding = igl.fast_winding_number(scene.positions, np.ascontiguousarray(faces, np.int64), origins[others])
        inside[np.flatnonzero(others)[winding > 0.5]] = True
    return inside


def seam_jumps(image, positions, faces, uv, *, points_per_edge=8):
    """How much a light map jumps across its atlas seams (edges two charts share in 3D), relative
    to how much it changes between neighbouring texels inside the charts: {seam_p95 = p95 of the
    luminance jump across the seams (half a texel inside each side) / p95 of the jump between
    points half and one and a half texels inside, seam_edges}, and the seam points' texels on each
    side (rows, cols) for ``blend_seams``. ~1 for a seamless map; a seam shows from ~2."""
    from baker.envmap.irradiance import LUMINANCE
    from baker.shading import sample_bilinear
    from baker.texels import seam_edges, seam_points

    height, width = image.shape[:2]
    sides = seam_edges(positions, faces, uv)
    if not len(sides[0]):
        return {"seam_p95": 0.0, "seam_edges": 0}, None
    near_a, near_b, far_a, far_b = (seam_points(faces, uv, corners, height, width, points_per_edge=points_per_edge,
                                                inset=inset) for inset in (0.5, 1.5) for corners in sides)

    def at(side):
        face, bary = side
        where = lerp(uv, faces, face, bary[:, 1:])
        return sample_bilinear(image, where) @ np.asarray(LUMINANCE), where

    (ya, uva), (yb, uvb) = at(near_a), at(near_b)
    inside = np.concatenate([np.abs(ya - at(far_a)[0]), np.abs(yb - at(far_b)[0])])
    across = np.abs(ya - yb)
    scale = max(float(np.percentile(inside, 95)), 1e-6 * float(np.abs(image).mean()), 1e-30)
    texels = [(np.clip(((1 - q[:, 1]) * height).astype(np.int64), 0, height - 1),
               np.clip((q[:, 0] * width).astype(np.int64), 0, width - 1)) for q in (uva, uvb)]
    return {"seam_p95": float(np.percentile(across, 95) / scale), "seam_edges": int(len(sides[0]))}, texels


def blend_seams(image, covered, texels):
    """Both sides' texels at every seam point set to the mean of the two sides (each texel the
    mean over its seam points): (H, W, 3) -> (H, W, 3); ``texels`` from ``seam_jumps``."""
    (rows_a, cols_a), (rows_b, cols_b) = texels
    values = 0.5 * (image[rows_a, cols_a] + image[rows_b, cols_b])
    rows, cols = np.concatenate([rows_a, rows_b]), np.concatenate([cols_a, cols_b])
    keep = covered[rows, cols]
    flat = rows[keep] * image.shape[1] + cols[keep]
    values = np.concatenate([values, values])[keep]
    count = np.bincount(flat, minlength=covered.size)
    total = np.stack([np.bincount(flat, weights=values[:, c], minlength=covered.size) for c in range(3)], axis=1)
    out = image.reshape(-1, 3).copy()
    touched = count > 0
    out[touched] = total[touched] / count[touched, None]
    return out.reshape(image.shape)


def denoise(energy, covered, charts, *, margin=DENOISE_MARGIN):
    """Intel Open Image Denoise's light-map filter (RTLightmap: HDR irradiance, no guides) chart by
    chart: (H, W, 3) -> (H, W, 3) with only the covered texels changed. Each chart is filtered in its
    bounding box grown by ``margin`` texels, every texel of the box outside the chart holding the
    chart's nearest texel, so no chart sees another that is only its neighbour in the atlas; charts
    that meet in 3D agree afterwards through ``blend_seams``. charts (H, W) int: each texel's chart
    (``chart_labels``), -1 outside every chart."""
    import pyoidn  # 90 MB of native code: only loaded when asked for
    from scipy import ndimage

    out = energy.copy()
    height, width = covered.shape
    for k, box in enumerate(ndimage.find_objects(charts + 1)):  # a loop over the charts
        if box is None:
            continue
        rows = slice(max(box[0].start - margin, 0), min(box[0].stop + margin, height))
        cols = slice(max(box[1].start - margin, 0), min(box[1].stop + margin, width))
        mine = (charts[rows, cols] == k) & covered[rows, cols]
        if not mine.any():
            continue
        nearest = ndimage.distance_transform_edt(~mine, return_distances=False, return_indices=True)
        crop = np.ascontiguousarray(energy[rows, cols][nearest[0], nearest[1]], np.float32)
        filtered = np.asarray(pyoidn.denoise(crop, filter_type="RTLightmap", quality="high"), np.float64)
        out[rows, cols][mine] = filtered[mine]
    return out


def chart_labels(faces, face):
    """(H, W) int chart of each texel of an xatlas layout (charts own their vertices, so a chart is a
    connected set of faces sharing vertices), -1 where ``face`` (H, W) is -1."""
    from baker.mesh import connected_components

    faces = np.asarray(faces, np.int64)
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]]])
    _, vertex_chart = connected_components(int(faces.max(initial=-1)) + 1, edges[:, 0], edges[:, 1])
    return np.where(face >= 0, vertex_chart[faces[np.maximum(face, 0), 0]], -1)


@dataclass
class Sky:
    """The sky's radiance L(w): a constant ``color``, or an equirect HDRI (baker's envmap convention:
    +Y up, +Z at the image centre) times ``intensity``, turned ``rotate`` degrees about +Y; looked up
    by the light kernel (``_sky_table``, ``_sky_radiance``)."""

    color: tuple | None = None
    image: np.ndarray | None = None
    intensity: float = 1.0
    rotate: float = 0.0
