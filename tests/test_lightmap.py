"""Light maps against closed forms (real Embree, real xatlas): a sun's cosine law, a point light's
inverse square, a box's shadow and its penumbra, a constant sky, a closed room, the bounce series
in a furnace sphere, leaks under a box, and bit-identical reruns."""

import json

import numpy as np
import pytest
import trimesh

from baker.config import Config
from baker.io.images import read_image
from baker.pipeline import run_job, verify_job
from fixtures import HDRI, write_obj


def plane(path, half=2.0, n=4):
    """A square in the XZ plane (y = 0) facing +Y, side 2 half."""
    x, z = np.meshgrid(np.linspace(-half, half, n + 1), np.linspace(-half, half, n + 1))
    positions = np.stack([x.ravel(), np.zeros(x.size), z.ravel()], axis=1)
    a = (np.arange(n)[None, :] + (n + 1) * np.arange(n)[:, None]).ravel()
    faces = np.concatenate([np.stack([a, a + n + 1, a + 1], 1), np.stack([a + 1, a + n + 1, a + n + 2], 1)])
    assert (np.cross(*(positions[faces[0, 1:]] - positions[faces[0, 0]]))[1]) > 0  # faces +Y
    return write_obj(path, positions, faces)


def box(path, extents, centre=(0, 0, 0), inward=False, open_bottom=False):
    mesh = trimesh.creation.box(extents=extents)
    faces = mesh.faces[:, ::-1] if inward else mesh.faces
    if open_bottom:
        faces = faces[mesh.face_normals[:, 1] > -0.5]
    return write_obj(path, mesh.vertices + np.asarray(centre), faces)


def bake(tmp_path, name="job", folder=None, **job):
    spec = {"name": name, "type": "lightmap", "size": 64, "samples": 16, "light_samples": 4, "bounces": 0, **job}
    config = Config.model_validate({"jobs": [spec]}).jobs[0]
    out = tmp_path / (folder or "out") / name
    run_job(config, base_dir=tmp_path, out_dir=out)
    lightmap, position = read_image(out / "lightmap.exr"), read_image(out / "position.exr")
    covered = lightmap[..., 3] > 0.5
    return config, out, lightmap[..., :3][covered].astype(np.float64), position[..., :3][covered].astype(np.float64)


def test_sun_follows_the_cosine_law(tmp_path):
    """E = E_perp cos theta on an open plane; a sun of apparent diameter alpha: E_perp cos theta (1 + cos(alpha/2)) / 2."""
    plane(tmp_path / "plane.obj")
    theta = np.radians(35)
    direction = [np.sin(theta), -np.cos(theta), 0.0]
    _, _, e, _ = bake(tmp_path, objects=[{"mesh": "plane.obj"}],
                      lights=[{"type": "sun", "direction": direction, "irradiance": 3.0, "angle": 0, "color": [1, 0.5, 0.25]}])
    np.testing.assert_allclose(e, np.tile(3.0 * np.cos(theta) * np.array([1, 0.5, 0.25]), (len(e), 1)), rtol=1e-6)
    _, _, e, _ = bake(tmp_path, "soft", objects=[{"mesh": "plane.obj"}], light_samples=64,
                      lights=[{"type": "sun", "direction": direction, "irradiance": 3.0, "angle": 20}])
    expected = 3.0 * np.cos(theta) * (1 + np.cos(np.radians(10))) / 2
    np.testing.assert_allclose(e, expected, rtol=4e-3)  # 64 stratified samples a texel
    np.testing.assert_allclose(e.mean(), expected, rtol=2e-4)


def test_point_light_inverse_square(tmp_path):
    """A point light of intensity I at height h: E = I h / (h^2 + x^2)^(3/2) at horizontal distance x."""
    plane(tmp_path / "plane.obj")
    h, intensity = 1.5, 10.0
    _, _, e, position = bake(tmp_path, objects=[{"mesh": "plane.obj"}],
                             lights=[{"type": "point", "position": [0.3, h, -0.2], "intensity": intensity}])
    x2 = (position[:, 0] - 0.3) ** 2 + (position[:, 2] + 0.2) ** 2
    np.testing.assert_allclose(e[:, 0], intensity * h / (h * h + x2) ** 1.5, rtol=1e-5)


