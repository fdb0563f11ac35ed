"""Zonal convolution on the sphere through spherical harmonics on latitude rows (numpy only).

For a kernel that depends only on the angle between two directions, w(n . l), written as a
Legendre series w(c) = sum_l (2l + 1)/(4 pi) k_l P_l(c), k_l = 2 pi int_{-1}^{1} w(c) P_l(c) dc,
the addition theorem P_l(n . l) = 4 pi/(2l + 1) sum_m Y_lm(n) Y*_lm(l) turns the texel sum

    f(n) = sum_j w(n . l_j) L_j dw_j        (the brute-force quadrature over the source texels)

into f(n) = sum_lm k_l a_lm Y_lm(n) with a_lm = sum_j Y*_lm(l_j) L_j dw_j. So with the series cut at
band L, ``zonal_convolve`` computes *exactly the texel sum* with w replaced by its band-limited
version w_L; the only approximation is the kernel's spectral tail beyond L.

On an equirect grid (rows theta_i, columns phi_k = 2 pi (k + 0.5)/W - pi) Y_lm = P_lm(cos theta) e^{i m phi}
with orthonormal associated Legendre functions P_lm, so the transform splits into an FFT along each
row and, for each m, a small matrix product with the (L - m + 1) x H table P_lm(cos theta_i):

    a_lm = sum_i P_lm(theta_i) dw_i F_m(theta_i),   F_m = sum_k L_ik e^{-i m phi_k}     (analysis)
    G_m(theta_i) = sum_l k_l a_lm P_lm(theta_i),     f_ik = G_0 + 2 Re sum_m G_m e^{i m phi_k}

P_lm comes from the standard stable recurrence in l (fully normalised; accurate well beyond L = 1000
in float64), built in blocks of m so memory stays at blocks x L x H values.
"""

import contextlib
import ctypes
import glob
import os

import numpy as np

from baker.parallel import map_chunks

M_BLOCK = 32  # orders m per Legendre block: memory ~ M_BLOCK * (L + 1) * H * 8 bytes


def _openblas():
    """numpy's bundled OpenBLAS as (set_num_threads, get_num_threads), or None if not found."""
    folder = os.path.join(os.path.dirname(os.path.dirname(np.__file__)), "numpy.libs")
    for path in glob.glob(os.path.join(folder, "libscipy_openblas*.so*")) + glob.glob(os.path.join(folder, "libopenblas*.so*")):
        try:
            library = ctypes.CDLL(path)  # already loaded by numpy: this returns the same handle
        except OSError:
            continue
        for suffix in ("scipy_openblas_%s_num_threads64_", "openblas_%s_num_threads64_", "openblas_%s_num_threads"):
            try:
                return getattr(library, suffix % "set"), getattr(library, suffix % "get")
            except AttributeError:
                continue
    return None


@contextlib.contextmanager
def single_threaded_blas():
    """Run BLAS single-threaded inside the block (best effort; a no-op if numpy's OpenBLAS is not found).

    The transform issues ~10^4 small products; OpenBLAS threads each of them, and on a 2-core machine
    shared with other work that was measured 1.7x slower than one thread (bench/bench_envmap.py).
    The blocks of m run on Python threads instead.
    """
    handles = _openblas()
    if handles is None:
        yield
        return
    set_threads, get_threads = handles
    previous = get_threads()
    set_threads(1)
    try:
        yield
    finally:
        set_threads(previous)


def legendre_coefficients(kernel, band_limit, *, theta_max=np.pi, panels=1024, order=8):
    """Legendre coefficients k_l (l = 0..L) of a zonal kernel w(cos theta), theta in [0, pi].

    kernel : callable, c (n,) float64 -> w(c) (n,) float64 (zero where the kernel is zero).
    k_l = 2 pi int_0^pi w(cos theta) P_l(cos theta) sin theta dtheta by composite Gauss-Legendre
    (``panels`` x ``order`` nodes) on theta = theta_max x^2, x in [0, 1], which puts nodes densely
    near theta = 0 where narrow lobes live. theta_max : the kernel's support (pi/2 for a kernel
    cut at the horizon, so the cut is a panel edge). Returns (L + 1,) float64.
    """
    nodes, weights = np.polynomial.legendre.leggauss(order)
    edges = np.linspace(0.0, 1.0, panels + 1)
    half = 0.5 * np.diff(edges)[:, None]
    x = (edges[:-1, None] + half * (nodes[None, :] + 1.0)).ravel()
    dx = (half * weights[None, :]).ravel()
    theta = theta_max * x * x
    dtheta = 2.0 * theta_max * x * dx
    c = np.cos(theta)
    f = 2.0 * np.pi * kernel(c) * np.sin(theta) * dtheta
    coefficients = np.empty(band_limit + 1)
    p_prev, p = np.ones_like(c), c.copy()
    coefficients[0] = f.sum()
    if band_limit >= 1:
        coefficients[1] = f @ c
    for degree in range(2, band_limit + 1):
        p_prev, p = p, ((2 * degree - 1) * c * p - (degree - 1) * p_prev) / degree
        coefficients[degree] = f @ p
    return coefficients


