"""Adaptive supersampling (project(adaptive=tolerance)): one ray a texel, S x S rays only where that
map bends by more than the tolerance. Checked against the full S x S bake and the one-ray bake of
the same scene, with real Embree."""

import numpy as np
import pytest

from baker.projection import project
from fixtures import SAMPLES, angles_deg, grid

TOLERANCE = 0.25  # degrees, the config default
CREASE_X = 0.37  # a grid column of the 300-cell high-poly: an exact crease


def creased(x, y):
    """A gentle wave plus a crease along x = CREASE_X, where the slope in x jumps by 0.06."""
    k, a = 2 * np.pi, 0.01
    h = a * np.sin(k * x) * np.cos(k * y)
    hx, hy = a * k * np.cos(k * x) * np.cos(k * y), -a * k * np.sin(k * x) * np.sin(k * y)
    return h + 0.03 * np.abs(x - CREASE_X), hx + 0.03 * np.sign(x - CREASE_X), hy


@pytest.fixture(scope="module")
def scene():
    return grid(4), grid(300, creased)


def bakes(low, high, **kwargs):
    """(adaptive, full S x S, one ray a texel) results of the same bake. The rule is 'first' unless
    asked: 'nearest' picks its casting side from a different map in each bake, which moves the
    ray origins and so the float32 rounding (within 1e-3 deg, see test_nearest_rule_too)."""
    kwargs = dict(dict(height=128, width=128, front=0.1, back=0.1, padding=0, rule="first"), **kwargs)
    s = kwargs.pop("supersample", 4)
    return (project(low, high, supersample=s, adaptive=TOLERANCE, **kwargs),
            project(low, high, supersample=s, adaptive=0.0, **kwargs),
            project(low, high, supersample=1, **kwargs))


def sources(adaptive, full, centre, keys):
    """Per texel: which bake the adaptive one took its values from, bit for bit (all ``keys``
    together). Returns (from_full, from_centre) (H, W) bool."""
    def same(a, b):
        pairs = [(getattr(a, k), getattr(b, k)) for k in keys]
        return np.all([np.all((x == y).reshape(x.shape[0], x.shape[1], -1), axis=-1) for x, y in pairs], axis=0)
    return same(adaptive, full), same(adaptive, centre)


@pytest.mark.parametrize("ray", ["first", "cage"])
def test_each_texel_is_the_full_bake_or_its_centre_ray(scene, ray):
    low, high = scene
    options = dict(rule="first") if ray == "first" else dict(
        rule=None, cage_positions=low["positions"] + [0.0, 0.0, 0.1])
    adaptive, full, centre = bakes(low, high, normal=dict(space="tangent"), distance=True, **options)
    from_full, from_centre = sources(adaptive, full, centre, ("normal", "distance"))
    covered = full.covered
    assert (from_full | from_centre)[covered].all()
    m = adaptive.metrics
    refined = covered & from_full & ~from_centre
    assert 0.02 < m["refined_fraction"] < 0.9, m["refined_fraction"]
    assert np.count_nonzero(refined) <= m["refined_texels"]
    assert m["rays"] < 0.9 * full.metrics["rays"], (m["rays"], full.metrics["rays"])
    # the texels the crease runs through are sampled S x S, and there it matters: the one-ray
    # value is off by more than the tolerance allows
    column = int(CREASE_X * 128)
    crease = (slice(4, -4), slice(column, column + 1))
    assert from_full[crease].all()
    gap = angles_deg(full.normal[crease] * 2 - 1, centre.normal[crease] * 2 - 1)
    assert gap.max() > TOLERANCE / 4, gap.max()


def test_smooth_texels_stay_within_a_quarter_of_the_tolerance(scene):
    low, high = scene
    adaptive, full, _ = bakes(low, high, normal=dict(space="tangent"), distance=True)
    err = angles_deg(adaptive.normal * 2 - 1, full.normal * 2 - 1)[full.covered]
    # the bound of _smooth_texels: a field bending by a across a texel has its S x S mean within
    # a / 4 of its centre value (measured here: max 0.012 deg)
    assert err.max() <= TOLERANCE / 4, err.max()
    # distances: the same bend of the height field, over the texel spacing (1/128)
    gap = np.abs(adaptive.distance - full.distance)[full.covered]
    assert gap.max() <= np.tan(np.radians(TOLERANCE)) / 4 / 128, gap.max()


def test_distance_only_bakes_refine_on_hit_normals_and_heights(scene):
    low, high = scene
    adaptive, full, centre = bakes(low, high, distance=True)
    from_full, from_centre = sources(adaptive, full, centre, ("distance",))
    covered = full.covered
    assert (from_full | from_centre)[covered].all()
    assert 0.02 < adaptive.metrics["refined_fraction"] < 0.9


