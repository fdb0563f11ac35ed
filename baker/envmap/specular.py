"""GGX-prefiltered specular cube maps (split-sum radiance term), by three methods and a reference.

Mip m of an M-mip chain holds roughness r_m (perceptual, alpha = r^2):
'linear' r_m = m / (M - 1) (glTF-IBL-Sampler), 'filament' r_m = 1 - sqrt(1 - m / (M - 1))
(Filament's lod = 2r - r^2, inverted). Texel values are the prefiltered radiance at the texel
centre direction n, with n = v = r (the split-sum assumption), as cmft, Filament and
glTF-IBL-Sampler evaluate it:

    P(n) = int L(l) w(n . l) dl / int w(n . l) dl,   w(c) = D(h) max(c, 0),  (n . h)^2 = (1 + c)/2

(the pdf of l under GGX half-vector sampling with n = v is D/4, and the sample weight n . l is the
one Karis uses). Mip 0 (r = 0) is the area-weighted resample of the source.

Methods (``prefilter_specular(method=...)``), chosen by the bench (docs/envmap_notes.md):
- 'spectral': the exact texel sum over the equirect source with w replaced by its Legendre series
  cut at band L_m (sht.zonal_convolve), evaluated on the source grid and read bilinearly at each
  texel centre. Deterministic; error is the kernel's spectral tail (a measured rule picks L_m).
- 'importance': filtered importance sampling (Karis 2013; GPU Gems 3 ch. 20): S Hammersley
  samples per texel (Cranley-Patterson-rotated per texel from the seed), each read from the source
  cube mip whose texel solid angle matches the sample's 1/(S pdf).
- 'dense': the texel sum over a cube mip of the source matched to the lobe (texel angle at most
  ~1/2 of the lobe's half width), evaluated exactly (O(texels x source texels)).
``prefilter_reference`` is the brute-force texel sum over the full-resolution source.
"""

import math

import numpy as np

from baker.conventions import orthonormal_basis
from baker.envmap import projections as proj
from baker.envmap import sht
from baker.envmap.brdf import hammersley, sample_ggx_half
from baker.envmap.resample import CubeMap, EquirectMap, resample, resample_equirect

BAND_PER_ALPHA = 7.5  # L >= 7.5/alpha puts the GGX peak's spectral tail below ~1e-6 of k_0 (measured)
MIN_BAND = 160  # the horizon cut max(c, 0) needs L ~ 160 for < 0.03% mean error at r >= 0.375 (measured)
REFERENCE_CHUNK = 1 << 23  # (texel, source texel) pairs per brute-force chunk


def mip_roughness(mips, mapping="linear"):
    """Perceptual roughness of each mip: (mips,) float64 in [0, 1]."""
    if mips == 1:
        return np.zeros(1)
    lod = np.arange(mips) / (mips - 1)
    if mapping == "linear":
        return lod
    if mapping == "filament":
        return 1.0 - np.sqrt(1.0 - lod)
    raise ValueError(f"unknown roughness mapping {mapping!r} (one of linear, filament)")


def ggx_lobe(c, roughness):
    """Prefilter weight w(c) = D(h) max(c, 0) for c = n . l: (...) float (alpha = roughness^2).

    With n = v, (n . h)^2 = (1 + c)/2, so D = alpha^2 / (pi (1 + (1 + c)(alpha^2 - 1)/2)^2): no sqrt.
    Keeps the dtype of ``c`` (float32 in, float32 out).
    """
    c = np.asarray(c)
    a2 = (roughness * roughness) ** 2
    half = 0.5 * (a2 - 1.0)
    denominator = c * half
    denominator += 1.0 + half
    denominator *= denominator
    out = np.maximum(c, 0.0)
    out *= a2 / np.pi
    out /= denominator
    return out


def band_limit_for(roughness, cap):
    """The measured band-limit rule: L = min(cap, max(MIN_BAND, ceil(BAND_PER_ALPHA / alpha)))."""
    alpha = roughness * roughness
    return int(min(cap, max(MIN_BAND, math.ceil(BAND_PER_ALPHA / max(alpha, 1e-12)))))