def test_box_shadow_area_and_penumbra(tmp_path):
    """A 1 x 1 box floating 1 unit over the plane under a sun straight down: the shadow is the box's
    square within a texel along its outline; with a sun of diameter alpha the 10-90% penumbra is the
    width a disc takes to pass an edge, radius d tan(alpha / 2)."""
    plane(tmp_path / "plane.obj")
    box(tmp_path / "box.obj", [1, 0.2, 1], centre=[0, 1.1, 0])
    objects = [{"mesh": "plane.obj"}, {"mesh": "box.obj"}]
    _, _, e, position = bake(tmp_path, objects=objects, size=256,
                             lights=[{"type": "sun", "direction": [0, -1, 0], "irradiance": 1.0, "angle": 0}])
    ground = np.abs(position[:, 1]) < 1e-6
    texel = np.sqrt(16.0 / ground.sum() * 0.999)  # the plane's 16 units^2 over its texels (charts fill it nearly whole)
    shadow = ground & (e[:, 0] < 0.5)
    assert abs(shadow.sum() * texel**2 - 1.0) < 4 * 1.0 * texel  # the outline (4 units) a texel wide
    inside = ground & (np.abs(position[:, 0]) < 0.5 - texel) & (np.abs(position[:, 2]) < 0.5 - texel)
    assert (e[inside, 0] == 0).all() and (e[ground & ~shadow & (np.abs(position[:, 0]) > 0.5 + texel), 0] == 1).all()

    alpha, d = np.radians(12), 1.0  # the box's bottom face (y = 1) is 1 above the plane
    _, _, e, position = bake(tmp_path, "soft", objects=objects, size=256, light_samples=256,
                             lights=[{"type": "sun", "direction": [0, -1, 0], "irradiance": 1.0, "angle": 12}])
    ground = np.abs(position[:, 1]) < 1e-6
    strip = ground & (np.abs(position[:, 2]) < 0.2) & (position[:, 0] > 0)
    x, lit = position[strip, 0], e[strip, 0]
    order = np.argsort(x)
    x, lit = x[order], np.maximum.accumulate(lit[order])  # monotone across the edge at x = 0.5
    width = np.interp(0.9, lit, x) - np.interp(0.1, lit, x)
    h = np.linspace(0, 2, 20001)  # the share of a unit disc past a chord at distance 1 - h from its centre
    share = (np.arccos(1 - h) - (1 - h) * np.sqrt(np.maximum(2 * h - h * h, 0))) / np.pi
    expected = (np.interp(0.9, share, h) - np.interp(0.1, share, h)) * d * np.tan(alpha / 2)
    assert abs(width - expected) < 0.15 * expected + texel, (width, expected)


def test_constant_sky_over_an_open_plane_and_nothing_in_a_closed_room(tmp_path):
    """E = pi L under a constant sky (every cosine ray escapes); in a closed room (walls facing in)
    under the same sky and a sun: 0, with and without a bounce."""
    plane(tmp_path / "plane.obj")
    _, _, e, _ = bake(tmp_path, objects=[{"mesh": "plane.obj"}], sky={"color": [0.2, 0.3, 0.5]}, bounces=1)
    np.testing.assert_allclose(e, np.tile(np.pi * np.array([0.2, 0.3, 0.5]), (len(e), 1)), rtol=1e-6)
    box(tmp_path / "room.obj", [6, 3, 6], centre=[0, 1.4, 0], inward=True)
    for bounces in (0, 1):
        config, out, e, position = bake(tmp_path, f"room{bounces}", objects=[{"mesh": "room.obj"}],
                                        sky={"color": [1, 1, 1]}, bounces=bounces,
                                        lights=[{"type": "sun", "direction": [0.3, -1, 0.2], "irradiance": 5.0}])
        assert e.max() == 0.0
        assert json.loads((out / "report.json").read_text())["metrics"]["lightmap"]["leak_fraction"] == 0.0


def test_furnace_sphere_sums_the_bounce_series(tmp_path):
    """Inside a sphere of albedo rho lit by a point light at its centre every wall point sees the
    mean of the walls' radiance, so the mean irradiance after N bounces is E0 (1 - rho^(N+1)) / (1 - rho)."""
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=2.0)
    write_obj(tmp_path / "sphere.obj", sphere.vertices, sphere.faces[:, ::-1])  # facing in
    rho = 0.6
    means = {}
    for bounces in (0, 1, 3):
        _, _, e, _ = bake(tmp_path, f"b{bounces}", objects=[{"mesh": "sphere.obj", "albedo": [rho] * 3}], bounces=bounces,
                          samples=64, size=96, lights=[{"type": "point", "position": [0, 0, 0], "intensity": 4.0}])
        means[bounces] = e[:, 0].mean()
    for bounces in (1, 3):
        expected = (1 - rho ** (bounces + 1)) / (1 - rho)
        assert abs(means[bounces] / means[0] - expected) < 0.02 * expected, (bounces, means)


