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
from baker.raycast import intersect1, occluded1, ray_buffer
from baker.shading import lerp, unit

LEAK_BACKFACE_SHARE = 0.5
DENOISE_MARGIN = 16  # texels of context around each chart for the denoiser
TEXELS_PER_CHUNK = 1024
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
        return (self.positions, self.faces, self.normals, self.face_normals, self.albedo, self.face_object, self.uv,
                self.texels, self.texture_table)


@numba.njit(nogil=True, cache=True)
def _surface_at(geometry, f, b1, b2, tx, ty, tz):
    """The point, unit shading normal and face normal at (face f, barycentrics b1, b2), both normals
    flipped to the (tx, ty, tz) side: three 3-tuples."""
    positions, faces, normals, face_normals = geometry[0], geometry[1], geometry[2], geometry[3]
    v0, v1, v2 = faces[f, 0], faces[f, 1], faces[f, 2]
    flip = -1.0 if face_normals[f, 0] * tx + face_normals[f, 1] * ty + face_normals[f, 2] * tz < 0 else 1.0
    px = positions[v0, 0] + b1 * (positions[v1, 0] - positions[v0, 0]) + b2 * (positions[v2, 0] - positions[v0, 0])
    py = positions[v0, 1] + b1 * (positions[v1, 1] - positions[v0, 1]) + b2 * (positions[v2, 1] - positions[v0, 1])
    pz = positions[v0, 2] + b1 * (positions[v1, 2] - positions[v0, 2]) + b2 * (positions[v2, 2] - positions[v0, 2])
    sx = normals[v0, 0] + b1 * (normals[v1, 0] - normals[v0, 0]) + b2 * (normals[v2, 0] - normals[v0, 0])
    sy = normals[v0, 1] + b1 * (normals[v1, 1] - normals[v0, 1]) + b2 * (normals[v2, 1] - normals[v0, 1])
    sz = normals[v0, 2] + b1 * (normals[v1, 2] - normals[v0, 2]) + b2 * (normals[v2, 2] - normals[v0, 2])
    scale = flip / max(np.sqrt(sx * sx + sy * sy + sz * sz), 1e-300)
    return ((px, py, pz), (sx * scale, sy * scale, sz * scale),
            (face_normals[f, 0] * flip, face_normals[f, 1] * flip, face_normals[f, 2] * flip))


@numba.njit(nogil=True, cache=True)
def _albedo_at(geometry, f, b1, b2):
    """The albedo (3-tuple) at (face f, barycentrics): the face's, or its object's texture
    (bilinear, clamp to edge, texel centres at +0.5, wrapped uv0) as baker.shading.sample_bilinear."""
    faces, albedo, face_object, uv, texels, table = geometry[1], geometry[4], geometry[5], geometry[6], geometry[7], geometry[8]
    start, height, width = table[face_object[f], 0], table[face_object[f], 1], table[face_object[f], 2]
    if start < 0:
        return albedo[f, 0], albedo[f, 1], albedo[f, 2]
    v0, v1, v2 = faces[f, 0], faces[f, 1], faces[f, 2]
    u = (uv[v0, 0] + b1 * (uv[v1, 0] - uv[v0, 0]) + b2 * (uv[v2, 0] - uv[v0, 0])) % 1.0
    v = (uv[v0, 1] + b1 * (uv[v1, 1] - uv[v0, 1]) + b2 * (uv[v2, 1] - uv[v0, 1])) % 1.0
    return _bilinear(texels, start, height, width, u, v)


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
    points, shading, geometric = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3))
    for i in range(n):
        p, s, g = _surface_at(geometry, face[i], bary[i, 0], bary[i, 1], towards[i, 0], towards[i, 1], towards[i, 2])
        points[i, 0], points[i, 1], points[i, 2] = p
        shading[i, 0], shading[i, 1], shading[i, 2] = s
        geometric[i, 0], geometric[i, 1], geometric[i, 2] = g
    return points, shading, geometric


