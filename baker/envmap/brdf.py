"""GGX microfacet terms and the split-sum BRDF table (Karis 2013) with height-correlated Smith.

Roughness r is perceptual; the GGX width is alpha = r^2 (DESIGN.md). For view v, light l,
normal n and half vector h = normalize(v + l):

    D(h)   = alpha^2 / (pi ((n.h)^2 (alpha^2 - 1) + 1)^2)                      (GGX / Trowbridge-Reitz)
    V(v,l) = 0.5 / (n.l sqrt((n.v)^2 (1 - alpha^2) + alpha^2) + n.v sqrt((n.l)^2 (1 - alpha^2) + alpha^2))
             (height-correlated Smith visibility, Heitz 2014, = G2 / (4 n.l n.v))
    f      = D V F,  F = F0 + (1 - F0) (1 - v.h)^5                              (Schlick)

The split-sum table stores, for each (n.v, r), scale A and bias B with
int f (n.l) dl = F0 A + B (for F90 = 1):

    A = int D V (1 - Fc) (n.l) dl,   B = int D V Fc (n.l) dl,   Fc = (1 - v.h)^5.

Estimator: h is drawn from the distribution of visible normals (Heitz 2018),
pdf_h = G1(v) max(0, v.h) D(h) / (n.v), so pdf_l = pdf_h / (4 v.h) and each sample adds
f (n.l) / pdf_l / F = G2(v, l) / G1(v) (0 where n.l <= 0), times (1 - Fc) or Fc. With
G1(v) = 1/(1 + Lambda_v) and G2 = 1/(1 + Lambda_v + Lambda_l) every sample weight is <= 1, so the
table's A + B <= 1 holds sample by sample, and the variance at grazing n.v is far lower than
with D (n.h) sampling (which overshoots 1 by 1% at n.v = 0.004 with 1024 samples).
Samples are a Hammersley set (deterministic).
"""

import numpy as np

from baker.parallel import map_chunks


def ggx_d(n_dot_h, alpha):
    """GGX normal distribution D: (...) float64 per steradian of half vector."""
    a2 = np.asarray(alpha, dtype=np.float64) ** 2
    denominator = np.asarray(n_dot_h, dtype=np.float64) ** 2 * (a2 - 1.0) + 1.0
    return a2 / (np.pi * denominator * denominator)


def smith_ggx_correlated(n_dot_v, n_dot_l, alpha):
    """Height-correlated Smith visibility V = G2 / (4 n.l n.v): (...) float64."""
    a2 = np.asarray(alpha, dtype=np.float64) ** 2
    lambda_v = n_dot_l * np.sqrt(n_dot_v * n_dot_v * (1.0 - a2) + a2)
    lambda_l = n_dot_v * np.sqrt(n_dot_l * n_dot_l * (1.0 - a2) + a2)
    return 0.5 / np.maximum(lambda_v + lambda_l, 1e-300)


def hammersley(count):
    """(count, 2) float64 Hammersley points: (i + 0.5)/count and the base-2 radical inverse of i."""
    index = np.arange(count, dtype=np.uint64)
    bits = index.copy()
    bits = ((bits << np.uint64(16)) | (bits >> np.uint64(16))) & np.uint64(0xFFFFFFFF)
    bits = ((bits & np.uint64(0x55555555)) << np.uint64(1)) | ((bits & np.uint64(0xAAAAAAAA)) >> np.uint64(1))
    bits = ((bits & np.uint64(0x33333333)) << np.uint64(2)) | ((bits & np.uint64(0xCCCCCCCC)) >> np.uint64(2))
    bits = ((bits & np.uint64(0x0F0F0F0F)) << np.uint64(4)) | ((bits & np.uint64(0xF0F0F0F0)) >> np.uint64(4))
    bits = ((bits & np.uint64(0x00FF00FF)) << np.uint64(8)) | ((bits & np.uint64(0xFF00FF00)) >> np.uint64(8))
    return np.stack([(index + 0.5) / count, bits.astype(np.float64) / 2.0**32], axis=-1)