def test_texels_under_a_box_resting_on_the_plane_are_leaks(tmp_path):
    """The ground under a box that rests on it (open at the bottom) sees the box's back faces: those
    texels are leaks (their share of the covered texels is the metric), filled from their neighbours."""
    plane(tmp_path / "plane.obj")
    box(tmp_path / "box.obj", [1, 1, 1], centre=[0, 0.5, 0], open_bottom=True)
    config, out, e, position = bake(tmp_path, objects=[{"mesh": "plane.obj"}, {"mesh": "box.obj"}], size=128,
                                    sky={"color": [1, 1, 1]}, samples=32)
    report = json.loads((out / "report.json").read_text())
    under = (np.abs(position[:, 1]) < 1e-6) & (np.abs(position[:, 0]) < 0.5) & (np.abs(position[:, 2]) < 0.5)
    assert abs(report["metrics"]["lightmap"]["leak_fraction"] - under.sum() / len(position)) < 0.01
    assert any("inside other geometry" in w for w in report["warnings"])
    result = verify_job(config, base_dir=tmp_path, out_dir=out)
    assert {c["metric"] for c in result["checks"] if not c["passed"]} == {"leak_fraction"}


def test_reruns_and_thread_counts_are_bit_identical(tmp_path):
    from baker.lighting import Scene, Sky, irradiance
    from baker.raycast import EmbreeCaster

    plane(tmp_path / "plane.obj")
    box(tmp_path / "box.obj", [1, 0.5, 1], centre=[0, 0.6, 0])
    job = dict(objects=[{"mesh": "plane.obj"}, {"mesh": "box.obj", "albedo": [0.5, 0.7, 0.9]}], bounces=2,
               sky={"color": [0.2, 0.3, 0.5]}, lights=[{"type": "sun", "direction": [0.2, -1, 0.1], "angle": 5},
                                                       {"type": "rect", "position": [0, 2, 0], "size": [0.5, 0.5]}])
    bake(tmp_path, "a", "first", **job)
    bake(tmp_path, "a", "second", **job)
    for name in ("lightmap.exr", "display.png", "scene.glb"):
        assert (tmp_path / "first" / "a" / name).read_bytes() == (tmp_path / "second" / "a" / name).read_bytes(), name
    # the core with one and two threads
    sphere = trimesh.creation.icosphere(subdivisions=2)
    scene = Scene(sphere.vertices, sphere.faces, sphere.vertex_normals, np.full((len(sphere.faces), 3), 0.5),
                  np.zeros(len(sphere.faces), int), EmbreeCaster(sphere.vertices, sphere.faces))
    points = sphere.vertices * 1.0
    config = Config.model_validate({"jobs": [{"name": "x", "type": "lightmap", **job}]}).jobs[0]
    args = (scene, points, sphere.vertex_normals, sphere.vertex_normals, np.arange(len(points)), config.lights, Sky(color=(0.2, 0.3, 0.5)))
    one = irradiance(*args, bounces=2, samples=8, threads=1)[0]
    two = irradiance(*args, bounces=2, samples=8, threads=2)[0]
    assert np.array_equal(one, two) and one.max() > 0
    # a point's E depends on its id and the seed only, not on the points whose rays share its
    # block and packets: the points shuffled, and some alone
    order = np.random.default_rng(1).permutation(len(points))
    shuffled = irradiance(scene, *(a[order] for a in args[1:5]), *args[5:], bounces=2, samples=8, threads=1)[0]
    assert np.array_equal(shuffled, one[order])
    for i in (0, 77, len(points) - 1):
        alone = irradiance(scene, *(a[i:i + 1] for a in args[1:5]), *args[5:], bounces=2, samples=8, threads=1)[0]
        assert np.array_equal(alone[0], one[i]), i