@numba.njit(nogil=True, cache=True)
def _albedos(geometry, face, bary):
    """Scene.albedo_at over N samples."""
    out = np.empty((len(face), 3))
    for i in range(len(face)):
        out[i, 0], out[i, 1], out[i, 2] = _albedo_at(geometry, face[i], bary[i, 0], bary[i, 1])
    return out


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
    chunks = [slice(a, min(a + TEXELS_PER_CHUNK, len(points))) for a in range(0, len(points), TEXELS_PER_CHUNK)]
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
            bounces, bases, caster.occluded1, caster.intersect1, caster.scene)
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
    """A sample (a, c) in [0, 1)^2 of one light seen from (ox, oy, oz): the unit direction to it,
    its radiometric weight (irradiance on a surface facing it, before the cosine) and the
    distance (inf for a sun)."""
    distance = np.inf
    if kind == 0:  # a cone of directions about the sun
        cos_t = 1.0 - a * p[3]
        sin_t = np.sqrt(max(1.0 - cos_t * cos_t, 0.0))
        cp, sp = np.cos(2.0 * np.pi * c), np.sin(2.0 * np.pi * c)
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
        cp, sp = np.cos(2.0 * np.pi * c), np.sin(2.0 * np.pi * c)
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


@numba.njit(nogil=True, cache=True)
def _direct(kinds, params, colors, counts, salts, table, key, point, normal, geometric, offset, ray, rtc_occluded1,
            embree_scene):
    """Direct irradiance (3-tuple) of every light at one point: counts[l] shadow rays of light l,
    its Sobol' points Owen-scrambled by key ^ salts[l], each traced as it is made (float32, Embree's
    type; the segment ends short of the light); and the number of shadow rays cast (samples the
    surface faces and the light sends light to; the others cast nothing)."""
    ox, oy, oz = point[0] + offset * geometric[0], point[1] + offset * geometric[1], point[2] + offset * geometric[2]
    er, eg, eb = 0.0, 0.0, 0.0
    cast = 0
    for light in range(len(kinds)):
        k = key ^ salts[light]
        low, high = k & np.uint64(0xFFFFFFFF), k >> np.uint64(32)
        seen = 0.0
        for j in range(counts[light]):
            a, c = np.float64(sobol_unit(table[j, 0], low)), np.float64(sobol_unit(table[j, 1], high))
            dx, dy, dz, w, distance = _light_sample(kinds[light], params[light], ox, oy, oz, a, c)
            facing = normal[0] * dx + normal[1] * dy + normal[2] * dz
            if facing <= 0.0 or w <= 0.0:
                continue
            tfar = np.inf if distance == np.inf else max(distance * (1.0 - 1e-6) - offset, 0.0)
            cast += 1
            if not occluded1(rtc_occluded1, embree_scene, ray, ox, oy, oz, dx, dy, dz, 0.0, tfar):
                seen += w * facing
        seen /= counts[light]
        er += colors[light, 0] * seen
        eg += colors[light, 1] * seen
        eb += colors[light, 2] * seen
    return (er, eg, eb), cast


@numba.njit(nogil=True, cache=True, inline="always")
def _cosine_direction(normal, u1, u2):
    """The cosine-weighted direction of (u1, u2) float32 about a unit normal, float32 (Embree's type);
    the frame is baker.conventions.orthonormal_basis's (Duff et al.)."""
    nx, ny, nz = normal[0], normal[1], normal[2]
    sign = 1.0 if nz >= 0 else -1.0
    a = -1.0 / (sign + nz)
    c = nx * ny * a
    tx, ty, tz = 1.0 + sign * nx * nx * a, sign * c, -sign * nx
    bx, by, bz = c, sign + ny * ny * a, -ny
    r = np.sqrt(u1)
    phi = 2.0 * np.pi * u2
    x, y, z = r * np.cos(phi), r * np.sin(phi), np.sqrt(max(1.0 - u1, 0.0))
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