def test_nearest_rule_too(scene):
    low, high = scene
    adaptive, full, centre = bakes(low, high, normal=dict(space="tangent"), distance=True, rule="nearest")
    covered = full.covered
    to_full = angles_deg(adaptive.normal * 2 - 1, full.normal * 2 - 1)[covered]
    to_centre = angles_deg(adaptive.normal * 2 - 1, centre.normal * 2 - 1)[covered]
    assert np.minimum(to_full, to_centre).max() < 1e-3
    assert to_full.max() <= TOLERANCE / 4


def test_misses_and_island_borders_are_refined():
    low = grid(4)
    high = grid(20, None, 0.0, 0.5)  # covers x in [0, 0.5] only
    adaptive, full, centre = bakes(low, high, height=64, width=64, normal=dict(space="tangent"))
    m, f = adaptive.metrics, full.metrics
    assert m["missed_texels"] == f["missed_texels"]
    # the miss counts are those of the full bake: every sub-sample counted, the misses all in
    # refined texels
    assert (m["sample_rays"], m["missed_rays"]) == (f["sample_rays"], f["missed_rays"])
    assert m["rays"] < 0.7 * f["rays"]  # the hit half is flat: its texels keep their centre ray
    assert abs(m["missed_texel_fraction"] - 0.5) < 0.02
    # every texel whose centre ray missed, and the border column beside them, took S x S rays
    from_full, _ = sources(adaptive, full, centre, ("normal",))
    assert from_full.all()
    assert 0.5 < m["refined_fraction"] < 0.6, m["refined_fraction"]


def test_adaptive_bakes_do_not_depend_on_threads_or_tiles(scene):
    low, high = scene
    kwargs = dict(height=96, width=80, supersample=3, front=0.1, back=0.1, adaptive=TOLERANCE,
                  normal=dict(space="object"), distance=True, rule="first")
    runs = [project(low, high, threads=1, **kwargs), project(low, high, threads=2, tile=17, **kwargs),
            project(low, high, threads=2, tile=5, **kwargs)]
    for run in runs[1:]:
        assert np.array_equal(run.normal, runs[0].normal)
        assert np.array_equal(run.distance, runs[0].distance)


def test_one_sample_ignores_the_tolerance_and_bad_values_are_errors(scene):
    low, high = scene
    kwargs = dict(height=32, width=32, supersample=1, front=0.1, back=0.1, normal=dict(space="tangent"))
    one = project(low, high, adaptive=TOLERANCE, **kwargs)
    assert one.metrics["adaptive"] == 0.0 and one.metrics["refined_fraction"] == 1.0
    assert np.array_equal(one.normal, project(low, high, **kwargs).normal)
    for bad in (-1.0, 90.0, float("nan")):
        with pytest.raises(ValueError, match="adaptive"):
            project(low, high, adaptive=bad, **dict(kwargs, supersample=2))


def test_on_a_scanned_mesh_the_adaptive_map_tracks_the_full_one():
    """The bunny scan (69k faces, bumpy everywhere) onto its 1k-face low-poly at 1024^2."""
    from baker.io.mesh import load_mesh
    from baker.mesh import smooth_normals
    from baker.tangents import compute_tangents

    folder = SAMPLES / "bunny"
    low_mesh, high_mesh = load_mesh(folder / "bunny_low_1k_uv.obj"), load_mesh(folder / "stanford-bunny_full.obj")
    normals = smooth_normals(low_mesh.positions, low_mesh.faces)
    tangents, faces, vertex_map, _ = compute_tangents(low_mesh.positions, low_mesh.faces, normals, low_mesh.uv)
    low = dict(positions=low_mesh.positions[vertex_map], faces=faces, normals=normals[vertex_map],
               uv=low_mesh.uv[vertex_map], tangents=tangents)
    high = dict(positions=high_mesh.positions, faces=high_mesh.faces)
    adaptive, full, _ = bakes(low, high, height=1024, width=1024, front=0.00438, back=0.00438,
                              normal=dict(space="tangent"))
    covered = full.covered
    err = angles_deg(adaptive.normal * 2 - 1, full.normal * 2 - 1)[covered]
    # bumps smaller than a texel, which the one-ray map cannot see, put a few texels past
    # TOLERANCE / 4 (measured: p99 0.028 deg, max 0.12 deg; 22% of the texels smooth at 1024^2)
    assert np.percentile(err, 99) <= TOLERANCE / 4, np.percentile(err, 99)
    assert err.max() <= TOLERANCE, err.max()
    assert adaptive.metrics["refined_fraction"] < 0.9
    # the reported miss fraction estimates the full bake's (not the refined texels' own)
    m, f = adaptive.metrics, full.metrics
    assert m["sample_rays"] == f["sample_rays"]
    assert abs(m["miss_fraction"] - f["miss_fraction"]) <= 0.05 * f["miss_fraction"] + 1e-5, (m, f)