@pytest.mark.parametrize("job, message", [
    ({"objects": [{"mesh": "plane.obj", "matrix": [[1, 0, 0, 0]] * 4, "scale": 2}]}, "matrix: replaces translate"),
    ({"objects": [{"mesh": "plane.obj"}], "lights": [{"type": "laser"}]}, "laser"),
    ({"objects": [{"mesh": "plane.obj", "albedo": [2, 0, 0]}]}, "albedo: a reflectance above 1"),
    ({"objects": []}, "at least 1"),
])
def test_config_errors(job, message):
    with pytest.raises(Exception, match=message):
        Config.model_validate({"jobs": [{"name": "x", "type": "lightmap", **job}]})


def test_seams_are_measured_blended_and_a_broken_seam_fails_verify(tmp_path):
    """A cube on a plane under a sun and a sky: its charts meet at its edges. The bake blends seams
    over budget (seam_p95 falls to it or below); scaling one chart of the stored map makes a seam
    verify sees."""
    from baker.io.images import write_image

    plane(tmp_path / "plane.obj")
    box(tmp_path / "cube.obj", [1, 1, 1], centre=[0, 0.8, 0])
    job = dict(objects=[{"mesh": "plane.obj"}, {"mesh": "cube.obj"}], size=128, samples=32, bounces=1,
               sky={"color": [0.3, 0.3, 0.3]}, lights=[{"type": "sun", "direction": [0.3, -1, 0.5]}])
    config, out, e, position = bake(tmp_path, **job)
    metrics = json.loads((out / "report.json").read_text())["metrics"]["lightmap"]
    assert metrics["seam_edges"] > 0 and metrics["seam_p95"] <= config.verify.seam_p95
    result = verify_job(config, base_dir=tmp_path, out_dir=out)
    assert result["passed"], result["checks"]
    stored = read_image(out / "lightmap.exr")
    cube_top = (np.abs(read_image(out / "position.exr")[..., 1] - 1.3) < 1e-4) & (stored[..., 3] > 0.5)
    stored[cube_top, :3] *= 3.0
    write_image(out / "lightmap.exr", stored, fmt="exr32")
    result = verify_job(config, base_dir=tmp_path, out_dir=out)
    assert "seam_p95" in {c["metric"] for c in result["checks"] if not c["passed"]}


def test_verify_rebakes_on_the_atlas_scene_glb_delivers(tmp_path):
    """Verify's seed + 1 re-bake reads the atlas from scene.glb (bit for bit the UVs the bake
    rasterised), not a fresh unwrap, which would land on other texels if xatlas made other charts
    (as padding 12 instead of 4 makes here): noise_rmse stays the seed-to-seed noise. A scene.glb
    of another scene is an error naming the file."""
    import shutil

    from baker.io.gltf import read_scene_atlas
    from baker.jobs.lightmap import _atlas, _load

    plane(tmp_path / "plane.obj")
    box(tmp_path / "cube.obj", [1, 1, 1], centre=[0, 0.8, 0])
    job = dict(objects=[{"mesh": "plane.obj"}, {"mesh": "cube.obj"}], size=128, samples=32, bounces=1,
               sky={"color": [0.3, 0.3, 0.3]}, lights=[{"type": "sun", "direction": [0.3, -1, 0.5]}])
    config, out, _, _ = bake(tmp_path, **job)
    parts = _load(config, {key: tmp_path / path for key, path in config.input_files().items()})
    uv, faces = read_scene_atlas(out / "scene.glb")
    baked = _atlas(config, parts)
    np.testing.assert_array_equal(uv[faces], baked.uv[baked.faces])
    moved = config.model_copy(update={"padding": 12})
    other = _atlas(moved, parts)
    assert np.abs(other.uv[other.faces] - uv[faces]).max() > 2 / 128  # charts more than two texels away
    result = verify_job(moved, base_dir=tmp_path, out_dir=out)
    assert result["passed"], result
    assert result["metrics"]["lightmap"]["noise_rmse"] < 0.5 * config.verify.noise_rmse
    _, alone, _, _ = bake(tmp_path, folder="alone", **dict(job, objects=job["objects"][:1]))
    shutil.copyfile(alone / "scene.glb", out / "scene.glb")
    result = verify_job(config, base_dir=tmp_path, out_dir=out)
    assert not result["passed"] and any("scene.glb" in e and "not this job's bake" in e for e in result["errors"]), result


