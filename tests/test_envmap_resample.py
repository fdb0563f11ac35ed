"""Area-weighted resampling: round trips, energy, seams (cube edges at every mip, equirect wrap)."""

import numpy as np
import pytest

from baker.envmap import projections as proj
from baker.envmap import specular
from baker.envmap.budgets import TOLERANCES
from baker.envmap.resample import CubeMap, EquirectMap, energy, reduce_cube, resample
from baker.io.images import read_image
from fixtures import HDRI


def smooth_radiance(dirs):
    """A smooth, positive, direction-dependent test sky (RGB): bands up to l = 3, range ~0.3..2.3."""
    x, y, z = dirs[..., 0], dirs[..., 1], dirs[..., 2]
    return np.stack([1.0 + 0.8 * y + 0.3 * x * z, 1.2 + 0.5 * x * y * z + 0.4 * z, 0.9 + 0.6 * x + 0.2 * (3 * y * y - 1)], axis=-1)


def analytic_equirect(height):
    return EquirectMap(smooth_radiance(proj.equirect_texel_dirs(height, 2 * height)).astype(np.float32))


@pytest.fixture(scope="module")
def rooitou():
    return EquirectMap(read_image(HDRI / "rooitou_park_1k.hdr"))


def test_every_projection_reproduces_a_smooth_sky():
    """Each output texel ~ the sky at its centre: a smooth sky's box average differs from the centre value
    by O(texel^2) ~ 1e-3 at these sizes; bilinear reads of a 256-row source add ~1e-4."""
    env = analytic_equirect(256)
    cube = resample(env, "cube", 32)
    assert np.abs(cube - smooth_radiance(proj.cube_texel_dirs(32))).max() < 5e-3
    sphere = resample(env, "sphere", 64)[0]
    s, t = np.meshgrid((np.arange(64) + 0.5) / 64, 1 - (np.arange(64) + 0.5) / 64)
    dirs, inside = proj.sphere_st_to_dir(s, t)
    # texels straddling the rim average a whole ring of directions; compare the inner disc (r < 0.9)
    inner = (2 * s - 1) ** 2 + (2 * t - 1) ** 2 < 0.81
    assert np.abs(sphere[inner] - smooth_radiance(dirs[inner])).max() < 2e-2  # the disc edge compresses ~4x
    assert (sphere[~inside & ~(((2 * s - 1) ** 2 + (2 * t - 1) ** 2) < 1.05)] == 0).all()
    front, back = resample(env, "paraboloid", 64)
    for hemisphere, image in ((0, front), (1, back)):
        dirs, inside = proj.paraboloid_st_to_dir(hemisphere, s, t)
        inner = (2 * s - 1) ** 2 + (2 * t - 1) ** 2 < 0.81
        assert np.abs(image[inner] - smooth_radiance(dirs[inner])).max() < 5e-3


def box_average_equirect(height, width, supersample=16):
    """The exact solid-angle average of smooth_radiance over each equirect texel (16 x 16 sub-texels)."""
    offsets = (np.arange(supersample) + 0.5) / supersample
    u = (np.arange(width)[None, :, None] + offsets[None, None, :]) / width
    v = (np.arange(height)[:, None, None] + offsets[None, None, :]) / height
    dirs = proj.equirect_uv_to_dir(u[:, :, None, :], v[:, :, :, None])  # (H, W, ss_v, ss_u, 3)
    weight = np.sin(np.pi * v)[:, :, :, None] * np.ones_like(u)[:, :, None, :]
    values = smooth_radiance(dirs)
    return (values * weight[..., None]).sum(axis=(2, 3)) / weight.sum(axis=(2, 3))[..., None]


def test_equirect_cube_equirect_error_bound_on_a_smooth_sky():
    """A band-limited sky survives equirect (512 x 256) -> cube (64) -> equirect (128 x 64), compared with
    its exact average over each output texel: every step is a box over its texel (+ the source's
    bilinear tent), which moves a smooth sky by O(texel^2) ~ 1e-3."""
    env = analytic_equirect(256)
    cube = CubeMap(resample(env, "cube", 64))
    back = resample(cube, "equirect", 64, 128)[0]
    assert np.abs(back - box_average_equirect(64, 128)).max() < 2e-3


@pytest.mark.parametrize("name", ["rooitou_park", "studio_small_03", "potsdamer_platz"])
def test_equirect_cube_equirect_error_bound_on_hdris(name):
    """equirect (512 x 256) -> cube (128) -> equirect (256 x 128) against the source's own 256 x 128 box
    pyramid level. The per-texel relative error has a heavy tail (a dark texel beside a 1000x
    brighter one takes a large relative error from half a texel of extra blur), so the bound is on
    the median: <= 2% (measured 0.7-1.1%); the flux is kept within twice the one-resample tolerance
    (two resamples; measured -0.8% on rooitou_park's sun)."""
    source = EquirectMap(EquirectMap(read_image(HDRI / f"{name}_1k.hdr")).levels[1])
    cube = CubeMap(resample(source, "cube", 128))
    back = resample(cube, "equirect", 128, 256)[0]
    target = source.levels[1]
    error = np.abs(back - target).sum(-1) / np.maximum(target.sum(-1), 1e-12)
    assert np.median(error) < 0.02
    luminance = [0.2126, 0.7152, 0.0722]
    assert abs(energy(EquirectMap(back)) @ luminance / (energy(source) @ luminance) - 1) < 2 * TOLERANCES["resample_energy"]