def _legendre_block(cos_theta, sin_theta, m_first, m_last, band_limit):
    """Orthonormal P_lm(cos theta_i) for m in [m_first, m_last), l in [0, L]: (m_last - m_first, L + 1, H) float64.

    Entries with l < m are zero. Sectoral terms come from logs so they underflow to 0 instead of
    overflowing; P_{m+1,m} = sqrt(2m + 3) cos P_mm; then
    P_lm = a_lm (cos P_{l-1,m} - b_lm P_{l-2,m}), a_lm = sqrt((4l^2 - 1)/(l^2 - m^2)),
    b_lm = sqrt(((l - 1)^2 - m^2)/(4 (l - 1)^2 - 1)).
    """
    orders = np.arange(m_first, m_last)
    rows = cos_theta.shape[0]
    table = np.zeros((orders.size, band_limit + 1, rows))
    # 1. sectoral P_mm = sqrt(1/(4 pi) prod_k (2k + 1)/(2k)) sin^m theta
    k = np.arange(1, m_last + 1)
    log_prefactor = 0.5 * np.log(1.0 / (4.0 * np.pi)) + np.concatenate([[0.0], np.cumsum(0.5 * np.log((2 * k + 1) / (2.0 * k)))])
    log_sin = np.log(np.maximum(sin_theta, 1e-300))
    sectoral = np.exp(log_prefactor[orders][:, None] + orders[:, None] * log_sin[None, :])
    # 2. the three-term recurrence in l for all m of the block at once
    m2 = (orders * orders).astype(np.float64)[:, None]
    for degree in range(m_first, band_limit + 1):
        if degree >= m_first + 2:
            l2 = float(degree * degree)
            live = (orders <= degree - 2)[:, None]
            a = np.sqrt(np.where(live, (4.0 * l2 - 1.0) / np.maximum(l2 - m2, 1.0), 0.0))
            lm1 = float((degree - 1) ** 2)
            b = np.sqrt(np.where(live, (lm1 - m2) / (4.0 * lm1 - 1.0), 0.0))
            table[:, degree] = a * (cos_theta[None, :] * table[:, degree - 1] - b * table[:, degree - 2])
        index = degree - m_first
        if index < orders.size:  # m = l: sectoral
            table[index, degree] = sectoral[index]
        if 0 <= index - 1 < orders.size:  # m = l - 1
            m = orders[index - 1]
            table[index - 1, degree] = np.sqrt(2.0 * m + 3.0) * cos_theta * sectoral[index - 1]
    return table