def sample_ggx_half(xi, alpha):
    """GGX half vectors in the local frame (n = +z) from uniform xi (S, 2): (S, 3) float64 and their pdf_h.

    cos^2 theta_h = (1 - xi0) / (1 + (alpha^2 - 1) xi0), phi = 2 pi xi1; pdf_h = D (n.h) per sr.
    Invert: xi0 = tan^2 theta / (alpha^2 + tan^2 theta) (``ggx_half_cdf``).
    """
    alpha = np.asarray(alpha, dtype=np.float64)
    a2 = alpha**2
    xi0, xi1 = xi[..., 0], xi[..., 1]
    cos2 = (1.0 - xi0) / (1.0 + (a2 - 1.0) * xi0)
    cos_t = np.sqrt(np.clip(cos2, 0.0, 1.0))
    sin_t = np.sqrt(np.clip(1.0 - cos2, 0.0, 1.0))
    phi = 2.0 * np.pi * xi1
    half = np.stack([sin_t * np.cos(phi), sin_t * np.sin(phi), cos_t], axis=-1)
    return half, ggx_d(cos_t, alpha) * cos_t


def ggx_half_cdf(cos_theta_h, alpha):
    """Inverse of the theta part of sample_ggx_half: P(theta_h' < theta_h) = tan^2 / (alpha^2 + tan^2)."""
    cos2 = np.asarray(cos_theta_h, dtype=np.float64) ** 2
    tan2 = (1.0 - cos2) / np.maximum(cos2, 1e-300)
    a2 = np.asarray(alpha, dtype=np.float64) ** 2
    return tan2 / (a2 + tan2)


def smith_lambda(n_dot_x, alpha):
    """GGX Smith Lambda(x) = (-1 + sqrt(1 + alpha^2 tan^2 theta_x)) / 2: (...) float64."""
    cos2 = np.maximum(np.asarray(n_dot_x, dtype=np.float64) ** 2, 1e-300)
    a2 = np.asarray(alpha, dtype=np.float64) ** 2
    return 0.5 * (-1.0 + np.sqrt(1.0 + a2 * (1.0 - cos2) / cos2))


def sample_ggx_vndf(xi, view, alpha):
    """Visible-normal samples (Heitz 2018) in the local frame (n = +z): (..., S, 3) float64.

    xi : (S, 2) uniform; view : (..., 3) unit, view_z > 0; alpha : (...) or scalar.
    pdf_h = G1(v) max(0, v.h) D(h) / (n.v) (``vndf_pdf``).
    """
    return np.stack(_vndf_components(xi, view, alpha), axis=-1)


def _vndf_components(xi, view, alpha):
    """``sample_ggx_vndf`` as three (..., S) component arrays (no stacking: the table needs x and z only)."""
    alpha = np.asarray(alpha, dtype=np.float64)[..., None]
    vx, vy, vz = view[..., 0:1], view[..., 1:2], view[..., 2:3]  # (..., 1)
    # 1. the view in the hemisphere configuration (stretch by alpha)
    hx, hy, hz = alpha * vx, alpha * vy, vz
    norm = np.sqrt(hx * hx + hy * hy + hz * hz)
    hx, hy, hz = hx / norm, hy / norm, hz / norm
    # 2. orthonormal basis around it
    lensq = hx * hx + hy * hy
    inv = np.where(lensq > 0, 1.0 / np.sqrt(np.maximum(lensq, 1e-300)), 0.0)
    t1x, t1y = np.where(lensq > 0, -hy * inv, 1.0), np.where(lensq > 0, hx * inv, 0.0)
    t2x, t2y, t2z = -hz * t1y, hz * t1x, hx * t1y - hy * t1x  # cross(h, t1), t1z = 0
    # 3. a point on the projected disc, warped towards the visible half (per sample: (S,))
    r = np.sqrt(xi[:, 0])
    phi = 2.0 * np.pi * xi[:, 1]
    p1 = r * np.cos(phi)
    p2 = r * np.sin(phi)
    s = 0.5 * (1.0 + hz)
    p2 = (1.0 - s) * np.sqrt(np.maximum(1.0 - p1 * p1, 0.0)) + s * p2
    pz = np.sqrt(np.maximum(0.0, 1.0 - p1 * p1 - p2 * p2))
    # 4. back to the ellipsoid configuration, normalised
    nx = alpha * (p1 * t1x + p2 * t2x + pz * hx)
    ny = alpha * (p1 * t1y + p2 * t2y + pz * hy)
    nz = np.maximum(p2 * t2z + pz * hz, 0.0)
    inv_length = 1.0 / np.sqrt(nx * nx + ny * ny + nz * nz)
    return nx * inv_length, np.broadcast_to(ny * inv_length, nx.shape), nz * inv_length


