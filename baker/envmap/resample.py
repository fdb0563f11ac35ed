"""Environment maps as sampled radiance, and area-weighted resampling between projections.

An environment is either an ``EquirectMap`` (H x W latitude-longitude) or a ``CubeMap`` (six N x N
faces); both keep a mip pyramid built by solid-angle-weighted 2 x 2 averaging (so every level holds
the same flux, integral of L dw) and answer ``sample(dirs, lod)`` with trilinear filtering that
has no seams: equirect columns wrap, cube faces are padded with their neighbours' edge texels.

Resampling (``resample``) integrates the source over each output texel's footprint: the texel
is split into ss x ss sub-texels (by default as many as make a sub-texel no wider than a source
texel), each weighted by its solid angle, and each sub-texel reads the source from the mip whose
texel matches the sub-texel. It is a box filter
over the output texel convolved with the source's bilinear tent, so a coarse output never point-
samples a finer source, and faces and the equirect wrap see the same source at their edges.
"""

import math

import numpy as np

from baker.envmap import projections as proj
from baker.parallel import map_chunks

CHUNK = 1 << 18  # sub-samples per resampling chunk: bounds memory at a few tens of MB


class EquirectMap:
    """Latitude-longitude radiance with a solid-angle-weighted mip pyramid.

    pixels : (H, W, C) float, row 0 at the zenith (see projections). W = 2H is usual but not required.
    pyramid : build the mip pyramid (False for a map only read with bilinear at level 0).
    """

    kind = "equirect"

    def __init__(self, pixels, *, pyramid=True):
        pixels = np.asarray(pixels, dtype=np.float32)
        if pixels.ndim != 3:
            raise ValueError(f"equirect pixels must be (H, W, C), got shape {pixels.shape}")
        self.levels = [pixels]
        self._texels = {}
        self._rip = {}
        while pyramid:
            height, width = self.levels[-1].shape[:2]
            if height % 2 or width % 2 or height < 2:
                break
            self.levels.append(_reduce_equirect(self.levels[-1]))

    @property
    def pixels(self):
        return self.levels[0]

    @property
    def channels(self):
        return self.levels[0].shape[2]

    def texels(self, level=0):
        """(dirs (T, 3) float64, solid angles (T,) float64, values (T, C) float32) of one mip level (cached)."""
        if level not in self._texels:
            pixels = self.levels[level]
            height, width = pixels.shape[:2]
            dirs = proj.equirect_texel_dirs(height, width).reshape(-1, 3)
            omega = np.repeat(proj.equirect_row_solid_angles(height, width), width)
            self._texels[level] = (dirs, omega, pixels.reshape(-1, pixels.shape[2]))
        return self._texels[level]

    def texel_solid_angle(self, dirs):
        """Level-0 texel "solid angle" used to pick mips: (pi/H)^2 at every direction, (R,) float64.

        Rows are pi/H apart everywhere, so the mip (``lod``) follows the row spacing; the columns,
        which close in towards the poles, are widened separately (``sample``'s column levels).
        """
        height = self.levels[0].shape[0]
        return np.full(np.shape(dirs)[:-1], (math.pi / height) ** 2)

    def level(self, level, squeeze=0):
        """Mip ``level`` with its columns further averaged in pairs ``squeeze`` times (cached rip-map)."""
        key = (level, squeeze)
        if squeeze == 0:
            return self.levels[level]
        if key not in self._rip:
            wider = self.level(level, squeeze - 1)
            height, width, channels = wider.shape
            self._rip[key] = wider.reshape(height, width // 2, 2, channels).mean(axis=2, dtype=np.float32)
        return self._rip[key]

    def max_squeeze(self, level):
        """How many times the columns of ``level`` can still be halved (width stays even, >= 2)."""
        width = self.levels[level].shape[1]
        count = 0
        while width % 2 == 0 and width > 2:
            width //= 2
            count += 1
        return count

    def sample_level(self, dirs, level, squeeze=0):
        """Bilinear radiance at unit directions (R, 3) from one mip level: (R, C) float32."""
        pixels = self.level(level, squeeze)
        height, width = pixels.shape[:2]
        u, v = proj.equirect_dir_to_uv(dirs, unit=True)
        x = u * width - 0.5
        y = v * height - 0.5
        x0 = np.floor(x)
        y0 = np.floor(y)
        fx = (x - x0).astype(np.float32)
        fy = (y - y0).astype(np.float32)
        x0 = x0.astype(np.int64) % width
        x1 = (x0 + 1) % width
        y0 = y0.astype(np.int64)
        row0 = np.clip(y0, 0, height - 1) * width
        row1 = np.clip(y0 + 1, 0, height - 1) * width
        return _bilinear(pixels.reshape(-1, pixels.shape[2]), row0 + x0, row0 + x1, row1 + x0, row1 + x1, fx, fy)

    def sample(self, dirs, lod=0.0):
        """Trilinear radiance with an anisotropic footprint: (R, C) float32.

        lod : (R,) or scalar, log2 of the footprint's angular size a in level-0 row spacings (pi/H);
        negative = finer than the rows. Rows are read at the mips around lod (>= 0). Columns narrow
        to sin(theta) of their equator width towards the poles, so level k is read with its columns
        averaged 2^d times, d = max(0, round(log2(a / column width at k))): the footprint stays
        about a x a along both axes instead of point-sampling columns near the poles.
        """
        dirs = np.asarray(dirs, dtype=np.float64).reshape(-1, 3)
        raw = np.broadcast_to(np.asarray(lod, dtype=np.float64), dirs.shape[:1])
        top = len(self.levels) - 1
        lod = np.clip(raw, 0.0, top)
        height, width = self.levels[0].shape[:2]
        base = np.minimum(np.floor(lod).astype(np.int64), max(top - 1, 0))
        frac = (lod - base).astype(np.float32)[:, None] if top else np.zeros((dirs.shape[0], 1), np.float32)
        # columns per footprint at the base level: a / (sin(theta) 2^k 2pi/W), a = 2^raw pi/H
        sin_theta = np.sqrt(np.maximum(1.0 - dirs[:, 1] ** 2, 1e-300))
        ratio = np.exp2(raw - base) * (width / (2.0 * height)) / sin_theta
        squeeze = np.maximum(np.rint(np.log2(ratio)), 0).astype(np.int64)
        out = np.empty((dirs.shape[0], self.channels), dtype=np.float32)
        for level in range(int(base.min()), int(base.max()) + 1):
            on_level = base == level
            if not on_level.any():
                continue
            for k in np.unique(squeeze[on_level]):
                sel = np.nonzero(on_level & (squeeze == k))[0]
                lower = self.sample_level(dirs[sel], level, min(int(k), self.max_squeeze(level)))
                if top == 0 or not frac[sel].any():
                    out[sel] = lower
                    continue
                # the next level's columns are twice as wide: one squeeze fewer
                upper = self.sample_level(dirs[sel], level + 1, min(max(int(k) - 1, 0), self.max_squeeze(level + 1)))
                out[sel] = lower + (upper - lower) * frac[sel]
        return out


class CubeMap:
    """Six-face radiance (OpenGL order px nx py ny pz nz) with a solid-angle-weighted mip pyramid.

    faces : (6, N, N, C) float, [f, i, j] = face f, row i (t), column j (s); see projections.
    """

    kind = "cube"

    def __init__(self, faces):
        faces = np.asarray(faces, dtype=np.float32)
        if faces.ndim != 4 or faces.shape[0] != 6 or faces.shape[1] != faces.shape[2]:
            raise ValueError(f"cube faces must be (6, N, N, C), got shape {faces.shape}")
        self.levels = [faces]
        while self.levels[-1].shape[1] % 2 == 0:
            self.levels.append(reduce_cube(self.levels[-1]))
        self._padded = {}
        self._texels = {}

    @property
    def faces(self):
        return self.levels[0]

    @property
    def channels(self):
        return self.levels[0].shape[3]

    def texels(self, level=0):
        """(dirs (T, 3) float64, solid angles (T,) float64, values (T, C) float32) of one mip level (cached)."""
        if level not in self._texels:
            faces = self.levels[level]
            size = faces.shape[1]
            dirs = proj.cube_texel_dirs(size).reshape(-1, 3)
            omega = np.tile(proj.cube_texel_solid_angles(size).ravel(), 6)
            self._texels[level] = (dirs, omega, faces.reshape(-1, faces.shape[3]))
        return self._texels[level]

    def texel_solid_angle(self, dirs):
        size = self.levels[0].shape[1]
        _, s, t = proj.dir_to_face_st(dirs)
        return proj.cube_st_jacobian(s, t) / (size * size)

    def padded(self, level):
        """(6, N + 2, N + 2, C) faces with a one-texel border copied from the neighbouring faces."""
        if level not in self._padded:
            self._padded[level] = pad_cube(self.levels[level])
        return self._padded[level]

    def sample_level(self, dirs, level):
        """Bilinear radiance at directions (R, 3) from one mip level, seamless across faces: (R, C) float32."""
        padded = self.padded(level)
        size = padded.shape[1] - 2
        face, s, t = proj.dir_to_face_st(dirs)
        x = np.clip(s * size + 0.5, 0.0, size + 1.0 - 1e-9)  # +1 for the border, -0.5 for centres
        y = np.clip(t * size + 0.5, 0.0, size + 1.0 - 1e-9)
        x0 = np.minimum(np.floor(x).astype(np.int64), size)
        y0 = np.minimum(np.floor(y).astype(np.int64), size)
        fx = (x - x0).astype(np.float32)
        fy = (y - y0).astype(np.float32)
        stride = size + 2
        base = face * stride * stride + y0 * stride + x0
        flat = padded.reshape(-1, padded.shape[3])
        return _bilinear(flat, base, base + 1, base + stride, base + stride + 1, fx, fy)

    def sample(self, dirs, lod=0.0):
        return _sample_trilinear(self, dirs, lod)


def _bilinear(flat, i00, i01, i10, i11, fx, fy):
    """Bilinear blend of rows of ``flat`` (T, C): (R, C) float32 (np.take is ~3x faster than fancy indexing)."""
    fx = fx[:, None]
    fy = fy[:, None]
    top = np.take(flat, i00, axis=0)
    top += (np.take(flat, i01, axis=0) - top) * fx
    bottom = np.take(flat, i10, axis=0)
    bottom += (np.take(flat, i11, axis=0) - bottom) * fx
    top += (bottom - top) * fy
    return top


def _reduce_equirect(pixels):
    """One solid-angle-weighted 2 x 2 reduction of an equirect image: (H, W, C) -> (H/2, W/2, C)."""
    height, width, channels = pixels.shape
    omega = proj.equirect_row_solid_angles(height, width)
    rows = pixels.reshape(height // 2, 2, width // 2, 2, channels).sum(axis=3, dtype=np.float64)
    pair = omega.reshape(height // 2, 2)
    reduced = (rows * pair[:, :, None, None]).sum(axis=1) / (2.0 * pair.sum(axis=1))[:, None, None]
    return reduced.astype(np.float32)


def reduce_cube(faces):
    """One solid-angle-weighted 2 x 2 reduction of cube faces: (6, N, N, C) -> (6, N/2, N/2, C)."""
    _, size, _, channels = faces.shape
    omega = proj.cube_texel_solid_angles(size)
    weighted = faces.astype(np.float64) * omega[None, :, :, None]
    flux = weighted.reshape(6, size // 2, 2, size // 2, 2, channels).sum(axis=(2, 4))
    area = omega.reshape(size // 2, 2, size // 2, 2).sum(axis=(1, 3))
    return (flux / area[None, :, :, None]).astype(np.float32)


def _pad_sources(size):
    """For every border texel of a padded N x N face, the (face, row, column) of the texel across the edge."""
    index = np.arange(-1, size + 1)
    rows, cols = np.meshgrid(index, index, indexing="ij")
    border = (rows < 0) | (rows >= size) | (cols < 0) | (cols >= size)
    faces = np.broadcast_to(np.arange(6)[:, None, None], (6,) + rows.shape)
    dirs = proj.face_st_to_dir(faces, (cols[None] + 0.5) / size, (rows[None] + 0.5) / size)
    src_face, s, t = proj.dir_to_face_st(dirs)
    src_col = np.clip(np.floor(s * size).astype(np.int64), 0, size - 1)
    src_row = np.clip(np.floor(t * size).astype(np.int64), 0, size - 1)
    return border, src_face, src_row, src_col


def pad_cube(faces):
    """(6, N, N, C) -> (6, N + 2, N + 2, C): each face with a one-texel border from its neighbours.

    Along an edge the border texel is exactly the adjacent face's edge texel (cube texels line up
    across edges), so bilinear filtering is continuous across faces; a corner's border texel takes
    the nearest texel of a neighbouring face.
    """
    size = faces.shape[1]
    border, src_face, src_row, src_col = _pad_sources(size)
    padded = faces[src_face, src_row, src_col]
    padded[:, 1:-1, 1:-1] = faces
    return padded


def _sample_trilinear(env, dirs, lod):
    """Trilinear lookup: bilinear in the two mips around ``lod`` (level-0 units), blended. (R, C) float32."""
    dirs = np.asarray(dirs, dtype=np.float64).reshape(-1, 3)
    lod = np.broadcast_to(np.asarray(lod, dtype=np.float64), dirs.shape[:1])
    top = len(env.levels) - 1
    lod = np.clip(lod, 0.0, top)
    if top == 0 or lod.max() <= 0.0:
        return env.sample_level(dirs, 0)
    base = np.minimum(np.floor(lod).astype(np.int64), top - 1)
    frac = (lod - base).astype(np.float32)[:, None]
    out = np.empty((dirs.shape[0], env.channels), dtype=np.float32)
    exact = frac[:, 0] == 0.0
    for level in range(int(base.min()), int(base.max()) + 1):
        on_level = base == level
        # samples exactly on a level need one bilinear read, the rest two
        sel = np.nonzero(on_level & exact)[0]
        if sel.size:
            out[sel] = env.sample_level(dirs[sel], level)
        sel = np.nonzero(on_level & ~exact)[0]
        if sel.size:
            lower = env.sample_level(dirs[sel], level)
            upper = env.sample_level(dirs[sel], level + 1)
            out[sel] = lower + (upper - lower) * frac[sel]
    return out


# --- resampling to output grids --------------------------------------------------------------


def _grid_st(height, width, supersample, rows):
    """Sub-texel centres of rows ``rows`` of an H x W grid: (s, t_down) each (len(rows), W, ss*ss).

    s = (j + (a + 0.5)/ss)/W, t_down = (i + (b + 0.5)/ss)/H: t_down runs down the image.
    """
    offsets = (np.arange(supersample) + 0.5) / supersample
    ob, oa = np.meshgrid(offsets, offsets, indexing="ij")
    s = (np.arange(width)[None, :, None] + oa.ravel()[None, None, :]) / width
    t = (np.asarray(rows)[:, None, None] + ob.ravel()[None, None, :]) / height
    s, t = np.broadcast_arrays(s, t)
    return s, t


def _projection_dirs(projection, s, t_down, layer):
    """Sub-sample positions -> (dirs (..., 3), solid angle per unit texel area (...), valid (...))."""
    if projection == "cube":
        return proj.face_st_to_dir(layer, s, t_down), proj.cube_st_jacobian(s, t_down), np.ones(s.shape, bool)
    if projection == "equirect":
        return proj.equirect_uv_to_dir(s, t_down), proj.equirect_uv_jacobian(t_down), np.ones(s.shape, bool)
    t_up = 1.0 - t_down
    if projection == "sphere":
        dirs, inside = proj.sphere_st_to_dir(s, t_up)
        return dirs, np.full(s.shape, proj.SPHERE_ST_JACOBIAN), inside
    if projection == "paraboloid":
        dirs, inside = proj.paraboloid_st_to_dir(layer, s, t_up)
        return dirs, proj.paraboloid_st_jacobian(s, t_up), inside
    raise ValueError(f"unknown projection {projection!r} (one of cube, equirect, sphere, paraboloid)")


def resample(env, projection, height, width=None, *, supersample=None, layers=None, threads=None):
    """Area-weighted resampling of ``env`` onto a projection's texel grid.

    projection : 'cube' (6 layers, N x N), 'equirect' (1 layer, H x W), 'sphere' (1 layer, N x N),
        'paraboloid' (2 layers: front, back; N x N).
    supersample : ss, sub-texels per axis (1 = one bilinear sample at the texel centre); None =
        ``auto_supersample``: enough that sub-texels are no wider than the source's texels.
    threads : threads over row chunks (default: one per core; results do not depend on it).
    Returns (layers, H, W, C) float32; texels wholly outside a sphere/paraboloid disc are 0, rim
    texels average only their inside part.
    """
    width = height if width is None else width
    if layers is None:
        layers = {"cube": 6, "equirect": 1, "sphere": 1, "paraboloid": 2}[projection]
    if supersample is None:
        supersample = auto_supersample(env, projection, height, width)
    out = np.zeros((layers, height, width, env.channels), dtype=np.float32)
    rows_per_chunk = max(1, CHUNK // (width * supersample * supersample))
    texel_area = 1.0 / (height * width * supersample * supersample)  # (s, t) area of one sub-texel

    def resample_rows(task):
        layer, first = task
        rows = np.arange(first, min(height, first + rows_per_chunk))
        # 1. sub-texel directions and their solid angles
        s, t = _grid_st(height, width, supersample, rows)
        dirs, jacobian, valid = _projection_dirs(projection, s, t, layer)
        omega = jacobian * texel_area * valid
        # 2. read the source at the mip matching each sub-texel's solid angle
        flat_dirs = dirs.reshape(-1, 3)
        lod = 0.5 * np.log2(np.maximum(omega.ravel(), 1e-300) / env.texel_solid_angle(flat_dirs))
        values = env.sample(flat_dirs, lod).reshape(s.shape + (env.channels,))
        # 3. solid-angle-weighted average over each texel's sub-texels
        weight = omega[..., None]
        total = weight.sum(axis=2)
        out[layer, rows] = ((values * weight).sum(axis=2) / np.maximum(total, 1e-300)).astype(np.float32)

    # chunks write disjoint rows, so they run on `threads` threads (numpy releases the GIL)
    tasks = [(layer, first) for layer in range(layers) for first in range(0, height, rows_per_chunk)]
    list(map_chunks(resample_rows, tasks, threads=threads))
    return out


MAX_SUPERSAMPLE = 8  # beyond this the matched mip (trilinear) does the rest of the averaging


def texel_angle(projection, height, width):
    """The widest texel of a projection's grid, in radians (its largest side, roughly)."""
    if projection == "cube":
        return 2.0 / height  # face centre
    if projection == "equirect":
        return max(math.pi / height, 2.0 * math.pi / width)
    return 4.0 / height  # sphere map everywhere, paraboloid at its centre: 16 sr per unit (s, t) area


def auto_supersample(env, projection, height, width):
    """Sub-texels per axis so each sub-texel is no wider than a source texel (2..MAX_SUPERSAMPLE).

    Then the source is read at its own resolution (lod <= 0) with sub-texels no further apart than
    its texels, so the bilinear tents of every source texel sum to its full weight: measured, an
    unclipped sun's flux moves by <= 0.5%, against -1.9% with 2 x 2 sub-texels at 2.6x downsampling.
    The total work stays about one read per source texel for any output size.
    """
    # a cube's texels shrink from 2/N rad at a face centre to ~1/3 of that (radially) at its corners;
    # sizing by half the centre texel keeps an unclipped sun's flux within 0.5% (measured, rooitou_park)
    source = math.pi / env.pixels.shape[0] if env.kind == "equirect" else 1.0 / env.faces.shape[1]
    return int(min(MAX_SUPERSAMPLE, max(2, math.ceil(texel_angle(projection, height, width) / source - 1e-9))))


def resample_cube(env, size, *, supersample=None):
    """(6, N, N, C) float32 cube faces from any environment."""
    return resample(env, "cube", size, supersample=supersample)


def resample_equirect(env, height, width=None, *, supersample=None):
    """(H, W, C) float32 equirect image from any environment (W defaults to 2H)."""
    return resample(env, "equirect", height, 2 * height if width is None else width, supersample=supersample)[0]


def energy(env, level=0):
    """Integral of L dw over the sphere, per channel: (C,) float64."""
    _, omega, values = env.texels(level)
    return omega @ values.astype(np.float64)


def cube_energy(faces):
    """Integral of L dw of bare (6, N, N, C) faces (no pyramid built): (C,) float64."""
    omega = proj.cube_texel_solid_angles(faces.shape[1])
    return np.einsum("fijc,ij->c", np.asarray(faces, dtype=np.float64), omega)
