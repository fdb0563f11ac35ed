"""Error metrics and the default tolerance table for environment maps (shared by the job report and tests).

Metric: per texel (or direction) e = |estimate - reference|_1 / |reference|_1 over RGB, averaged
with solid-angle weights. Every tolerance below says where its number comes from.
"""

import numpy as np

TOLERANCES = {
    # a constant environment must come back exactly up to float rounding and half-float storage
    "white_furnace": 0.005,  # the 0.5%
    # GGX mips vs the brute-force texel sum: the target at every mip on every shared HDRI
    "specular_mean": 0.02,
    # auto irradiance vs the brute-force cosine sum: the target on every shared HDRI
    "irradiance_auto_mean": 0.01,
    # 'direct' irradiance: measured 0.016-0.09% on the shared HDRIs (8192 centroid clusters); 3x margin
    "irradiance_direct_mean": 0.003,
    # flux of the area-weighted equirect -> cube resample (2x2 sub-texels, bilinear): measured -0.35%
    # on rooitou_park, whose 1-2-texel sun holds 68% of the flux; the mip pyramid adds ~1e-8
    "resample_energy": 0.005,
    # the split-sum table vs an independent quadrature (spot values, 1024 Hammersley VNDF samples)
    "brdf_spot": 0.005,
}


def relative_errors(estimate, reference):
    """Per-row |estimate - reference|_1 / |reference|_1: (R,) float64 for (R, C) inputs."""
    estimate = np.asarray(estimate, dtype=np.float64)
    reference = np.asarray(reference, dtype=np.float64)
    return np.abs(estimate - reference).sum(axis=1) / np.maximum(np.abs(reference).sum(axis=1), 1e-300)


def mean_relative_error(estimate, reference, weights=None):
    """Solid-angle-weighted (or plain) mean of ``relative_errors``: float."""
    return float(np.average(relative_errors(estimate, reference), weights=weights))
