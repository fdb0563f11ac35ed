"""Normal-map bakes on analytic scenes (closed forms with stated tolerances), with real Embree."""

import numpy as np
import pytest

from baker.projection import bake_normal_map
from baker.conventions import decode_normals
from baker.texels import interpolate, rasterize_uv
from fixtures import angles_deg, grid, sines

# a displaced grid's smooth normals are exact at the vertices and interpolated between them; at
# 512^2 with 4 samples the stated budgets (issue 3) are mean <= 0.5 deg, p99 <= 2 deg
MEAN_DEG, P99_DEG = 0.5, 2.0
ENCODE_TOL = 1e-5  # float32 colours of an exact (0, 0, 1) normal


def bump(x, y):
    """A gentle bump for a curved low-poly (non-trivial tangent frames)."""
    h = 0.15 * np.sin(np.pi * x) * np.sin(np.pi * y)
    return h, 0.15 * np.pi * np.cos(np.pi * x) * np.sin(np.pi * y), 0.15 * np.pi * np.sin(np.pi * x) * np.cos(np.pi * y)


def texel_centres(height, width):
    """Texel-centre UVs, (H, W, 2)."""
    from baker.conventions import texel_centers_uv

    return texel_centers_uv(height, width)


@pytest.fixture(scope="module")
def flat_low():
    return grid(4)


@pytest.fixture(scope="module")
def displaced_high():
    return grid(300, sines)


def test_displaced_grid_matches_analytic_normals(flat_low, displaced_high):
    size = 512
    image, covered, metrics = bake_normal_map(flat_low, displaced_high, height=size, width=size,
                                              supersample=2, front=0.1, back=0.1)
    assert covered.all() and metrics["miss_fraction"] == 0
    baked = decode_normals(image)
    uv = texel_centres(size, size)
    _, hx, hy = sines(uv[..., 0], uv[..., 1])
    expected = np.stack([-hx, -hy, np.ones_like(hx)], -1)  # tangent frame = world frame here
    inner = (slice(4, -4), slice(4, -4))
    err = angles_deg(baked[inner], expected[inner])
    assert err.mean() <= MEAN_DEG, err.mean()
    assert np.percentile(err, 99) <= P99_DEG, np.percentile(err, 99)


def test_identity_bake_is_flat():
    low = grid(12, bump)
    image, covered, metrics = bake_normal_map(low, low, height=96, width=96, supersample=2,
                                              front=0.01, back=0.01)
    assert covered.all() and metrics["miss_fraction"] == 0
    assert np.abs(image - np.array([0.5, 0.5, 1.0])).max() < ENCODE_TOL


def test_tangent_map_decodes_to_object_map():
    low = grid(10, bump)
    high = grid(120, lambda x, y: tuple(a + b for a, b in zip(bump(x, y), sines(x, y, 0.01))))
    size = 128
    kwargs = dict(height=size, width=size, supersample=2, front=0.05, back=0.05)
    tangent_map, covered, _ = bake_normal_map(low, high, space="tangent", **kwargs)
    object_map, _, _ = bake_normal_map(low, high, space="object", **kwargs)
    # the frame at each texel centre, built from the exported vertex tangents as an engine does
    tile = next(rasterize_uv(low["uv"], low["faces"], size, size, supersample=1, tile=size))
    face, bary = tile.face[..., 0].ravel(), tile.bary[..., 0, :].reshape(-1, 2)
    n = interpolate(low["normals"], low["faces"], face, bary)
    t = interpolate(low["tangents"][:, :3], low["faces"], face, bary)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    t -= np.sum(t * n, axis=1, keepdims=True) * n
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    b = np.cross(n, t)  # w = +1
    ts = decode_normals(tangent_map).reshape(-1, 3)
    decoded = ts[:, :1] * t + ts[:, 1:2] * b + ts[:, 2:] * n
    err = angles_deg(decoded, decode_normals(object_map).reshape(-1, 3))
    assert err.mean() <= 0.5 and err.max() < 3.0, (err.mean(), err.max())


