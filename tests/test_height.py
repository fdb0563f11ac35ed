"""Height, displacement and hit maps from the projection (closed forms with stated tolerances).

The analytic pair is the normal-map tests' one: low = a flat grid with planar UVs (z = 0, normal
+z, so the signed distance along the normal is z itself), high = that grid displaced by a sum of
sines h(x, y) of amplitude A = 0.02. Budget (issue 4): |baked - h| <= 0.5% of A on covered texels
away from the border. The baked distance is the mean over a texel's sub-samples of the high-poly's
piecewise-linear surface (300 x 300 quads), so the reference is the mean of h at the sub-sample
points; the chord error of the quads is A (2 pi 3)^2 / (8 * 300^2) ~ 6e-4 A at worst.
"""

import numpy as np
import pytest

from baker.bakes.height import encode_height
from baker.projection import bake_normal_map, project
from baker.texels import sample_offsets
from fixtures import grid, sines

AMPLITUDE = 0.02
BUDGET = 0.005 * AMPLITUDE  # issue 4: within 0.5% of the amplitude
INNER = (slice(4, -4), slice(4, -4))  # away from the border (texels whose rays leave the high's edge)


@pytest.fixture(scope="module")
def pair():
    return grid(4), grid(300, lambda x, y: sines(x, y, AMPLITUDE))


def reference_heights(size, supersample):
    """Mean of h over each texel's sub-sample points (the map's UVs: u = x, v = y): (H, W)."""
    offsets = sample_offsets(supersample)  # (S*S, 2) x across, y down, in pixels
    cols = np.arange(size)[None, :, None] + offsets[None, None, :, 0]
    rows = np.arange(size)[:, None, None] + offsets[None, None, :, 1]
    u, v = cols / size, 1.0 - rows / size
    return sines(u, v, AMPLITUDE)[0].mean(axis=-1)


@pytest.mark.parametrize("rule", ["nearest", "first"])
def test_distance_matches_the_height_field(pair, rule):
    low, high = pair
    size = 256
    result = project(low, high, height=size, width=size, supersample=2, front=0.1, back=0.1,
                     rule=rule, distance=True)
    assert result.normal is None and result.hit_position is None
    assert result.covered.all() and result.metrics["miss_fraction"] == 0
    err = np.abs(result.distance - reference_heights(size, 2))[INNER]
    assert err.max() <= BUDGET, err.max() / AMPLITUDE
    m = result.metrics
    assert m["distance_min"] == result.distance.min() and m["distance_max"] == result.distance.max()


def test_cage_distance_is_measured_from_the_low_surface(pair):
    """A cage 0.1 above the flat low: rays start there, the distance is still h (positive up)."""
    low, high = pair
    size = 128
    cage = low["positions"] + [0.0, 0.0, 0.1]
    result = project(low, high, height=size, width=size, supersample=1, front=0.0, back=0.1,
                     cage_positions=cage, distance=True)
    err = np.abs(result.distance - reference_heights(size, 1))[INNER]
    assert err.max() <= BUDGET, err.max() / AMPLITUDE


def test_height_map_range_and_user_range(pair):
    low, high = pair
    size = 128
    result = project(low, high, height=size, width=size, supersample=2, front=0.1, back=0.1,
                     distance=True)
    distance, covered = result.distance, result.covered
    # default range: the covered texels' own, decoding gives the displacement back
    pixels, (lo, hi), clipped = encode_height(distance, covered)
    assert pixels.dtype == np.float32 and pixels.min() == 0.0 and pixels.max() == 1.0 and clipped == 0
    assert lo == distance[covered].min() and hi == distance[covered].max()
    assert -AMPLITUDE * 1.5 <= lo < 0 < hi <= AMPLITUDE * 1.5  # the field spans +-1.5 A
    decoded = lo + pixels.astype(np.float64) * (hi - lo)
    assert np.abs(decoded - distance).max() <= 1e-7 * (hi - lo) * 10  # float32 pixels
    assert np.abs(decoded - reference_heights(size, 2))[INNER].max() <= BUDGET
    # a user range shared by several assets: values map linearly, outside it they clip and count
    pixels, rng, clipped = encode_height(distance, covered, range=(-0.05, 0.05))
    assert rng == (-0.05, 0.05) and clipped == 0
    assert np.allclose(pixels, (distance + 0.05) / 0.1, atol=1e-6)
    pixels, rng, clipped = encode_height(distance, covered, range=(-0.01, 0.01))
    outside = covered & (np.abs(distance) > 0.01)
    assert clipped == int(outside.sum()) > 0
    assert np.all(pixels[distance > 0.01] == 1.0) and np.all(pixels[distance < -0.01] == 0.0)
    for bad in ((0.01, 0.01), (0.02, -0.02), (np.nan, 1.0)):
        with pytest.raises(ValueError):
            encode_height(distance, covered, range=bad)


