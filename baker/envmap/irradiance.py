"""Diffuse irradiance E(n) = int L(l) max(0, n . l) dl, stored as E (not E/pi).

Methods:
- 'sh9': order-2 spherical harmonics (Ramamoorthi & Hanrahan 2001): project L on the 9 real SH
  with the exact texel quadrature, then E = sum_lm A_l L_lm Y_lm(n), A = (pi, 2pi/3, pi/4).
  Accurate on smooth skies; rings (and goes negative) when a sun holds most of the flux.
- 'direct': the cosine convolution summed over clusters of source texels: each cluster (a texel
  of a coarse pyramid level, finer where the light is; ~2.7k of them) is a point light at the
  flux-weighted centroid of its full-resolution texels carrying their total flux,
  E(n) = sum_k max(0, n . c_k) Phi_k. The centroid makes a compact sun exact to first order;
  extended regions err to second order in the cluster size.
- 'auto': SH9, checked against 'direct' on a validation set of directions; if SH9 goes negative
  or misses by more than ``SH9_TOLERANCE``, separate the brightest texels as point lights and
  check SH9 of the remainder the same way ('sun+sh9'); if that also fails, 'direct'.
``irradiance_reference`` is the brute-force sum over every level-0 texel.
"""

import numpy as np

from baker.envmap import projections as proj
from baker.envmap.budgets import mean_relative_error as relative_error

SH_BAND_SCALE = np.array([np.pi] + [2.0 * np.pi / 3.0] * 3 + [np.pi / 4.0] * 5)  # A_l per coefficient
SH9_TOLERANCE = 0.005  # mean relative error vs 'direct' above which SH9 is rejected (direct is ~0.1%)
CLUSTER_TARGET = 8192  # fine clusters for 'direct': the coarsest pyramid level with at least this many texels
REFINE_SHARE = 0.1  # ... merged 2 x 2 except the brightest 10% (see cluster_lights)
BRIGHT_SOLID_ANGLE = 0.005  # 'sun+sh9' moves the brightest texels covering at most 0.5% of the sphere
BRIGHT_OVER_MEAN = 10.0  # ... and only the flux above 10x the mean luminance
REFERENCE_CHUNK = 1 << 23
LUMINANCE = np.array([0.2126, 0.7152, 0.0722])  # Rec.709


def sh9_basis(dirs):
    """Real orthonormal SH up to l = 2 at unit directions (R, 3): (R, 9) float64.

    Order: Y00, Y1-1 (y), Y10 (z), Y11 (x), Y2-2 (xy), Y2-1 (yz), Y20 (3z^2 - 1), Y21 (xz), Y22 (x^2 - y^2),
    in baker's world axes (any fixed labelling is a valid basis; report.json uses this one).
    """
    x, y, z = dirs[:, 0], dirs[:, 1], dirs[:, 2]
    return np.stack([
        np.full_like(x, 0.282094791773878),
        0.488602511902920 * y,
        0.488602511902920 * z,
        0.488602511902920 * x,
        1.092548430592079 * x * y,
        1.092548430592079 * y * z,
        0.315391565252520 * (3.0 * z * z - 1.0),
        1.092548430592079 * x * z,
        0.546274215296040 * (x * x - y * y),
    ], axis=-1)


def project_sh9(dirs, solid_angles, values):
    """SH9 radiance coefficients L_lm = sum_j Y_lm(l_j) L_j dw_j: (9, C) float64."""
    return sh9_basis(dirs).T @ (np.asarray(values, dtype=np.float64) * solid_angles[:, None])