def _spectral_source(env, band_needed):
    """An equirect image (and its row solid angles) whose width carries band ``band_needed``.

    An equirect source uses the coarsest pyramid level with W/2 - 1 >= band_needed (level 0 if none);
    a cube source is resampled (area-weighted) to a 4N x 2N equirect first.
    """
    if env.kind == "cube":
        size = env.faces.shape[1]
        env = EquirectMap(resample_equirect(env, 2 * size, 4 * size))
    level = 0
    while level + 1 < len(env.levels) and env.levels[level + 1].shape[1] // 2 - 1 >= band_needed:
        level += 1
    pixels = env.levels[level]
    height, width = pixels.shape[:2]
    return pixels, proj.equirect_row_solid_angles(height, width)


def prefilter_spectral(env, roughness, sizes, *, progress=None):
    """'spectral' prefilter of every roughness > 0 (see module docstring).

    env : EquirectMap or CubeMap. roughness : (M,) float, sizes : (M,) int face sizes.
    Returns (list of (6, N_m, N_m, 3) float32 or None where roughness == 0, info dict).
    """
    convolved = [i for i, r in enumerate(roughness) if r > 0]
    if not convolved:
        return [None] * len(roughness), {"band_limits": []}
    # 1. the source grid and each mip's band limit
    needed = max(band_limit_for(roughness[i], 10**9) for i in convolved)
    pixels, omega = _spectral_source(env, needed)
    cap = pixels.shape[1] // 2 - 1
    limits = [band_limit_for(roughness[i], cap) for i in convolved]
    kernels = [
        sht.legendre_coefficients(lambda c, r=roughness[i]: ggx_lobe(c, r), limit, theta_max=np.pi / 2)
        for i, limit in zip(convolved, limits)
    ]
    tails = [float(abs(k[-1]) / k[0]) for k in kernels]
    # 2. one transform for all mips: radiance and a constant channel (the discrete normaliser)
    augmented = np.concatenate([pixels, np.ones(pixels.shape[:2] + (1,), np.float32)], axis=2)
    fields = sht.zonal_convolve(augmented, omega, kernels)
    # 3. normalise and read each field at its cube's texel centres
    out = [None] * len(roughness)
    for count, (index, field) in enumerate(zip(convolved, fields)):
        radiance = (field[..., :3] / field[..., 3:]).astype(np.float32)
        dirs = proj.cube_texel_dirs(sizes[index]).reshape(-1, 3)
        values = EquirectMap(radiance, pyramid=False).sample_level(dirs, 0)
        out[index] = values.reshape(6, sizes[index], sizes[index], 3)
        if progress:
            progress("specular mips", count + 1, len(convolved))
    info = {
        "source_grid": [int(pixels.shape[1]), int(pixels.shape[0])],
        "band_limits": [int(x) for x in limits],
        "kernel_tail": tails,
    }
    return out, info


def _splitmix64(values):
    """The splitmix64 finaliser on uint64 arrays (a stateless, well-mixed integer hash)."""
    with np.errstate(over="ignore"):
        z = values + np.uint64(0x9E3779B97F4A7C15)
        z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        return z ^ (z >> np.uint64(31))


def texel_random(texel_ids, seed, count):
    """Uniform [0, 1) numbers derived from (seed, texel id) alone: (R, count) float64.

    Results do not depend on chunking or on which other texels are evaluated.
    """
    ids = np.asarray(texel_ids, dtype=np.uint64)[:, None] * np.uint64(count) + np.arange(count, dtype=np.uint64)[None, :]
    mixed = _splitmix64(ids ^ _splitmix64(np.array([seed], dtype=np.uint64)))
    return (mixed >> np.uint64(11)).astype(np.float64) / float(1 << 53)