def test_energy_source_cube_and_every_mip(rooitou):
    """int L dw: source vs the cube (area-weighted resample; sun-dominated, see TOLERANCES) and every
    level of the solid-angle-weighted pyramid (exact up to float32 rounding, 1e-6)."""
    source = energy(rooitou)
    cube = CubeMap(resample(rooitou, "cube", 256))
    assert np.abs(energy(cube) / source - 1).max() < TOLERANCES["resample_energy"]
    for level in range(1, len(cube.levels)):
        assert np.abs(energy(cube, level) / energy(cube) - 1).max() < 1e-6
    for level in range(1, len(rooitou.levels)):
        assert np.abs(energy(rooitou, level) / source - 1).max() < 1e-6


def test_energy_of_every_specular_mip(rooitou):
    """A normalised zonal convolution keeps int L dw. The stored mips are texel-centre values, so their
    texel sum is a quadrature of the (smooth) prefiltered field: measured within 0.12% for faces of
    4 x 4 and larger on all three HDRIs (bound 0.2%), 0.36% for 2 x 2 (24 points; bound 1%) and 2.6%
    for 1 x 1 (a 6-point rule; bound 4%). Mip 0 is the resample (its own tolerance)."""
    source = EquirectMap(rooitou.levels[1])
    mips, info = specular.prefilter_specular(source, size=64)
    tolerance = {64: TOLERANCES["resample_energy"], 32: 2e-3, 16: 2e-3, 8: 2e-3, 4: 2e-3, 2: 1e-2, 1: 4e-2}
    for faces in mips:
        ratio = energy(CubeMap(faces)) @ [0.2126, 0.7152, 0.0722] / (energy(source) @ [0.2126, 0.7152, 0.0722])
        assert abs(ratio - 1) < tolerance[faces.shape[1]], (faces.shape[1], ratio)


def _edge_pairs(size):
    """Flat indices (a, b) of texels facing each other across all 12 cube edges, and of a's inner neighbour."""
    dirs = proj.cube_texel_dirs(size).reshape(-1, 3)
    index = np.arange(6 * size * size).reshape(6, size, size)
    edge = np.concatenate([index[:, 0, :], index[:, -1, :], index[:, :, 0], index[:, :, -1]], axis=1).ravel()
    inner = np.concatenate([index[:, 1, :], index[:, -2, :], index[:, :, 1], index[:, :, -2]], axis=1).ravel()
    # the texel across the edge: step one texel outwards on the face plane and look it up
    face, s, t = proj.dir_to_face_st(dirs[edge])
    step = np.stack([s - 0.5, t - 0.5], -1)
    out = np.where(np.abs(step[:, 0:1]) >= np.abs(step[:, 1:2]), [[1.0, 0.0]], [[0.0, 1.0]]) * np.sign(step) / size
    beyond = proj.face_st_to_dir(face, s + out[:, 0], t + out[:, 1])
    f2, s2, t2 = proj.dir_to_face_st(beyond)
    across = f2 * size * size + np.clip((t2 * size).astype(int), 0, size - 1) * size + np.clip((s2 * size).astype(int), 0, size - 1)
    keep = f2 != face
    return edge[keep], across[keep], inner[keep]


def test_cube_faces_agree_along_shared_edges_at_every_mip(rooitou):
    """No seams: the jump between texels facing each other across a cube edge is no larger than the
    jump between the edge texel and its neighbour inside the same face (x 1.5 + 0.2% slack). A seam
    (a mis-oriented or offset face) gives jumps of the size of the image's own contrast (~100%)."""
    source = EquirectMap(rooitou.levels[1])
    mips, _ = specular.prefilter_specular(source, size=64)
    for m, faces in enumerate(mips):
        size = faces.shape[1]
        if size < 4:
            continue
        flat = faces.reshape(-1, 3).astype(np.float64) @ [0.2126, 0.7152, 0.0722]
        a, b, inner = _edge_pairs(size)
        scale = np.maximum(flat[a], 1e-12)
        across = np.abs(flat[a] - flat[b]) / scale
        within = np.abs(flat[a] - flat[inner]) / scale
        assert across.mean() <= 1.5 * within.mean() + 2e-3, (m, across.mean(), within.mean())


def test_equirect_wrap_has_no_seam():
    """Columns wrap: a sky that is continuous across u = 0/1 resamples to a cube with no jump on -Z."""
    env = analytic_equirect(128)
    cube = resample(env, "cube", 32)
    nz = cube[5]  # the u = 0/1 wrap runs down the middle column of the -Z face
    expected = smooth_radiance(proj.cube_texel_dirs(32)[5])
    assert np.abs(nz - expected).max() < 5e-3


def test_reduce_cube_is_area_weighted():
    """2x2 reduction weights texels by solid angle: a constant stays constant, flux is kept exactly."""
    faces = np.random.default_rng(3).random((6, 8, 8, 3)).astype(np.float32)
    reduced = reduce_cube(faces)
    assert np.allclose(reduce_cube(np.ones((6, 8, 8, 1), np.float32)), 1.0, atol=1e-6)
    assert np.allclose(energy(CubeMap(reduced)), energy(CubeMap(faces)), rtol=1e-6)
