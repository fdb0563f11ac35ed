"""GGX prefiltered mips: white furnace, a single bright texel, the brute-force reference on the shared
HDRIs, determinism, the spectral transform's exactness and the GGX sampling triad."""

import numpy as np
import pytest

from baker.envmap import brdf, sht, specular
from baker.envmap import projections as proj
from baker.envmap.budgets import TOLERANCES, mean_relative_error
from baker.envmap.resample import CubeMap, EquirectMap
from baker.io.images import read_image
from fixtures import HDRI


def test_roughness_per_mip():
    """linear: r = m/(M-1) (glTF-IBL-Sampler); filament: lod = 2r - r^2 inverted."""
    assert np.allclose(specular.mip_roughness(9), np.arange(9) / 8)
    r = specular.mip_roughness(5, "filament")
    assert np.allclose(2 * r - r * r, np.arange(5) / 4)
    assert np.allclose(specular.mip_roughness(1), [0.0])


@pytest.mark.parametrize("method", ["spectral", "importance", "dense"])
@pytest.mark.parametrize("layout", ["equirect", "cube"])
def test_white_furnace(method, layout):
    """A constant environment L gives L at every mip. spectral normalises by the same band-limited sum
    of ones and importance by sum n.l, so both are exact up to float32; tolerance the issue's 0.5%."""
    radiance = np.array([0.25, 1.0, 4.0], np.float32)
    env = EquirectMap(np.broadcast_to(radiance, (64, 128, 3)).copy()) if layout == "equirect" else \
        CubeMap(np.broadcast_to(radiance, (6, 32, 32, 3)).copy())
    mips, info = specular.prefilter_specular(env, size=16, method=method, samples=64)
    for faces in mips:
        assert np.abs(faces / radiance - 1).max() < TOLERANCES["white_furnace"]
    assert info["roughness"] == [m / 4 for m in range(5)]


def test_single_bright_texel_lands_on_its_face():
    """A lone bright texel on a black sky: every mip peaks at the texel its direction falls in."""
    pixels = np.zeros((64, 128, 3), np.float32)
    pixels[25, 90] = 1000.0
    env = EquirectMap(pixels)
    d = proj.equirect_uv_to_dir((90 + 0.5) / 128, (25 + 0.5) / 64)
    face, s, t = proj.dir_to_face_st(d)
    mips, _ = specular.prefilter_specular(env, size=32)
    for faces in mips[:4]:
        size = faces.shape[1]
        brightest = np.unravel_index(np.argmax(faces[..., 0]), faces.shape[:3])
        assert brightest[0] == face
        assert abs(brightest[1] + 0.5 - t * size) <= 1 and abs(brightest[2] + 0.5 - s * size) <= 1
    # and the lobe falls off away from it: the opposite face is much darker than the peak at mip 1
    assert mips[1][face ^ 1].max() < 1e-3 * mips[1].max()


@pytest.fixture(scope="module", params=["rooitou_park", "studio_small_03", "potsdamer_platz"])
def chain(request):
    """A shared HDRI at 512 x 256 (its pyramid level 1; keeps the brute force ~1 s), the spectral
    6-mip chain at 32^2 (r = 0, 0.2, ... 1) and a fixed set of texels per mip."""
    env = EquirectMap(EquirectMap(read_image(HDRI / f"{request.param}_1k.hdr")).levels[1])
    mips, info = specular.prefilter_specular(env, size=32, mips=6)
    rng = np.random.default_rng(0)
    picks = [rng.choice(6 * f.shape[1] ** 2, min(120, 6 * f.shape[1] ** 2), replace=False) for f in mips]
    return request.param, env, mips, info, picks


def test_spectral_matches_brute_force_at_every_mip(chain):
    """<= 2% mean relative error at every mip (the issue's target; measured <= 0.3% for mips > 0).
    Mip 0 (r = 0) is compared with the area average of the bilinear source over each texel."""
    name, env, mips, info, picks = chain
    for m, (faces, pick) in enumerate(zip(mips, picks)):
        size = faces.shape[1]
        weights = np.tile(proj.cube_texel_solid_angles(size).ravel(), 6)[pick]
        estimate = faces.reshape(-1, 3)[pick]
        if m == 0:
            face, rest = np.divmod(pick, size * size)
            rows, cols = np.divmod(rest, size)
            reference = bilinear_box(env, face, rows, cols, size)
        else:
            reference = specular.prefilter_reference(env, proj.cube_texel_dirs(size).reshape(-1, 3)[pick], info["roughness"][m])
        error = mean_relative_error(estimate, reference, weights)
        assert error < TOLERANCES["specular_mean"], (name, m, error)
        if m > 0:
            assert error < 5e-3, (name, m, error)  # 4x under the target, to catch a regression before it
            # reaches 2%; measured 0.01-0.05%, and 0.28% on rooitou's 1 x 1 mip (r = 1)