def test_charts_thinner_than_a_texel_still_get_texels(tmp_path):
    """A long thin strip (a 4 x 0.01 sliver beside the plane) packs into a chart under a texel
    wide at 64^2: no texel centre lies in it, yet conservative coverage gives it lit texels."""
    plane(tmp_path / "plane.obj")
    write_obj(tmp_path / "strip.obj", np.array([[-2, 0.5, 3], [2, 0.5, 3], [2, 0.5, 3.01], [-2, 0.5, 3.01]]),
              np.array([[0, 2, 1], [0, 3, 2]]))
    config, out, e, position = bake(tmp_path, objects=[{"mesh": "plane.obj"}, {"mesh": "strip.obj"}],
                                    lights=[{"type": "sun", "direction": [0, -1, 0], "irradiance": 2.0, "angle": 0}])
    metrics = json.loads((out / "report.json").read_text())["metrics"]["lightmap"]
    strip = np.abs(position[:, 1] - 0.5) < 1e-6
    assert strip.sum() > 0 and metrics["conservative_texels"] >= strip.sum() * 0.5
    np.testing.assert_allclose(e[strip], 2.0, rtol=1e-6)


def test_the_denoiser_keeps_each_chart_to_itself():
    """Two noisy charts 4 texels apart in the atlas, one lit 100x the other: filtered chart by chart,
    the dark chart's texels nearest the bright one are much nearer their true value than after one
    filter over the whole atlas, which bleeds the bright chart into them (measured: RMS error 0.13
    against 0.28; the noise alone 0.35)."""
    import pyoidn

    from baker.lighting import denoise

    rng = np.random.default_rng(4)
    charts = np.full((64, 96), -1)
    charts[8:56, 4:44], charts[8:56, 48:92] = 0, 1
    covered = charts >= 0
    level = np.where(charts == 1, 100.0, 1.0)[..., None] * np.ones(3)
    noisy = np.where(covered[..., None], level * rng.gamma(8.0, 1 / 8.0, (64, 96, 3)), 0.0)
    border = np.s_[8:56, 40:44]  # the dark chart's four columns nearest the bright one (true value 1)
    whole = np.asarray(pyoidn.denoise(noisy.astype(np.float32), filter_type="RTLightmap", quality="high"), np.float64)
    error = [float(np.sqrt(np.mean((image[border] - 1.0) ** 2))) for image in (denoise(noisy, covered, charts), whole)]
    assert error[0] < 0.7 * error[1], error


def test_denoising_brings_a_noisy_bake_closer_to_the_reference(tmp_path):
    """A box shadowing a plane under a sky at 8 rays a texel, denoised, is nearer (RMSE) a
    1024-ray bake than the noisy one is; uncovered texels stay 0."""
    plane(tmp_path / "plane.obj")
    box(tmp_path / "box.obj", [1, 1, 1], centre=[0, 0.9, 0])
    job = dict(objects=[{"mesh": "plane.obj"}, {"mesh": "box.obj"}], size=96, sky={"color": [1, 1, 1]})
    _, _, reference, _ = bake(tmp_path, "reference", samples=1024, **job)
    _, _, noisy, _ = bake(tmp_path, "noisy", samples=8, **job)
    _, out, denoised, _ = bake(tmp_path, "denoised", samples=8, denoise=True, **job)
    rmse = lambda e: float(np.sqrt(np.mean((e - reference) ** 2)))  # noqa: E731
    assert rmse(denoised) < 0.7 * rmse(noisy), (rmse(denoised), rmse(noisy))
    stored = read_image(out / "lightmap.exr")
    padding = 4
    from baker.texels import Dilation
    reach = Dilation(stored[..., 3] > 0.5).grow(padding).filled
    assert (stored[~reach, :3] == 0).all()