def test_directx_is_opengl_with_green_inverted(flat_low):
    high = grid(60, sines)
    kwargs = dict(height=64, width=64, supersample=1, front=0.1, back=0.1)
    gl, _, _ = bake_normal_map(flat_low, high, convention="opengl", **kwargs)
    dx, _, _ = bake_normal_map(flat_low, high, convention="directx", **kwargs)
    assert np.array_equal(gl[..., [0, 2]], dx[..., [0, 2]])
    assert np.abs(dx[..., 1] - (1.0 - gl[..., 1])).max() < 1e-6
    assert np.abs(gl[..., 1] - 0.5).max() > 0.1  # the map is not trivially flat


def test_half_covering_high_reports_half_misses(flat_low):
    high = grid(20, None, 0.0, 0.5)  # covers x in [0, 0.5] only
    image, covered, metrics = bake_normal_map(flat_low, high, height=64, width=64, supersample=2,
                                              front=0.05, back=0.05)
    assert abs(metrics["miss_fraction"] - 0.5) < 0.02
    assert abs(metrics["missed_texel_fraction"] - 0.5) < 0.02
    assert metrics["unfilled_texels"] == 0
    assert metrics["missed_texels"] <= metrics["texels_with_misses"] <= metrics["missed_texels"] + 64
    # missed texels are filled from the hit ones: flat everywhere
    assert np.abs(image - np.array([0.5, 0.5, 1.0])).max() < ENCODE_TOL


def test_reproducible_across_threads_tiles_and_runs(flat_low, tmp_path):
    from baker.io.images import write_image

    high = grid(80, sines)
    kwargs = dict(height=96, width=80, supersample=2, front=0.1, back=0.1)
    runs = [bake_normal_map(flat_low, high, threads=1, **kwargs),
            bake_normal_map(flat_low, high, threads=2, tile=17, **kwargs),
            bake_normal_map(flat_low, high, threads=2, **kwargs)]
    files = []
    for k, (image, _, _) in enumerate(runs):
        assert np.array_equal(image, runs[0][0])
        path = tmp_path / f"normal{k}.png"
        write_image(path, image, fmt="png16")
        files.append(path.read_bytes())
    assert files[0] == files[1] == files[2]


def test_nearest_rule_ignores_outlying_geometry(flat_low):
    """A base plane just under the low plus a tilted plate high above half of it: the 'nearest'
    rule keeps the base normal, 'first' (a Blender-style extrusion) picks the plate up."""
    base = grid(4)
    base["positions"] = base["positions"] - [0.0, 0.0, 0.005]
    plate = grid(4, None, 0.0, 0.5)
    tilt = np.radians(30)
    plate["positions"] = plate["positions"] + np.c_[np.zeros(25), np.zeros(25), 0.06 + 0.02 * plate["positions"][:, 0]]
    plate["normals"] = np.tile([-np.sin(tilt), 0.0, np.cos(tilt)], (25, 1))
    high = dict(positions=np.concatenate([base["positions"], plate["positions"]]),
                faces=np.concatenate([base["faces"], plate["faces"] + 25]),
                normals=np.concatenate([base["normals"], plate["normals"]]))
    kwargs = dict(height=32, width=32, supersample=1, front=0.1, back=0.1, padding=0)
    nearest, _, _ = bake_normal_map(flat_low, high, rule="nearest", **kwargs)
    first, _, _ = bake_normal_map(flat_low, high, rule="first", **kwargs)
    assert np.abs(nearest - [0.5, 0.5, 1.0]).max() < ENCODE_TOL
    left = decode_normals(first[:, :15])
    assert np.allclose(left, plate["normals"][0], atol=1e-5)


def test_cage_casts_from_the_cage(flat_low):
    high = grid(60, sines)
    cage = flat_low["positions"] + [0.0, 0.0, 0.1]
    kwargs = dict(height=48, width=48, supersample=1, back=0.1)
    with_cage, _, metrics = bake_normal_map(flat_low, high, front=0.0, cage_positions=cage, **kwargs)
    first, _, _ = bake_normal_map(flat_low, high, front=0.1, rule="first", **kwargs)
    assert metrics["rule"] == "cage"
    assert np.abs(with_cage - first).max() < 1e-5