def zonal_convolve(image, row_solid_angles, kernel_coefficients, *, threads=None):
    """Texel-sum convolution of an equirect image with several zonal kernels, each band-limited.

    image : (H, W, C) float, H even, rows at the texel centres theta_i = pi (i + 0.5)/H (symmetric
        about the equator), columns at phi_k = 2 pi (k + 0.5)/W - pi (projections' equirect).
    row_solid_angles : (H,) float, the solid angle dw of one texel in each row (quadrature weight),
        symmetric about the equator.
    kernel_coefficients : list of K arrays, (L_k + 1,) float each: k_l of each kernel
        (``legendre_coefficients``), cut at its own band limit L_k < W/2.
    threads : threads over the blocks of orders m (default: one per core; the result does not
        depend on it).
    Returns (K, H, W, C) float64: f_k(n_ik) = sum_j w_k,L_k(n_ik . l_j) L_j dw_j on the same grid.

    Rows come in mirror pairs (theta, pi - theta) and P_lm(-x) = (-1)^(l+m) P_lm(x), so the tables
    and products run over the northern rows only, split by the parity of l - m.
    """
    image = np.asarray(image, dtype=np.float64)
    height, width, channels = image.shape
    if height % 2:
        raise ValueError(f"zonal_convolve needs an even number of rows, got {height}")
    kernels = [np.asarray(k, dtype=np.float64) for k in kernel_coefficients]
    limits = np.array([k.size - 1 for k in kernels])
    band_limit = int(limits.max())
    if band_limit >= width // 2:
        raise ValueError(f"band limit {band_limit} needs an image wider than {2 * band_limit + 1} columns, got {width}")
    half = height // 2
    theta = np.pi * (np.arange(half) + 0.5) / height
    cos_theta, sin_theta = np.cos(theta), np.sin(theta)
    orders = np.arange(band_limit + 1)
    phase0 = np.pi / width - np.pi  # phi_0
    # 1. Fourier series of every row, F_m(theta_i), with the phase of phi_0 and the weight dw
    spectrum = np.fft.rfft(image, axis=1)[:, : band_limit + 1, :]
    spectrum *= np.exp(-1j * orders * phase0)[None, :, None]
    spectrum *= np.asarray(row_solid_angles, dtype=np.float64)[:, None, None]
    spectrum = np.concatenate([spectrum.real, spectrum.imag], axis=2)  # (H, L + 1, 2C) real
    north, south = spectrum[:half], spectrum[::-1][:half]
    even = np.ascontiguousarray((north + south).transpose(1, 0, 2))  # (L + 1, H/2, 2C): l - m even
    odd = np.ascontiguousarray((north - south).transpose(1, 0, 2))  # l - m odd
    columns = 2 * channels
    synthesis = np.zeros((len(kernels), height, band_limit + 1, columns))
    # kernels grouped by band limit, so each (m, group) is one product
    groups = [(int(limit), np.nonzero(limits == limit)[0]) for limit in np.unique(limits)]
    stacked = {limit: np.stack([kernels[i] for i in members]) for limit, members in groups}
    # 2. per order m: analysis over northern rows, scale by k_l, synthesis back to rows
    def transform_block(m_first):
        m_last = min(band_limit + 1, m_first + M_BLOCK)
        table = _legendre_block(cos_theta, sin_theta, m_first, m_last, band_limit)  # (nb, L + 1, H/2)
        for m in range(m_first, m_last):
            rows = table[m - m_first]
            coeff_even = rows[m::2] @ even[m]  # a_lm for l = m, m + 2, ...: (n_even, 2C)
            coeff_odd = rows[m + 1 :: 2] @ odd[m]
            for limit, members in groups:
                if limit < m:
                    continue
                k = stacked[limit]  # (K_g, L_g + 1)
                parts = []
                for parity, coeff in ((0, coeff_even), (1, coeff_odd)):
                    degrees = slice(m + parity, limit + 1, 2)
                    count = len(range(m + parity, limit + 1, 2))
                    if count == 0:
                        parts.append(np.zeros((len(members) * columns, half)))
                        continue
                    scaled = k[:, degrees, None] * coeff[None, :count, :]  # (K_g, n, 2C)
                    scaled = np.ascontiguousarray(scaled.transpose(0, 2, 1)).reshape(-1, count)
                    parts.append(scaled @ rows[degrees])  # (K_g 2C, H/2)
                sum_even, sum_odd = parts
                northern = (sum_even + sum_odd).reshape(len(members), columns, half).transpose(0, 2, 1)
                southern = (sum_even - sum_odd).reshape(len(members), columns, half).transpose(0, 2, 1)
                synthesis[members, :half, m, :] = northern
                synthesis[members, half:, m, :] = southern[:, ::-1]

    # blocks of m are independent and write disjoint slices: run them on `threads` threads (numpy
    # and BLAS release the GIL); the result does not depend on the order
    with single_threaded_blas():
        list(map_chunks(transform_block, range(0, band_limit + 1, M_BLOCK), threads=threads))
    # 3. back to the grid, one kernel at a time (bounds memory): f = G_0 + 2 Re sum_m G_m e^{i m phi};
    #    irfft(X)_k = (1/W)(X_0 + 2 Re sum_m X_m e^{2 pi i m k / W}), so X_m = W G_m e^{i m phi_0}
    out = np.empty((len(kernels), height, width, channels))
    shift = np.exp(1j * orders * phase0)[None, :, None]
    for index in range(len(kernels)):
        full = np.zeros((height, width // 2 + 1, channels), dtype=np.complex128)
        full[:, : band_limit + 1] = (synthesis[index, ..., :channels] + 1j * synthesis[index, ..., channels:]) * shift
        full[:, 0] = full[:, 0].real
        out[index] = np.fft.irfft(full, n=width, axis=1) * width
    return out