def prefilter_importance(cube, dirs, roughness, *, samples=1024, seed=0, texel_ids=None, chunk=1 << 21):
    """'importance': filtered importance sampling at directions (R, 3) for one roughness > 0.

    cube : CubeMap (its pyramid is read with trilinear filtering).
    lod = 0.5 log2(Omega_s / Omega_p) + 1, Omega_s = 1/(S pdf_l), pdf_l = D/4 (n = v), Omega_p the
    level-0 texel solid angle (GPU Gems 3 ch. 20, with its +1 bias). Estimate: sum L n.l / sum n.l.
    texel_ids : (R,) int, the index that seeds each texel's rotation (default 0..R-1), so a texel
    gets the same samples whether evaluated alone or in a full mip.
    Returns (R, 3) float32.
    """
    dirs = np.asarray(dirs, dtype=np.float64).reshape(-1, 3)
    texel_ids = np.arange(dirs.shape[0]) if texel_ids is None else np.asarray(texel_ids)
    alpha = roughness * roughness
    base = hammersley(samples)
    size = cube.faces.shape[1]
    omega_texel = 4.0 * np.pi / (6.0 * size * size)
    out = np.empty((dirs.shape[0], 3), dtype=np.float32)
    per_chunk = max(1, chunk // samples)
    for first in range(0, dirs.shape[0], per_chunk):
        sel = slice(first, min(dirs.shape[0], first + per_chunk))
        normals = dirs[sel]
        # 1. per-texel Cranley-Patterson rotation of the Hammersley set, from (seed, texel id) only
        shift = texel_random(texel_ids[sel], seed, 2)[:, None, :]
        xi = np.mod(base[None] + shift, 1.0)
        # 2. half vectors to world space, reflect n about h
        half, pdf_h = sample_ggx_half(xi, alpha)
        tangent, bitangent = orthonormal_basis(normals)
        h_ws = half[..., 0:1] * tangent[:, None] + half[..., 1:2] * bitangent[:, None] + half[..., 2:3] * normals[:, None]
        n_dot_h = half[..., 2]
        light = 2.0 * n_dot_h[..., None] * h_ws - normals[:, None]
        n_dot_l = 2.0 * n_dot_h * n_dot_h - 1.0
        # 3. mip from the sample's solid angle, trilinear read, n.l-weighted mean
        pdf_l = pdf_h / (4.0 * np.maximum(n_dot_h, 1e-12))
        lod = 0.5 * np.log2(1.0 / (samples * np.maximum(pdf_l, 1e-300) * omega_texel)) + 1.0
        weight = np.maximum(n_dot_l, 0.0)
        values = cube.sample(light.reshape(-1, 3), lod.ravel()).reshape(weight.shape + (3,))
        out[sel] = ((values * weight[..., None]).sum(axis=1) / np.maximum(weight.sum(axis=1), 1e-300)[:, None])
    return out


def dense_level_for(cube, roughness, *, texels_per_half_width=2.0):
    """The cube mip whose texel angle (at a face centre, 2/N rad) is <= the lobe half width / k."""
    alpha = roughness * roughness
    half_width = 1.3 * alpha  # half width at half maximum of w in angle, for small alpha (measured)
    level = 0
    while level + 1 < len(cube.levels) and 2.0 / cube.levels[level + 1].shape[1] <= half_width / texels_per_half_width:
        level += 1
    return level


def prefilter_dense(cube, dirs, roughness, *, level=None):
    """'dense': exact texel sum over one cube mip of the source at directions (R, 3): (R, 3) float32."""
    if level is None:
        level = dense_level_for(cube, roughness)
    src_dirs, src_omega, src_values = cube.texels(level)
    return _texel_sum(np.asarray(dirs, dtype=np.float64).reshape(-1, 3), src_dirs, src_omega, src_values, roughness)


def prefilter_reference(env, dirs, roughness, *, precise=True):
    """Brute force: the texel sum over every level-0 source texel at directions (R, 3): (R, 3) float64.

    roughness 0 is not a lobe; use ``box_reference`` for mip 0. precise=False sums in float32
    (~1e-5 relative; used by the job's spot checks, 3x faster).
    """
    src_dirs, src_omega, src_values = env.texels(0)
    return _texel_sum(np.asarray(dirs, dtype=np.float64).reshape(-1, 3), src_dirs, src_omega, src_values, roughness,
                      dtype=np.float64 if precise else np.float32)


def _texel_sum(dirs, src_dirs, src_omega, src_values, roughness, *, dtype=np.float64):
    """sum_j w(n . l_j) L_j dw_j / sum_j w(n . l_j) dw_j in chunks of directions: (R, 3) float64."""
    values = np.concatenate([src_values.astype(np.float64), np.ones((src_values.shape[0], 1))], axis=1)
    values = (values * src_omega[:, None]).astype(dtype)
    src_dirs_t = np.ascontiguousarray(src_dirs.T.astype(dtype))
    out = np.empty((dirs.shape[0], 3))
    per_chunk = max(1, REFERENCE_CHUNK // src_dirs.shape[0])
    for first in range(0, dirs.shape[0], per_chunk):
        sel = slice(first, min(dirs.shape[0], first + per_chunk))
        weight = ggx_lobe(dirs[sel].astype(dtype) @ src_dirs_t, roughness)
        total = (weight @ values).astype(np.float64)
        out[sel] = total[:, :3] / total[:, 3:]
    return out


def box_reference(env, face, rows, cols, size, *, supersample=16):
    """Brute-force area average of a (piecewise-constant) source over cube texels: (R, 3) float64.

    face, rows, cols : (R,) int texel indices of an N x N cube. Each texel is split into
    supersample^2 sub-texels weighted by solid angle, each reading the source texel it falls in.
    """
    offsets = (np.arange(supersample) + 0.5) / supersample
    ob, oa = np.meshgrid(offsets, offsets, indexing="ij")
    s = (np.asarray(cols)[:, None] + oa.ravel()[None]) / size
    t = (np.asarray(rows)[:, None] + ob.ravel()[None]) / size
    dirs = proj.face_st_to_dir(np.asarray(face)[:, None], s, t)
    weight = proj.cube_st_jacobian(s, t)
    values = _nearest(env, dirs.reshape(-1, 3)).reshape(dirs.shape[:2] + (-1,)).astype(np.float64)
    return (values * weight[..., None]).sum(axis=1) / weight.sum(axis=1)[:, None]


def _nearest(env, dirs):
    """The level-0 source texel containing each direction: (R, C) float32."""
    if env.kind == "equirect":
        height, width = env.pixels.shape[:2]
        u, v = proj.equirect_dir_to_uv(dirs)
        col = np.clip((u * width).astype(np.int64), 0, width - 1)
        row = np.clip((v * height).astype(np.int64), 0, height - 1)
        return env.pixels[row, col]
    size = env.faces.shape[1]
    face, s, t = proj.dir_to_face_st(dirs)
    col = np.clip((s * size).astype(np.int64), 0, size - 1)
    row = np.clip((t * size).astype(np.int64), 0, size - 1)
    return env.faces[face, row, col]


def prefilter_specular(env, *, size=256, mips=None, mapping="linear", method="spectral", samples=1024,
                       seed=0, base=None, progress=None):
    """The full GGX mip chain of a cube map.

    env : EquirectMap or CubeMap (the source). size : face size of mip 0 (power of two).
    mips : number of mips (default down to 1 x 1: log2(size) + 1). method : 'spectral' |
    'importance' | 'dense'. base : (6, size, size, 3) mip 0 if already resampled.
    Returns (list of (6, N_m, N_m, 3) float32, info dict with 'roughness', 'sizes', 'method').
    """
    full_chain = int(round(math.log2(size))) + 1
    mips = full_chain if mips is None else int(mips)
    if 2**(full_chain - 1) != size or not 1 <= mips <= full_chain:
        raise ValueError(f"specular size must be a power of two and mips in 1..{full_chain}, got size {size}, mips {mips}")
    roughness = mip_roughness(mips, mapping)
    sizes = [max(1, size >> m) for m in range(mips)]
    if base is None:
        base = resample(env, "cube", size)
    info = {"method": method, "roughness": [float(r) for r in roughness], "sizes": sizes, "mapping": mapping}
    if method == "spectral":
        out, extra = prefilter_spectral(env, roughness, sizes, progress=progress)
        info.update(extra)
    elif method in ("importance", "dense"):
        cube = CubeMap(base)
        out = [None] * mips
        for m in range(1, mips):
            dirs = proj.cube_texel_dirs(sizes[m]).reshape(-1, 3)
            if method == "importance":
                values = prefilter_importance(cube, dirs, roughness[m], samples=samples, seed=seed)
            else:
                values = prefilter_dense(cube, dirs, roughness[m])
            out[m] = values.reshape(6, sizes[m], sizes[m], 3).astype(np.float32)
            if progress:
                progress("specular mips", m, mips - 1)
        info["samples"] = samples if method == "importance" else None
    else:
        raise ValueError(f"unknown specular method {method!r} (one of spectral, importance, dense)")
    out[0] = np.asarray(base, dtype=np.float32)
    return out, info