def test_face_normals_option_on_a_faceted_high(flat_low):
    """A two-facet roof: 'face' gives exactly the facet normals, 'smooth' blends them at the ridge."""
    positions = np.array([[0, 0, 0], [0.5, 0, 0.1], [1, 0, 0], [0, 1, 0], [0.5, 1, 0.1], [1, 1, 0]], float)
    positions[:, 2] -= 0.05
    faces = np.array([[0, 1, 4], [0, 4, 3], [1, 2, 5], [1, 5, 4]])
    high = dict(positions=positions, faces=faces)
    image, _, _ = bake_normal_map(flat_low, high, height=32, width=32, supersample=1, front=0.2,
                                  back=0.2, high_normals="face", padding=0)
    n = decode_normals(image)
    left = np.array([-0.1, 0.0, 0.5]) / np.linalg.norm([-0.1, 0.0, 0.5])
    assert np.allclose(n[:, :15], left, atol=1e-5) and np.allclose(n[:, 17:] * [-1, 1, 1], left, atol=1e-5)


def test_sharp_edges_of_a_smooth_high_stay_sharp(flat_low):
    """A finely tessellated roof (two planes meeting at 90 deg): its smooth vertex normals split at
    the ridge (sharp_angle 60), so the map is the exact plane normal up to the ridge texel; without
    the split (None) the ridge vertices' averaged normal smears it over the cells beside it."""
    def roof(x, y):
        return 0.25 - np.abs(x - 0.5), -np.sign(x - 0.5), np.zeros_like(x)

    high = grid(20, roof)  # the ridge x = 0.5 is a vertex column; cells 1/20 = 3.2 texels wide
    high.pop("normals")  # let the bake build its own smooth normals
    kwargs = dict(height=64, width=64, supersample=2, front=0.3, back=0.3, padding=0)
    split = decode_normals(bake_normal_map(flat_low, high, sharp_angle=60, **kwargs)[0])
    smooth = decode_normals(bake_normal_map(flat_low, high, sharp_angle=None, **kwargs)[0])
    left = np.array([-1.0, 0.0, 1.0]) / np.sqrt(2.0)  # the x < 0.5 plane z = x - 1/4
    beside = slice(26, 31)  # the texels of x in [0.41, 0.48]: within two cells of the ridge
    assert angles_deg(split[:, beside], left).max() < 1e-3
    assert angles_deg(smooth[:, beside], left).max() > 10.0
    assert angles_deg(split[:, 33:38] * [-1, 1, 1], left).max() < 1e-3


def test_padding_and_background():
    """A UV layout on the left half only: `padding` texels beyond it are filled, the rest is flat."""
    low = grid(4)
    low["uv"] = low["uv"] * [0.5, 1.0]
    high = grid(40, sines)
    image, covered, metrics = bake_normal_map(low, high, height=32, width=64, supersample=1,
                                              front=0.1, back=0.1, padding=4)
    assert covered[:, :32].all() and not covered[:, 32:].any()
    assert metrics["covered_texels"] == 32 * 32
    assert np.array_equal(image[:, 32:36], np.repeat(image[:, 31:32], 4, axis=1))
    assert np.all(image[:, 36:] == np.array([0.5, 0.5, 1.0], np.float32))