def bilinear_box(env, face, rows, cols, size, supersample=12):
    offsets = (np.arange(supersample) + 0.5) / supersample
    ob, oa = np.meshgrid(offsets, offsets, indexing="ij")
    s = (cols[:, None] + oa.ravel()[None]) / size
    t = (rows[:, None] + ob.ravel()[None]) / size
    dirs = proj.face_st_to_dir(face[:, None], s, t)
    weight = proj.cube_st_jacobian(s, t)
    values = env.sample_level(dirs.reshape(-1, 3), 0).reshape(dirs.shape[:2] + (3,)).astype(np.float64)
    return (values * weight[..., None]).sum(axis=1) / weight.sum(axis=1)[:, None]


def test_zonal_convolve_is_the_band_limited_texel_sum():
    """sht.zonal_convolve equals the dense texel sum with the kernel replaced by its Legendre series cut
    at L (the addition theorem), to float64 rounding (1e-12 relative)."""
    height, width = 16, 32
    image = np.random.default_rng(1).random((height, width, 2))
    image[3, 5, 0] = 300.0
    omega = proj.equirect_row_solid_angles(height, width)
    band = width // 2 - 1
    coefficients = sht.legendre_coefficients(lambda c: specular.ggx_lobe(c, 0.6), band, theta_max=np.pi / 2)
    fields = sht.zonal_convolve(image, omega, [coefficients, coefficients[:6]])
    dirs = proj.equirect_texel_dirs(height, width).reshape(-1, 3)
    cosine = np.clip(dirs @ dirs.T, -1, 1)
    for field, cut in zip(fields, (band, 5)):
        kernel = np.polynomial.legendre.legval(cosine, (2 * np.arange(cut + 1) + 1) / (4 * np.pi) * coefficients[: cut + 1])
        dense = (kernel * np.repeat(omega, width)[None]) @ image.reshape(-1, 2)
        assert np.abs(field.reshape(-1, 2) - dense).max() < 1e-12 * np.abs(dense).max()


def test_band_limits_leave_a_negligible_kernel_tail():
    """The measured rule L = max(160, 7.5/alpha), capped at W/2 - 1 = 511 for a 1024-wide source, leaves
    |k_L| / k_0 <= 1e-5 on the default 9-mip chain (r = m/8)."""
    for r in specular.mip_roughness(9)[1:]:
        band = specular.band_limit_for(r, 511)
        k = sht.legendre_coefficients(lambda c: specular.ggx_lobe(c, r), band, theta_max=np.pi / 2)
        assert abs(k[-1]) / k[0] < 1e-5, (r, band)
    assert specular.band_limit_for(0.125, 511) == 480


def test_importance_sampling_is_deterministic_per_texel():
    """Rotations derive from (seed, texel id) only: a texel gets the same value alone or in any chunk."""
    cube = CubeMap(np.random.default_rng(4).random((6, 16, 16, 3)).astype(np.float32))
    dirs = proj.cube_texel_dirs(8).reshape(-1, 3)
    full = specular.prefilter_importance(cube, dirs, 0.5, samples=64, seed=3)
    chunked = specular.prefilter_importance(cube, dirs, 0.5, samples=64, seed=3, chunk=64 * 7)
    alone = specular.prefilter_importance(cube, dirs[100:101], 0.5, samples=64, seed=3, texel_ids=[100])
    assert np.array_equal(full, chunked) and np.array_equal(full[100:101], alone)
    assert not np.array_equal(full, specular.prefilter_importance(cube, dirs, 0.5, samples=64, seed=4))


def test_ggx_half_vector_sampling_triad():
    """sample -> invert recovers xi, and the pdf integrates to 1 over the hemisphere (quadrature, 1e-4)."""
    xi = brdf.hammersley(4096)
    for alpha in (0.05, 0.3, 1.0):
        half, pdf = brdf.sample_ggx_half(xi, alpha)
        assert np.abs(brdf.ggx_half_cdf(half[:, 2], alpha) - xi[:, 0]).max() < 1e-9
        assert np.allclose(np.linalg.norm(half, axis=1), 1)
        # int D (n.h) dw over the hemisphere by theta quadrature on theta = (pi/2) x^2
        x = (np.arange(200000) + 0.5) / 200000
        theta = 0.5 * np.pi * x * x
        integrand = brdf.ggx_d(np.cos(theta), alpha) * np.cos(theta) * np.sin(theta) * 2 * np.pi * np.pi * x
        assert abs(integrand.mean() - 1) < 1e-4