def test_spot_cone_and_rect_light_closed_forms(tmp_path):
    """A spot (cone 60, blend 0.5) over the plane: the point light's inverse square inside its inner
    cone (half-angle 15), nothing outside its cone (30). A rect of radiance L above the plane, facing
    down: E below its centre = 4 pi L F(a/2h, b/2h) (the view factor to a parallel rectangle from a
    point under its corner, F = (A atan(B / sqrt(1 + A^2)) / sqrt(1 + A^2) + B atan(A / sqrt(1 + B^2)) /
    sqrt(1 + B^2)) / (2 pi); off the centre, the four corner rectangles with signs)."""
    plane(tmp_path / "plane.obj")
    h = 1.0
    _, _, e, position = bake(tmp_path, "spot", objects=[{"mesh": "plane.obj"}],
                             lights=[{"type": "spot", "position": [0, h, 0], "intensity": 5.0, "cone": 60, "blend": 0.5}])
    r = np.hypot(position[:, 0], position[:, 2])
    angle = np.degrees(np.arctan2(r, h))
    inner, outer = angle < 14.5, angle > 30.5
    np.testing.assert_allclose(e[inner, 0], 5.0 * h / (h * h + r[inner] ** 2) ** 1.5, rtol=3e-5)  # float32 positions
    assert (e[outer] == 0).all() and (e[~inner & ~outer, 0] > 0).any()

    a, b, radiance = 0.6, 0.4, 2.0
    _, _, e, position = bake(tmp_path, "rect", objects=[{"mesh": "plane.obj"}], light_samples=1024, size=32,
                             lights=[{"type": "rect", "position": [0, h, 0], "direction": [0, -1, 0], "size": [a, b],
                                      "radiance": radiance}])
    def corner(x, z):  # view factor to the rectangle [0, x] x [0, z] at height h (odd in x and z)
        A, B = x / h, z / h
        return (A * np.arctan(B / np.sqrt(1 + A * A)) / np.sqrt(1 + A * A)
                + B * np.arctan(A / np.sqrt(1 + B * B)) / np.sqrt(1 + B * B)) / (2 * np.pi)

    near = np.hypot(position[:, 0], position[:, 2]) < 0.5
    x1, x2 = -a / 2 - position[near, 0], a / 2 - position[near, 0]  # the rect spans x (size[0]) and z here
    z1, z2 = -b / 2 - position[near, 2], b / 2 - position[near, 2]
    view = corner(x2, z2) - corner(x1, z2) - corner(x2, z1) + corner(x1, z1)
    np.testing.assert_allclose(e[near, 0], np.pi * radiance * view, rtol=0.01)


def test_hdri_sky_of_constant_radiance_gives_pi_l(tmp_path):
    """An equirect HDRI of constant radiance L (times intensity) over the open plane: E = pi L; a sky
    bright only in its lower half lights an upward plane not at all."""
    from baker.io.images import write_image

    plane(tmp_path / "plane.obj")
    write_image(tmp_path / "flat.exr", np.full((16, 32, 3), [0.5, 1.0, 2.0]), fmt="exr32")
    _, _, e, _ = bake(tmp_path, objects=[{"mesh": "plane.obj"}], sky={"hdri": "flat.exr", "intensity": 2.0})
    np.testing.assert_allclose(e, np.tile(2 * np.pi * np.array([0.5, 1.0, 2.0]), (len(e), 1)), rtol=1e-5)
    lower = np.zeros((256, 512, 3))
    lower[128:] = 1.0  # rows 128.. = below the horizon (row 0 is the zenith)
    write_image(tmp_path / "lower.exr", lower, fmt="exr32")
    _, _, e, _ = bake(tmp_path, "lower", objects=[{"mesh": "plane.obj"}], sky={"hdri": "lower.exr", "rotate": 40})
    # only rays within half a row (0.35 deg) of the horizon see it, through the bilinear lookup: a share
    # sin^2(0.35 deg) = 4e-5 of the cosine-weighted rays
    assert e.mean() < 2e-4


def test_baker_chart_sweeps_a_light_map(tmp_path):
    """baker chart on a light-map job: the light map's RMSE against the highest sample count falls
    with samples, over the texels lightmap.exr's alpha covers; an envmap job cannot be charted."""
    import subprocess
    import sys

    plane(tmp_path / "plane.obj")
    box(tmp_path / "box.obj", [1, 1, 1], centre=[0, 0.9, 0])
    (tmp_path / "lm.yaml").write_text(json.dumps({"output": "out", "jobs": [
        {"name": "lm", "type": "lightmap", "size": 48, "objects": [{"mesh": "plane.obj"}, {"mesh": "box.obj"}],
         "sky": {"color": [1, 1, 1]}, "bounces": 0, "samples": 4}]}))
    (tmp_path / "sky.yaml").write_text(json.dumps({"output": "out", "jobs": [{"name": "sky", "type": "envmap", "source": str(HDRI / "potsdamer_platz_1k.hdr")}]}))
    baker = lambda *args: subprocess.run([sys.executable, "-m", "baker.cli", *args], capture_output=True, text=True)  # noqa: E731
    assert baker("run", str(tmp_path / "lm.yaml"), "--quiet").returncode == 0
    result = baker("chart", str(tmp_path / "lm.yaml"), "--job", "lm", "--sweep", "samples=4,16,256", "--quiet")
    assert result.returncode == 0, result.stderr
    chart = json.loads((tmp_path / "out" / "lm" / "report.json").read_text())["charts"][0]
    errors = chart["errors"]["lightmap"]
    assert errors[0] > errors[1] > errors[2] == 0.0 and chart["errors"]["position"] == [0.0, 0.0, 0.0]
    result = baker("chart", str(tmp_path / "sky.yaml"), "--job", "sky", "--sweep", "cube.size=8,16")
    assert result.returncode == 2 and "envmap jobs have no per-texel maps to chart" in result.stderr, result.stderr