def project_sh9_env(env, values=None):
    """``project_sh9`` over every level-0 texel of an environment; separable (fast) for equirect.

    On an equirect grid x = sin(t) sin(p), y = cos(t), z = sin(t) cos(p), so each basis function is a
    sum of (function of theta) x (1, cos p, sin p, cos 2p, sin 2p): row sums against those five
    columns, then a (H, 5) x 9 table, give the same sums as the texel-by-texel quadrature.
    values : optional (T, C) replacement for the texel values (env.texels(0) order).
    """
    dirs, omega, texel_values = env.texels(0)
    texel_values = texel_values if values is None else values
    if env.kind != "equirect":
        return project_sh9(dirs, omega, texel_values)
    height, width = env.pixels.shape[:2]
    pixels = np.asarray(texel_values, dtype=np.float64).reshape(height, width, -1)
    phi = 2.0 * np.pi * (np.arange(width) + 0.5) / width - np.pi
    theta = np.pi * (np.arange(height) + 0.5) / height
    # 1. weighted row sums against 1, cos p, sin p, cos 2p, sin 2p: (H, 5, C)
    fourier = np.stack([np.ones(width), np.cos(phi), np.sin(phi), np.cos(2 * phi), np.sin(2 * phi)], axis=1)
    rows = np.matmul(pixels.transpose(0, 2, 1), fourier).transpose(0, 2, 1)  # (H, 5, C)
    rows *= proj.equirect_row_solid_angles(height, width)[:, None, None]
    # 2. theta factors of each basis function on each Fourier column: (H, 5, 9)
    st, ct = np.sin(theta), np.cos(theta)
    table = np.zeros((height, 5, 9))
    table[:, 0, 0] = 0.282094791773878
    table[:, 0, 1] = 0.488602511902920 * ct  # y
    table[:, 1, 2] = 0.488602511902920 * st  # z = st cos p
    table[:, 2, 3] = 0.488602511902920 * st  # x = st sin p
    table[:, 2, 4] = 1.092548430592079 * st * ct  # xy
    table[:, 1, 5] = 1.092548430592079 * ct * st  # yz
    table[:, 0, 6] = 0.315391565252520 * (1.5 * st * st - 1.0)  # 3 z^2 - 1 = 3 st^2 (1 + cos 2p)/2 - 1
    table[:, 3, 6] = 0.315391565252520 * 1.5 * st * st
    table[:, 4, 7] = 1.092548430592079 * 0.5 * st * st  # xz = st^2 sin 2p / 2
    table[:, 0, 8] = 0.546274215296040 * (0.5 * st * st - ct * ct)  # x^2 - y^2 = st^2 (1 - cos 2p)/2 - ct^2
    table[:, 3, 8] = -0.546274215296040 * 0.5 * st * st
    return np.einsum("htb,htc->bc", table, rows)


def sh9_irradiance(coefficients, dirs):
    """Irradiance E from SH9 radiance coefficients (9, C) at directions (R, 3): (R, C) float64."""
    return sh9_basis(dirs) @ (coefficients * SH_BAND_SCALE[:, None])


def irradiance_reference(env, dirs):
    """Brute force: sum over every level-0 source texel of max(0, n . l) L dw: (R, C) float64."""
    src_dirs, src_omega, src_values = env.texels(0)
    return direct_irradiance(src_dirs, src_values.astype(np.float64) * src_omega[:, None], dirs, precise=True)