def test_metrics_and_options(flat_low):
    high = grid(20, sines)
    _, _, metrics = bake_normal_map(flat_low, high, height=16, width=16, supersample=2, front=0.1, back=0.1)
    # 'nearest': one ray a sample, two more where it met the unexpected side, and 2 rays for each
    # of the side map's (16 * 2 / 8)^2 cells
    assert metrics["sample_rays"] == 16 * 16 * 4
    assert metrics["sample_rays"] <= metrics["rays"] <= 3 * metrics["sample_rays"] + 2 * 16
    _, _, first = bake_normal_map(flat_low, high, height=16, width=16, supersample=2, front=0.1,
                                  back=0.1, rule="first")
    assert first["rays"] == first["sample_rays"]
    assert metrics["covered_texels"] == 256 and metrics["overlap_fraction"] == 0.0
    assert metrics["embree_time_s"] > 0 and metrics["rays_per_s"] > 0
    # embree_time_s: the calls of this bake, plus the BVH build only when the bake built it
    from baker.raycast import EmbreeCaster
    caster = EmbreeCaster(high["positions"], high["faces"])
    assert caster.build_seconds > 0
    before = caster.embree_seconds
    _, _, shared = bake_normal_map(flat_low, high, height=16, width=16, supersample=2, front=0.1,
                                   back=0.1, caster=caster)
    assert shared["embree_time_s"] == caster.embree_seconds - before
    for bad in (dict(space="world"), dict(convention="metal"), dict(high_normals="flat"),
                dict(space="object", convention="directx"), dict(rule="closest"),
                dict(rule="first", cage_positions=flat_low["positions"])):
        with pytest.raises(ValueError):
            bake_normal_map(flat_low, high, height=8, width=8, front=0.1, back=0.1, **bad)
    with pytest.raises(ValueError, match="tangents"):
        bake_normal_map({k: v for k, v in flat_low.items() if k != "tangents"}, high, height=8,
                        width=8, front=0.1, back=0.1)


def test_nearest_from_one_side_matches_the_two_ray_rule():
    """'nearest' casts one ray over the whole segment from the side a face's samples usually hit
    (and the two-ray rule where that ray met the other side): whatever the side, the hits are
    the two-ray rule's. Layers on both sides of the samples, random normals and segments."""
    from baker.projection import _cast, _nearest_two_rays
    from baker.raycast import EmbreeCaster

    layers = [grid(6, None) for _ in range(3)]
    for layer, z in zip(layers, (-0.04, 0.015, 0.05)):
        layer["positions"] = layer["positions"] + [0.0, 0.0, z]
    high = dict(positions=np.concatenate([l["positions"] for l in layers]),
                faces=np.concatenate([l["faces"] + 49 * k for k, l in enumerate(layers)]))
    caster = EmbreeCaster(high["positions"], high["faces"])
    rng = np.random.default_rng(8)
    n = 4000
    position = np.stack([rng.uniform(0.05, 0.95, n), rng.uniform(0.05, 0.95, n), rng.uniform(-0.03, 0.03, n)]).astype(np.float32)
    normal = (np.array([[0.0], [0.0], [1.0]]) + 0.3 * rng.normal(size=(3, n))).astype(np.float32)
    normal /= np.linalg.norm(normal, axis=0)
    attributes = np.concatenate([position, normal])
    # per-sample distances too (bake groups' own ray distances): one of the pairs below each
    pairs = ((0.06, 0.06), (0.02, 0.08), (0.1, 0.01), (0.0, 0.05), (0.05, 0.0))
    mixed = np.array(pairs)[rng.integers(0, len(pairs), n)].T
    for front, back in (*pairs, tuple(mixed)):
        expected = _nearest_two_rays(attributes, np.arange(n), caster, front, back)
        front32, back32 = (np.broadcast_to(np.asarray(d, np.float32), (n,)).copy() for d in (front, back))
        span = np.broadcast_to(np.asarray(front, np.float64) + back, (n,)).astype(np.float32)
        for side in (np.ones(n, np.float32), -np.ones(n, np.float32), np.where(rng.random(n) < 0.5, 1, -1).astype(np.float32)):
            # the one-ray cast as baker.projection._low_samples builds it: P + start n, side n
            start = np.where(side > 0, -back32, front32).astype(np.float32)
            origin = np.ascontiguousarray((position + start * normal).T)
            direction = np.ascontiguousarray((side * normal).T)
            got = _cast(attributes, dict(position=slice(0, 3), normal=slice(3, 6)), origin, direction, side,
                        dict(caster=caster, rule="nearest"), None, front32, back32, span.copy())
            hit = got[0] >= 0
            assert np.array_equal(hit, expected[0])
            assert np.array_equal(got[0][hit], expected[1][hit])
            assert np.abs(got[3][hit] - expected[4][hit]).max() < 1e-6