def test_displacement_is_in_mesh_units(pair):
    """Scaling the whole scene by 10 scales the distances by 10 (no normalisation)."""
    low, high = pair
    big_low, big_high = dict(low), dict(high)
    big_low["positions"], big_high["positions"] = low["positions"] * 10, high["positions"] * 10
    kwargs = dict(height=64, width=64, supersample=1, distance=True)
    small = project(low, high, front=0.1, back=0.1, **kwargs).distance
    big = project(big_low, big_high, front=1.0, back=1.0, **kwargs).distance
    assert np.allclose(big, 10 * small, rtol=1e-4, atol=1e-6)


def test_hit_maps_lie_on_the_high_poly(pair):
    low, high = pair
    size = 128
    result = project(low, high, height=size, width=size, supersample=2, front=0.1, back=0.1,
                     hits=True)
    assert result.hit_valid.all()
    position, normal = result.hit_position, result.hit_normal
    # the mean hit of a texel's sub-samples: its (x, y) is the texel centre, z the mean height
    u = (np.arange(size) + 0.5) / size
    v = 1.0 - (np.arange(size) + 0.5) / size
    assert np.abs(position[..., 0] - u[None, :]).max() < 1e-6
    assert np.abs(position[..., 1] - v[:, None]).max() < 1e-6
    assert np.abs(position[..., 2] - reference_heights(size, 2))[INNER].max() <= BUDGET
    # shading normals: unit, close to the analytic normal of the field at the texel centre
    assert np.abs(np.linalg.norm(normal, axis=-1) - 1).max() < 1e-5
    _, hx, hy = sines(u[None, :], v[:, None], AMPLITUDE)
    expected = np.stack([-hx, -hy, np.ones_like(hx)], -1)
    expected /= np.linalg.norm(expected, axis=-1, keepdims=True)
    angle = np.degrees(np.arccos(np.clip(np.sum(normal * expected, axis=-1), -1, 1)))[INNER]
    assert angle.mean() < 0.1 and angle.max() < 0.5, (angle.mean(), angle.max())


def test_misses_are_filled_and_hits_masked():
    """A high covering only x < 0.5: distances on the right half are filled from the left, the
    hit maps say which texels really hit."""
    low = grid(4)
    high = grid(20, None, 0.0, 0.5)
    high["positions"] = high["positions"] + [0.0, 0.0, 0.03]
    result = project(low, high, height=32, width=32, supersample=2, front=0.05, back=0.05,
                     distance=True, hits=True, padding=0)
    valid = result.hit_valid
    assert valid[:, :15].all() and not valid[:, 17:].any()
    assert np.allclose(result.distance, 0.03, atol=1e-6)  # everywhere, filled or not
    assert np.all(result.hit_position[~valid] == 0) and np.all(result.hit_normal[~valid] == 0)
    assert abs(result.metrics["missed_texel_fraction"] - 0.5) < 0.07


def test_same_results_whatever_threads_and_tiles(pair):
    low, _ = pair
    high = grid(80, lambda x, y: sines(x, y, AMPLITUDE))
    kwargs = dict(height=96, width=80, supersample=2, front=0.1, back=0.1, distance=True, hits=True,
                  normal=dict(space="tangent", convention="opengl"))
    runs = [project(low, high, threads=1, **kwargs), project(low, high, threads=2, tile=17, **kwargs),
            project(low, high, threads=2, tile=5, **kwargs)]
    for key in ("normal", "distance", "hit_position", "hit_normal", "hit_valid", "covered"):
        for other in runs[1:]:
            assert np.array_equal(getattr(runs[0], key), getattr(other, key)), key


@pytest.mark.parametrize("rule", ["nearest", "first"])
def test_normal_map_is_the_same_with_or_without_distances_and_hits(pair, rule):
    low, high = pair
    kwargs = dict(height=64, width=64, supersample=2, front=0.1, back=0.1, rule=rule)
    alone, _, _ = bake_normal_map(low, high, **kwargs)
    both = project(low, high, normal=dict(space="tangent"), distance=True, hits=True, **kwargs)
    assert np.array_equal(alone, both.normal)
    object_alone, _, _ = bake_normal_map(low, high, space="object", **kwargs)
    object_both = project(low, high, normal=dict(space="object"), distance=True, **kwargs)
    assert np.array_equal(object_alone, object_both.normal)


def test_options_are_checked(pair):
    low, high = pair
    kwargs = dict(height=8, width=8, front=0.1, back=0.1)
    with pytest.raises(ValueError, match="nothing to bake"):
        project(low, high, **kwargs)
    with pytest.raises(ValueError, match="unknown normal option"):
        project(low, high, normal=dict(space="tangent", green="up"), **kwargs)
    # distance alone needs no tangents
    no_tangents = {k: v for k, v in low.items() if k != "tangents"}
    assert project(no_tangents, high, distance=True, **kwargs).distance.shape == (8, 8)