def direct_irradiance(light_dirs, light_flux, dirs, *, precise=False):
    """E(n) = sum_k max(0, n . c_k) Phi_k for point lights (K, 3), flux (K, C) at dirs (R, 3): (R, C) float64.

    Sums in float32 (relative rounding ~1e-6 per term, ~1e-5 over 10^4 terms) unless ``precise``.
    """
    dtype = np.float64 if precise else np.float32
    dirs = np.asarray(dirs, dtype=dtype).reshape(-1, 3)
    light_dirs_t = np.ascontiguousarray(np.asarray(light_dirs, dtype=dtype).T)
    light_flux = np.asarray(light_flux, dtype=dtype)
    out = np.empty((dirs.shape[0], light_flux.shape[1]))
    per_chunk = max(1, REFERENCE_CHUNK // max(1, light_dirs_t.shape[1]))
    for first in range(0, dirs.shape[0], per_chunk):
        sel = slice(first, min(dirs.shape[0], first + per_chunk))
        cosine = dirs[sel] @ light_dirs_t
        np.maximum(cosine, 0.0, out=cosine)
        out[sel] = cosine @ light_flux
    return out


def cluster_lights(env, *, target=CLUSTER_TARGET, values=None, refine_share=REFINE_SHARE):
    """Clusters of level-0 texels as point lights: (dirs (K, 3) float64, flux (K, C) float64).

    Fine clusters are the texels of the coarsest pyramid level with >= ``target`` texels (all
    level-0 texels if none). They are merged 2 x 2 into coarse clusters, except the brightest
    ``refine_share`` of the coarse clusters (by luminance flux), which stay as their 4 fine ones:
    ~target/3 clusters with the fine level's accuracy where the light is (measured on the shared
    HDRIs: 2,660 clusters, 0.02-0.07% mean error, as good as all 8,192 fine ones). A cluster's
    direction is the luminance-flux-weighted centroid of its texels (the geometric centroid where
    it is black), its flux the sum of L dw.
    values : optional (T, C) replacement for the level-0 texel values (same order as env.texels(0)).
    """
    texel_values = env.texels(0)[2] if values is None else values
    # 1. the block size of the fine cluster level
    level = 0
    while level + 1 < len(env.levels) and env.levels[level + 1].size // env.channels >= target:
        level += 1
    block = 2**level
    # 2. per fine block: flux, luminance-flux-weighted direction sum, plain (solid-angle) direction sum,
    #    on a grid of shape (layers, rows, cols)
    if env.kind == "equirect":
        flux, weighted, geometric = _equirect_block_sums(env, texel_values, block)
        grid = (1, env.pixels.shape[0] // block, env.pixels.shape[1] // block)
    else:
        dirs, omega, _ = env.texels(0)
        size = env.faces.shape[1]
        per_texel = texel_values.astype(np.float64) * omega[:, None]
        weight = np.maximum(per_texel[:, :3] @ LUMINANCE, 0.0)
        stacked = np.concatenate([per_texel, dirs * weight[:, None], dirs * omega[:, None]], axis=1)
        sums = stacked.reshape(6, size // block, block, size // block, block, -1).sum(axis=(2, 4)).reshape(-1, stacked.shape[1])
        channels = per_texel.shape[1]
        flux, weighted, geometric = sums[:, :channels], sums[:, channels : channels + 3], sums[:, channels + 3 :]
        grid = (6, size // block, size // block)
    # 3. merge 2 x 2 except the brightest coarse clusters
    layers, rows, cols = grid
    if rows % 2 == 0 and cols % 2 == 0 and refine_share < 1.0:
        children = np.arange(layers * rows * cols).reshape(layers, rows // 2, 2, cols // 2, 2)
        children = children.transpose(0, 1, 3, 2, 4).reshape(-1, 4)  # coarse cluster -> its 4 fine ones
        coarse_flux = flux[children].sum(axis=1)
        order = np.argsort(coarse_flux[:, :3] @ LUMINANCE if coarse_flux.shape[1] >= 3 else coarse_flux[:, 0])[::-1]
        refined = order[: int(np.ceil(refine_share * order.size))]
        merged = order[refined.size :]
        fine = children[refined].ravel()
        flux = np.concatenate([coarse_flux[merged], flux[fine]])
        weighted = np.concatenate([weighted[children[merged]].sum(axis=1), weighted[fine]])
        geometric = np.concatenate([geometric[children[merged]].sum(axis=1), geometric[fine]])
    lit = np.linalg.norm(weighted, axis=1) > 1e-300
    centroid = np.where(lit[:, None], weighted, geometric)
    return proj.normalize(centroid), flux


def _equirect_block_sums(env, values, block):
    """Block sums on an equirect grid, separably: d = (sin t sin p, cos t, sin t cos p), so each sum of
    w d over a block is a sum over rows of (sin t or cos t) x (a sum over columns of w (sin p, 1, cos p)).
    Returns flux (K, C), luminance-weighted direction sums (K, 3), solid-angle direction sums (K, 3)."""
    height, width = env.pixels.shape[:2]
    pixels = np.asarray(values, dtype=np.float64).reshape(height, width, -1)
    omega = proj.equirect_row_solid_angles(height, width)
    theta = np.pi * (np.arange(height) + 0.5) / height
    phi = 2.0 * np.pi * (np.arange(width) + 0.5) / width - np.pi
    rows, cols = height // block, width // block

    def block_sum(grid):  # (H, W) -> (H/b, W/b)
        return grid.reshape(rows, block, cols, block).sum(axis=(1, 3))

    def direction_sums(weight):  # weight (H, W) -> (K, 3)
        sin_t, cos_t = np.sin(theta)[:, None], np.cos(theta)[:, None]
        x = block_sum(weight * np.sin(phi)[None, :] * sin_t)
        y = block_sum(weight * cos_t)
        z = block_sum(weight * np.cos(phi)[None, :] * sin_t)
        return np.stack([x, y, z], axis=-1).reshape(-1, 3)

    flux = (pixels * omega[:, None, None]).reshape(rows, block, cols, block, -1).sum(axis=(1, 3)).reshape(rows * cols, -1)
    luminance = np.maximum(pixels[..., :3] @ LUMINANCE, 0.0) * omega[:, None]
    return flux, direction_sums(luminance), direction_sums(np.broadcast_to(omega[:, None], (height, width)))


def separate_bright(env):
    """Split the source into point lights (the excess of its brightest texels) and a remainder.

    Texels brighter than BRIGHT_OVER_MEAN x the mean luminance, at most BRIGHT_SOLID_ANGLE of the
    sphere (brightest first), give the part of their radiance above that threshold to lights
    (clustered with ``cluster_lights``); the rest stays. Returns (light dirs (K, 3), light flux
    (K, C), remainder values (T, C) float64, info dict).
    """
    dirs, omega, values = env.texels(0)
    values = values.astype(np.float64)
    luminance = values[:, :3] @ LUMINANCE
    mean = float(omega @ luminance / omega.sum())
    # 1. the threshold: 10x the mean, raised until the texels above it cover <= 0.5% of the sphere
    enough = min(luminance.size, int(np.ceil(BRIGHT_SOLID_ANGLE * 4.0 * np.pi / omega.min())) + 1)
    candidates = np.argpartition(luminance, luminance.size - enough)[luminance.size - enough :]
    order = candidates[np.argsort(luminance[candidates])[::-1]]  # the brightest, enough to cover 0.5%
    covered = np.cumsum(omega[order])
    limit_index = int(np.searchsorted(covered, BRIGHT_SOLID_ANGLE * 4.0 * np.pi))
    threshold = max(BRIGHT_OVER_MEAN * mean, float(luminance[order[min(limit_index, order.size - 1)]]))
    # 2. the excess above the threshold, keeping each texel's colour
    scale = np.where(luminance > threshold, 1.0 - threshold / np.maximum(luminance, 1e-300), 0.0)
    excess = values * scale[:, None]
    light_dirs, light_flux = cluster_lights(env, values=excess)
    keep = np.linalg.norm(light_flux, axis=1) > 0.0
    info = {"threshold_luminance": threshold, "mean_luminance": mean,
            "light_flux_share": float((light_flux[keep] @ LUMINANCE).sum() / max((omega @ luminance), 1e-300)),
            "lights": int(keep.sum())}
    return light_dirs[keep], light_flux[keep], values - excess, info


def flux_concentration(env, share=0.001):
    """Share of the luminance flux held by the brightest ``share`` of the sphere's solid angle."""
    _, omega, values = env.texels(0)
    luminance = values[:, :3].astype(np.float64) @ LUMINANCE
    # the brightest texels covering `share` are among the brightest (share / min texel share) texels
    enough = min(luminance.size, int(np.ceil(share * 4.0 * np.pi / omega.min())) + 1)
    candidates = np.argpartition(luminance, luminance.size - enough)[luminance.size - enough :]
    order = candidates[np.argsort(luminance[candidates])[::-1]]
    covered = np.cumsum(omega[order])
    top = order[: int(np.searchsorted(covered, share * 4.0 * np.pi)) + 1]
    total = omega @ luminance
    return float(omega[top] @ luminance[top] / max(total, 1e-300))


def compute_irradiance(env, dirs, *, method="auto", validation_size=8):
    """Irradiance at directions (R, 3) by 'sh9' | 'direct' | 'auto'.

    Returns (E (R, C) float64, info dict: 'method' (the one used), 'sh9' (9, C) coefficients of
    the whole map, 'checks' for auto, and for 'sun+sh9' the lights and the remainder's SH9).
    """
    coefficients = project_sh9_env(env)
    info = {"requested": method, "sh9": coefficients, "flux_top_0.1%": flux_concentration(env)}
    if method == "sh9":
        info["method"] = "sh9"
        return sh9_irradiance(coefficients, dirs), info
    light_dirs, light_flux = cluster_lights(env)
    info["clusters"] = int(light_dirs.shape[0])
    if method == "direct":
        info["method"] = "direct"
        return direct_irradiance(light_dirs, light_flux, dirs), info
    if method != "auto":
        raise ValueError(f"unknown irradiance method {method!r} (one of sh9, direct, auto)")
    # auto: 1. SH9 against direct on a validation cube, and for negative values anywhere
    check_dirs = proj.cube_texel_dirs(validation_size).reshape(-1, 3)
    check_omega = np.tile(proj.cube_texel_solid_angles(validation_size).ravel(), 6)
    truth = direct_irradiance(light_dirs, light_flux, check_dirs)
    sh_full = sh9_irradiance(coefficients, dirs)
    sh_error = relative_error(sh9_irradiance(coefficients, check_dirs), truth, check_omega)
    checks = {"sh9_error_vs_direct": sh_error, "sh9_min": float(sh_full.min())}
    info["checks"] = checks
    if sh_error <= SH9_TOLERANCE and checks["sh9_min"] >= 0.0:
        info["method"] = "sh9"
        return sh_full, info
    # 2. bright texels as point lights + SH9 of the remainder
    bright_dirs, bright_flux, remainder, bright_info = separate_bright(env)
    rest = project_sh9_env(env, remainder)
    combined = sh9_irradiance(rest, dirs) + direct_irradiance(bright_dirs, bright_flux, dirs)
    check = sh9_irradiance(rest, check_dirs) + direct_irradiance(bright_dirs, bright_flux, check_dirs)
    checks["sun+sh9_error_vs_direct"] = relative_error(check, truth, check_omega)
    checks["sun+sh9_min"] = float(combined.min())
    info["separation"] = bright_info
    if checks["sun+sh9_error_vs_direct"] <= SH9_TOLERANCE and checks["sun+sh9_min"] >= 0.0:
        info["method"] = "sun+sh9"
        info["remainder_sh9"] = rest
        info["lights"] = {"dirs": bright_dirs, "flux": bright_flux}
        return combined, info
    # 3. direct
    info["method"] = "direct"
    return direct_irradiance(light_dirs, light_flux, dirs), info