def vndf_pdf(half, view, alpha):
    """pdf_h of ``sample_ggx_vndf``: G1(v) max(0, v.h) D(h) / (n.v), per sr of half vector."""
    n_dot_v = view[..., 2]
    g1 = 1.0 / (1.0 + smith_lambda(n_dot_v, alpha))
    v_dot_h = np.maximum(np.einsum("...i,...i->...", half, view), 0.0)
    return g1 * v_dot_h * ggx_d(half[..., 2], alpha) / n_dot_v


def split_sum_lut(size=128, *, samples=1024, chunk_rows=8, threads=None):
    """Split-sum scale/bias table: (size, size, 2) float32, R = scale A, G = bias B.

    Texel (row i, column j) holds n.v = (j + 0.5)/size and roughness r = 1 - (i + 0.5)/size
    (bottom-left UV origin: look it up at uv = (n.v, r)), so the last row is the smoothest.
    samples : Hammersley samples per texel (deterministic; 1024 gives ~1e-3 error at r >= 0.1).
    chunk_rows : table rows per task; threads : threads over the row chunks (default: one per
    core). The table does not depend on either.
    """
    n_dot_v = (np.arange(size) + 0.5) / size
    roughness = 1.0 - (np.arange(size) + 0.5) / size
    xi = hammersley(samples)
    table = np.zeros((size, size, 2), dtype=np.float32)

    def fill(first):
        rows = slice(first, min(size, first + chunk_rows))
        table[rows] = integrate_split_sum(n_dot_v[None, :], roughness[rows, None], xi).astype(np.float32)

    # row chunks are independent and write disjoint rows
    list(map_chunks(fill, range(0, size, chunk_rows), threads=threads))
    return table


def integrate_split_sum(n_dot_v, roughness, xi):
    """(A, B) of the split sum for broadcastable n.v (...) and roughness (...), over samples xi (S, 2).

    Returns (..., 2) float64. The view is v = (sqrt(1 - nv^2), 0, nv) in the local frame.
    """
    n_dot_v, roughness = np.broadcast_arrays(np.asarray(n_dot_v, np.float64), np.asarray(roughness, np.float64))
    alpha = roughness**2
    view = np.stack([np.sqrt(np.clip(1.0 - n_dot_v**2, 0.0, 1.0)), np.zeros_like(n_dot_v), n_dot_v], axis=-1)
    # 1. visible half vectors per texel and sample: components (..., S)
    hx, _, hz = _vndf_components(xi, view, alpha)
    # 2. reflect v about h: n.l = 2 (v.h)(n.h) - n.v (the view has no y component)
    nv = n_dot_v[..., None]
    v_dot_h = view[..., None, 0] * hx + nv * hz
    n_dot_l = 2.0 * v_dot_h * hz - nv
    lit = (n_dot_l > 0.0) & (v_dot_h > 0.0)
    # 3. weight G2 / G1(v), split by the Fresnel factor
    a = alpha[..., None]
    lambda_v = smith_lambda(nv, a)
    lambda_l = smith_lambda(np.where(lit, n_dot_l, 1.0), a)
    weight = np.where(lit, (1.0 + lambda_v) / (1.0 + lambda_v + lambda_l), 0.0)
    fresnel = (1.0 - np.clip(v_dot_h, 0.0, 1.0)) ** 5
    scale = (weight * (1.0 - fresnel)).mean(axis=-1)
    bias = (weight * fresnel).mean(axis=-1)
    return np.stack([scale, bias], axis=-1)