@numba.njit(nogil=True, cache=True)
def _gather(points, normals, geometric, keys, ids, geometry, offset, kinds, params, colors, counts, salts, light_table,
            sky_kind, sky_color, sky_texels, sky_size, sky_turn, sky_intensity, samples, table, bounces, bases,
            rtc_occluded1, rtc_intersect1, embree_scene):
    """The irradiance of P points, every ray traced as it is made (the module docstring's
    estimators): direct light (``_direct``), then ``samples`` cosine rays per point (Sobol',
    scrambled by the point's key); an escaped ray sees the sky, one that hits a surface (with
    bounces >= 1) the surface's Lambertian radiance, by a path of up to ``bounces`` levels: at each,
    one sample of each light and one cosine ray onwards (random, keyed by the ray's id and the
    level). Returns E (P, 3), leak flags (P,) (share of rays hitting back faces over
    LEAK_BACKFACE_SHARE), and the shadow and closest-hit rays cast."""
    face_normals = geometry[3]
    count = len(points)
    energy = np.zeros((count, 3))
    leaked = np.zeros(count, np.bool_)
    ray = ray_buffer()
    occluded, intersected = 0, 0
    level_energy = np.empty((max(bounces, 1), 3))
    level_albedo = np.empty((max(bounces, 1), 3))
    one_each = np.ones_like(counts)  # a bounce samples each light once
    sky, bounced, radiance = np.empty(3), np.empty(3), np.empty(3)  # per point / per path, reused
    for i in range(count):
        (er, eg, eb), cast = _direct(kinds, params, colors, counts, salts, light_table, keys[i], points[i], normals[i],
                                     geometric[i], offset, ray, rtc_occluded1, embree_scene)
        occluded += cast
        if samples == 0:
            energy[i, 0], energy[i, 1], energy[i, 2] = er, eg, eb
            continue
        ox, oy, oz = (np.float32(points[i, 0] + offset * geometric[i, 0]), np.float32(points[i, 1] + offset * geometric[i, 1]),
                      np.float32(points[i, 2] + offset * geometric[i, 2]))
        low, high = keys[i] & np.uint64(0xFFFFFFFF), keys[i] >> np.uint64(32)
        sky[:] = 0.0
        bounced[:] = 0.0
        escaped, backfacing = 0, 0
        for j in range(samples):
            dx, dy, dz = _cosine_direction(normals[i], sobol_unit(table[j, 0], low), sobol_unit(table[j, 1], high))
            f, _, b1, b2 = intersect1(rtc_intersect1, embree_scene, ray, ox, oy, oz, dx, dy, dz, 0.0, np.inf)
            intersected += 1
            if f < 0:
                if sky_kind == 1:
                    escaped += 1
                elif sky_kind == 2:
                    r, g, b = _sky_radiance(sky_kind, sky_color, sky_texels, sky_size, sky_turn, sky_intensity,
                                            np.float64(dx), np.float64(dy), np.float64(dz))
                    sky[0] += r
                    sky[1] += g
                    sky[2] += b
                continue
            if face_normals[f, 0] * dx + face_normals[f, 1] * dy + face_normals[f, 2] * dz > 0:
                backfacing += 1
            if bounces == 0:
                continue
            # a path from the hit: level k at depth bounces - k, folded back from the deepest
            key_id = np.uint64(ids[i] * samples + j) * np.uint64(0x9E3779B97F4A7C15)
            levels, onward = 0, False
            for level in range(bounces):
                depth = bounces - level
                point, shading, facing = _surface_at(geometry, f, np.float64(b1), np.float64(b2), -np.float64(dx),
                                                     -np.float64(dy), -np.float64(dz))
                key = mix64(key_id + bases[depth])
                (lr, lg, lb), cast = _direct(kinds, params, colors, one_each, salts, light_table, key, point, shading,
                                             facing, offset, ray, rtc_occluded1, embree_scene)
                occluded += cast
                level_albedo[level, 0], level_albedo[level, 1], level_albedo[level, 2] = _albedo_at(
                    geometry, f, np.float64(b1), np.float64(b2))
                u1, u2 = random_unit(key)
                dx, dy, dz = _cosine_direction(shading, u1, u2)
                px, py, pz = (np.float32(point[0] + offset * facing[0]), np.float32(point[1] + offset * facing[1]),
                              np.float32(point[2] + offset * facing[2]))
                f, _, b1, b2 = intersect1(rtc_intersect1, embree_scene, ray, px, py, pz, dx, dy, dz, 0.0, np.inf)
                intersected += 1
                levels += 1
                onward = f >= 0 and depth > 1
                if f < 0 and sky_kind != 0:
                    r, g, b = _sky_radiance(sky_kind, sky_color, sky_texels, sky_size, sky_turn, sky_intensity,
                                            np.float64(dx), np.float64(dy), np.float64(dz))
                    lr += np.pi * r
                    lg += np.pi * g
                    lb += np.pi * b
                level_energy[level, 0], level_energy[level, 1], level_energy[level, 2] = lr, lg, lb
                if not onward:
                    break
            for level in range(levels - 1, -1, -1):  # folded from the deepest: each level adds the one below it
                for c in range(3):
                    e = level_energy[level, c]
                    if level < levels - 1:
                        e += np.pi * radiance[c]
                    radiance[c] = level_albedo[level, c] / np.pi * e
            for c in range(3):
                bounced[c] += radiance[c]
        for c in range(3):
            total = 0.0
            if sky_kind == 1:
                total += escaped * sky_color[c]
            elif sky_kind == 2:
                total += sky[c]
            if bounces > 0:
                total += bounced[c]
            energy[i, c] = (er, eg, eb)[c] + np.pi * total / samples
        leaked[i] = backfacing / samples > LEAK_BACKFACE_SHARE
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