def test_a_plane_through_a_closed_box_leaks_where_the_winding_number_says(tmp_path):
    """A plane cutting through a closed box: its texels inside the box are leaks (libigl's winding
    number, and the backface test agrees), their share is the metric; the box's own texels are not."""
    plane(tmp_path / "plane.obj")
    box(tmp_path / "box.obj", [1, 1, 1], centre=[0, 0.2, 0])  # from y = -0.3 to 0.7: the plane cuts it
    config, out, e, position = bake(tmp_path, objects=[{"mesh": "plane.obj"}, {"mesh": "box.obj"}], size=128,
                                    sky={"color": [1, 1, 1]}, samples=16)
    metrics = json.loads((out / "report.json").read_text())["metrics"]["lightmap"]
    inside = (np.abs(position[:, 1]) < 1e-6) & (np.abs(position[:, 0]) < 0.5) & (np.abs(position[:, 2]) < 0.5)
    assert metrics["enclosed_texels"] > 0
    assert abs(metrics["enclosed_texels"] - inside.sum()) <= 0.05 * inside.sum() + 8  # the box's outline a texel wide
    assert abs(metrics["leak_fraction"] - inside.sum() / len(position)) < 0.01


def test_the_kernels_sincos_matches_libm():
    """_sincos_turn (the light kernel's polynomial cos / sin of 2 pi u) within 3e-9 of numpy's over
    [0, 1], the quadrant boundaries and the float32 values next to them included."""
    from baker.lighting import _sincos_turn

    u = np.concatenate([np.linspace(0.0, 1.0, 100_001), np.arange(9) / 8.0,
                        np.nextafter(np.arange(1, 9) / 8.0, 0).astype(np.float32).astype(np.float64)])
    got = np.array([_sincos_turn(x) for x in u])
    assert np.abs(got[:, 0] - np.cos(2 * np.pi * u)).max() < 3e-9
    assert np.abs(got[:, 1] - np.sin(2 * np.pi * u)).max() < 3e-9


def test_a_bounce_reads_a_textured_objects_albedo_from_its_texture():
    """A furnace sphere whose albedo is a texture of constant 0.6 bounces as one of albedo 0.6, however
    unlike its faces' own albedo (0.2 here, which a textured object does not use)."""
    from baker.lighting import Scene, irradiance
    from baker.raycast import EmbreeCaster

    sphere = trimesh.creation.icosphere(subdivisions=2, radius=2.0)
    faces, normals = sphere.faces[:, ::-1], -sphere.vertex_normals  # facing in
    config = Config.model_validate({"jobs": [{"name": "x", "type": "lightmap", "objects": [{"mesh": "s.obj"}],
                                              "lights": [{"type": "point", "position": [0, 0, 0]}]}]}).jobs[0]
    energy = {}
    for name, albedo, textures in (("constant", 0.6, None), ("texture", 0.2, {0: np.full((4, 4, 3), 0.6)})):
        scene = Scene(sphere.vertices, faces, normals, np.full((len(faces), 3), albedo), np.zeros(len(faces), int),
                      EmbreeCaster(sphere.vertices, faces), uv0=np.full((len(sphere.vertices), 2), 0.3), textures=textures)
        energy[name] = irradiance(scene, sphere.vertices * 0.999, normals, normals, np.arange(len(normals)),
                                  config.lights, None, bounces=1, samples=16)[0]
    direct = irradiance(scene, sphere.vertices * 0.999, normals, normals, np.arange(len(normals)), config.lights, None,
                        bounces=0, samples=16)[0]
    assert (energy["constant"] > 1.5 * direct).all()  # the bounce adds 0.6 of the direct light, about
    # the same up to the float32 the face records keep a constant albedo in (0.6 -> 0.60000002)
    np.testing.assert_allclose(energy["texture"], energy["constant"], rtol=1e-7)
