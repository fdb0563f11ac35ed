"""Split-sum BRDF table (GGX, height-correlated Smith): energy bound, orientation, brute-force spot values."""

import numpy as np
import pytest

from baker.envmap import brdf
from baker.envmap.budgets import TOLERANCES


@pytest.fixture(scope="module")
def lut():
    """64^2 keeps the test at ~1 s; the job's default is 128^2 (same code, same per-texel integral)."""
    return brdf.split_sum_lut(64, samples=1024)


def test_scale_plus_bias_never_exceeds_one(lut):
    """A + B is the directional albedo with F = 1: <= 1 by energy conservation. With visible-normal
    sampling each sample's weight G2/G1 <= 1, so it holds exactly (float32 storage rounds to 1.0)."""
    total = lut[..., 0].astype(np.float64) + lut[..., 1]
    assert total.max() <= 1.0 + 1e-6
    assert (lut >= 0).all()


def test_orientation_and_limits(lut):
    """u = n.v (columns), v = roughness with bottom-left origin (the last row is the smoothest).
    At r -> 0 and n.v not grazing, A + B -> 1 and B -> Schlick's (1 - n.v)^5 (mirror: v.h = n.v)."""
    size = lut.shape[0]
    n_dot_v = (np.arange(size) + 0.5) / size
    smooth = lut[-1].astype(np.float64)  # roughness 0.5/64
    start = size // 6  # n.v >= 0.17: away from grazing, where even r = 0.008 shadows
    assert np.abs(smooth[start:].sum(-1) - 1).max() < 2e-3
    assert np.abs(smooth[start:, 1] - (1 - n_dot_v[start:]) ** 5).max() < 2e-3
    assert lut[0, :, :].sum(-1).mean() < lut[-1, :, :].sum(-1).mean()  # rough loses energy (no multiple scattering)


def brute_force(n_dot_v, roughness, n_theta=1200, n_phi=1200):
    """(A, B) by a plain product midpoint rule over the light hemisphere, independent of any sampler:
    int f (n.l) dl with f = D V F / F0-split, dl = sin(theta) dtheta dphi."""
    alpha = roughness * roughness
    theta = (np.arange(n_theta) + 0.5) / n_theta * (np.pi / 2)
    phi = (np.arange(n_phi) + 0.5) / n_phi * (2 * np.pi)
    theta, phi = np.meshgrid(theta, phi, indexing="ij")
    light = np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], -1)
    view = np.array([np.sqrt(1 - n_dot_v**2), 0.0, n_dot_v])
    half = light + view
    half /= np.linalg.norm(half, axis=-1, keepdims=True)
    n_dot_l = light[..., 2]
    v_dot_h = half @ view
    f = brdf.ggx_d(half[..., 2], alpha) * brdf.smith_ggx_correlated(n_dot_v, n_dot_l, alpha) * n_dot_l
    fresnel = (1 - v_dot_h) ** 5
    area = np.sin(theta) * (np.pi / 2 / n_theta) * (2 * np.pi / n_phi)
    return np.array([(f * (1 - fresnel) * area).sum(), (f * fresnel * area).sum()])


@pytest.mark.parametrize("n_dot_v,roughness", [(0.5, 0.5), (0.9, 0.3), (0.2, 0.8), (0.05, 0.6), (0.7, 1.0), (0.3, 0.25)])
def test_spot_values_against_brute_force(n_dot_v, roughness):
    """1024 Hammersley visible-normal samples vs a 1200^2 midpoint rule (which resolves lobes down to
    r = 0.25, alpha = 0.06); absolute tolerance from TOLERANCES (values are 0.01..1)."""
    estimate = brdf.integrate_split_sum(np.array([n_dot_v]), np.array([roughness]), brdf.hammersley(1024))[0]
    assert np.abs(estimate - brute_force(n_dot_v, roughness)).max() < TOLERANCES["brdf_spot"]


def test_visible_normal_sampling_triad():
    """sample_ggx_vndf draws h with density vndf_pdf: it integrates to 1 over the hemisphere, and the
    mean of 1/pdf over samples estimates the visible hemisphere's solid angle where the pdf > 0."""
    alpha = 0.4
    view = np.array([0.6, 0.0, 0.8])
    x = (np.arange(1500) + 0.5) / 1500
    theta, phi = np.meshgrid(x * np.pi / 2, x * 2 * np.pi, indexing="ij")
    half = np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], -1)
    pdf = brdf.vndf_pdf(half, view, alpha)
    assert abs((pdf * np.sin(theta)).sum() * (np.pi / 2 / 1500) * (2 * np.pi / 1500) - 1) < 1e-3
    samples = brdf.sample_ggx_vndf(brdf.hammersley(4096), view, alpha)
    assert (samples @ view > 0).all() and (samples[:, 2] >= 0).all()
    # the sampled directions follow the pdf: E[g] with g = n.h against the quadrature of g * pdf
    expected = (half[..., 2] * pdf * np.sin(theta)).sum() * (np.pi / 2 / 1500) * (2 * np.pi / 1500)
    assert abs(samples[:, 2].mean() - expected) < 2e-3
