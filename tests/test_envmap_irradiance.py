"""Irradiance E = int L max(0, n.l) dl (stored as E, not E/pi): closed forms, then the shared HDRIs."""

import numpy as np
import pytest

from baker.envmap import irradiance as irr
from baker.envmap import projections as proj
from baker.envmap.budgets import TOLERANCES, mean_relative_error
from baker.envmap.resample import CubeMap, EquirectMap
from baker.io.images import read_image
from fixtures import HDRI

CUBE = proj.cube_texel_dirs(8).reshape(-1, 3)


@pytest.mark.parametrize("method", ["sh9", "direct", "auto"])
@pytest.mark.parametrize("layout", ["equirect", "cube"])
def test_white_furnace(method, layout):
    """Constant L -> E = pi L everywhere (E is stored, not E/pi). The texel quadrature of a constant is
    exact, so the only errors are float32 rounding and, for SH9, that of its (exact) l = 0 band."""
    radiance = np.array([0.5, 1.0, 2.0], np.float32)
    env = EquirectMap(np.broadcast_to(radiance, (32, 64, 3)).copy()) if layout == "equirect" else \
        CubeMap(np.broadcast_to(radiance, (6, 16, 16, 3)).copy())
    values, info = irr.compute_irradiance(env, CUBE, method=method)
    assert np.abs(values / (np.pi * radiance) - 1).max() < TOLERANCES["white_furnace"]
    assert info["method"] in ("sh9", "direct")


def single_texel_env(row=20, col=40, height=64, value=1000.0):
    pixels = np.zeros((height, 2 * height, 3), np.float32)
    pixels[row, col] = value
    env = EquirectMap(pixels)
    u, v = (col + 0.5) / (2 * height), (row + 0.5) / height
    flux = value * proj.equirect_row_solid_angles(height, 2 * height)[row]
    return env, proj.equirect_uv_to_dir(u, v), flux


def test_single_bright_texel_follows_the_clamped_cosine():
    """One bright texel of flux Phi at direction d: E(n) = Phi max(0, n.d). 'direct' puts each cluster
    at its flux centroid, which for a single texel is its centre: exact to float32 (1e-5 relative)."""
    env, d, flux = single_texel_env()
    dirs = proj.cube_texel_dirs(16).reshape(-1, 3)
    values, _ = irr.compute_irradiance(env, dirs, method="direct")
    expected = flux * np.maximum(dirs @ d, 0.0)
    assert np.abs(values[:, 0] - expected).max() < 1e-5 * flux
    # it lands on the expected face: the brightest texel of the irradiance cube is the face (and texel) d points at
    face, s, t = proj.dir_to_face_st(d)
    brightest = np.unravel_index(np.argmax(values[:, 1]), (6, 16, 16))
    assert brightest[0] == face
    assert abs(brightest[1] - t * 16) <= 1 and abs(brightest[2] - s * 16) <= 1


def test_single_bright_texel_breaks_sh9_and_auto_notices():
    """SH9 of a point light rings: E_SH9(c) = Phi (1/4 + c/2 + 5/32 (3c^2 - 1)) for c = n.d, whose minimum is
    -0.0396 Phi at c = -8/15 (the known failure: negative irradiance); auto must not use it."""
    env, d, flux = single_texel_env()
    sh, _ = irr.compute_irradiance(env, CUBE, method="sh9")
    assert sh.min() < -0.03 * flux  # -0.0396 Phi exactly at c = -8/15; the 8^2 cube's texels come within 0.004
    values, info = irr.compute_irradiance(env, CUBE, method="auto")
    assert info["method"] != "sh9" and values.min() >= 0.0
    assert np.abs(values[:, 0] - flux * np.maximum(CUBE @ d, 0.0)).max() < 1e-3 * flux


def test_sh9_projection_is_the_texel_quadrature():
    """The separable equirect projection equals the plain per-texel sum (float64 rounding)."""
    env = EquirectMap(np.random.default_rng(0).random((16, 32, 3)).astype(np.float32))
    dirs, omega, values = env.texels(0)
    assert np.abs(irr.project_sh9_env(env) - irr.project_sh9(dirs, omega, values)).max() < 1e-12


def test_sh9_is_exact_for_band_2_skies():
    """L = a + b y + c xz is band-limited to l <= 2, where SH9 irradiance is exact (Ramamoorthi-Hanrahan):
    E = pi a + (2 pi/3) b y + (pi/4) c xz; the quadrature on a 128 x 256 grid errs by ~1e-4."""
    dirs = proj.equirect_texel_dirs(128, 256)
    radiance = 1.0 + 0.5 * dirs[..., 1] + 0.3 * dirs[..., 0] * dirs[..., 2]
    env = EquirectMap(np.repeat(radiance[..., None], 3, axis=2).astype(np.float32))
    values, _ = irr.compute_irradiance(env, CUBE, method="sh9")
    expected = np.pi + 2 * np.pi / 3 * 0.5 * CUBE[:, 1] + np.pi / 4 * 0.3 * CUBE[:, 0] * CUBE[:, 2]
    assert np.abs(values[:, 0] - expected).max() < 1e-3
    # where SH9 is right, auto keeps it (its check against direct passes)
    values, info = irr.compute_irradiance(env, CUBE, method="auto")
    assert info["method"] == "sh9" and info["checks"]["sh9_error_vs_direct"] < irr.SH9_TOLERANCE


@pytest.fixture(scope="module", params=["rooitou_park", "studio_small_03", "potsdamer_platz"])
def hdri(request):
    """A shared HDRI at full resolution, 200 directions of a 32^2 irradiance cube, and their brute-force E."""
    env = EquirectMap(read_image(HDRI / f"{request.param}_1k.hdr"))
    rng = np.random.default_rng(0)
    pick = rng.choice(6 * 32 * 32, 200, replace=False)
    dirs = proj.cube_texel_dirs(32).reshape(-1, 3)[pick]
    weights = np.tile(proj.cube_texel_solid_angles(32).ravel(), 6)[pick]
    return request.param, env, dirs, weights, irr.irradiance_reference(env, dirs)


def test_direct_matches_brute_force(hdri):
    name, env, dirs, weights, reference = hdri
    values, _ = irr.compute_irradiance(env, dirs, method="direct")
    assert mean_relative_error(values, reference, weights) < TOLERANCES["irradiance_direct_mean"]


def test_sh9_against_brute_force(hdri):
    """Measured here: SH9 is within ~2% on the overcast city, but 22% (rooitou, sun) and 27% (studio)
    with negative irradiance on the unlit side: the failure the issue describes."""
    name, env, dirs, weights, reference = hdri
    values, _ = irr.compute_irradiance(env, dirs, method="sh9")
    error = mean_relative_error(values, reference, weights)
    if name == "potsdamer_platz":
        assert error < 0.03
    else:
        assert error > 0.1 and values.min() < 0.0


def test_auto_within_one_percent_on_every_hdri(hdri):
    name, env, dirs, weights, reference = hdri
    values, info = irr.compute_irradiance(env, dirs, method="auto")
    assert mean_relative_error(values, reference, weights) < TOLERANCES["irradiance_auto_mean"]
    assert values.min() >= 0.0
    assert "checks" in info and info["method"] in ("sh9", "sun+sh9", "direct")
