"""The texturing tools' mesh maps (world_normal, position, curvature, thickness), baked through the
real bake job (run_job: projection, fill, the file written and read back) and checked against
closed forms on spheres and slabs."""

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

from baker.bakes.curvature import vertex_mean_curvature
from baker.bakes.position import decode_position, encode_position
from baker.config import Config
from baker.io.images import read_image, read_metadata, write_image
from baker.pipeline import run_job, verify_job
from fixtures import write_obj

RADIUS = 0.5  # the test sphere's radius, mesh units
SIZE = 128


def icosphere(subdivisions, radius=RADIUS):
    mesh = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64)


def bake(folder, low, high, maps, **changes):
    meshes = {"low": str(low), **({"high": str(high)} if high is not None else {})}
    job = Config.model_validate({"jobs": [{"name": "maps", "type": "bake", **meshes,
                                           "size": SIZE, "supersample": 1, "maps": maps, **changes}]}).jobs[0]
    out = Path(folder) / "maps"
    run_job(job, base_dir=Path("/"), out_dir=out)
    return job, out


@pytest.fixture(scope="module")
def sphere_files(tmp_path_factory):
    folder = tmp_path_factory.mktemp("sphere")
    low = write_obj(folder / "low.obj", *icosphere(2, RADIUS * 0.99))
    high = write_obj(folder / "high.obj", *icosphere(5))
    return folder, low, high


@pytest.fixture(scope="module")
def sphere(sphere_files):
    """The high sphere (radius 0.5, 10,242 vertices) baked onto a coarser one with spherical UVs,
    one ray a texel, so each hit lies on the high-poly."""
    folder, low, high = sphere_files
    job, out = bake(folder, low, high, {"world_normal": {}, "position": {}, "curvature": {"radius": RADIUS / 2}},
                    uv={"method": "spherical"})
    return job, out


def covered_texels(out, shape):
    from baker.io.gltf import read_glb
    from baker.texels import coverage_mask

    low = read_glb(out / "mesh.glb")
    return coverage_mask(low["uv"], low["faces"], *shape)


def test_sphere_world_normal_is_the_direction_of_its_position(sphere):
    """At every covered texel the decoded world normal and the decoded position's direction from the
    centre agree: the smooth normal interpolated over a facet of the 5-times subdivided icosphere
    tilts from the radius through the facet's point by under 0.1 deg (measured at 128²: p99 0.069,
    max 0.076 deg)."""
    job, out = sphere
    normal_pixels = read_image(out / "world_normal.png")
    position_pixels = read_image(out / "position.png")
    covered = covered_texels(out, normal_pixels.shape[:2])
    normal = normal_pixels[covered][:, :3].astype(np.float64) * 2 - 1
    position = decode_position(position_pixels, read_metadata(out / "position.png"))[covered]
    direction = position / np.linalg.norm(position, axis=1, keepdims=True)
    cos = np.sum(normal / np.linalg.norm(normal, axis=1, keepdims=True) * direction, axis=1)
    angle = np.degrees(np.arccos(np.clip(cos, -1, 1)))
    assert covered.sum() > 0.75 * SIZE * SIZE
    assert np.percentile(angle, 99) < 0.1 and angle.max() < 0.15, np.percentile(angle, [50, 99, 100])
    report = json.loads((out / "report.json").read_text())
    assert report["outputs"]["world_normal"] == "world_normal.png"
    result = verify_job(job, base_dir=Path("/"), out_dir=out)
    assert result["passed"], [c for c in result["checks"] if not c["passed"]]
    assert result["metrics"]["world_normal"]["invalid_fraction"] == 0.0


def test_sphere_world_normal_check_fails_on_a_broken_map(sphere, tmp_path):
    """The verify check can fail: a map with its blue channel zeroed is not unit length."""
    import shutil

    job, out = sphere
    broken = tmp_path / "maps"
    shutil.copytree(out, broken)
    pixels = read_image(broken / "world_normal.png")
    pixels[..., 2] = 0.5
    write_image(broken / "world_normal.png", pixels, fmt="png16")
    result = verify_job(job, base_dir=Path("/"), out_dir=broken)
    checks = {(c["map"], c["metric"]): c for c in result["checks"]}
    assert not checks[("world_normal", "invalid_fraction")]["passed"]


def test_sphere_position_decodes_onto_the_surface_within_16_bit_precision(sphere):
    """The decoded position of every covered texel lies on the high-poly within half a 16-bit step of
    the bounding box per axis (sqrt 3 / 2 / 65535 of the box), and the box is in the metadata."""
    import igl

    job, out = sphere
    pixels, metadata = read_image(out / "position.png"), read_metadata(out / "position.png")
    lo, hi = np.array(json.loads(metadata["baker:position_min"])), np.array(json.loads(metadata["baker:position_max"]))
    np.testing.assert_allclose(lo, -RADIUS, atol=1e-12)
    np.testing.assert_allclose(hi, RADIUS, atol=1e-12)
    covered = covered_texels(out, pixels.shape[:2])
    points = decode_position(pixels, metadata)[covered]
    positions, faces = icosphere(5)
    squared, _, _ = igl.point_mesh_squared_distance(points, positions, faces)
    bound = np.sqrt(3) / 2 / 65535 * (2 * RADIUS) + 1e-7  # + float32 hit points
    assert np.sqrt(squared.max()) < bound, (np.sqrt(squared.max()), bound)


def test_position_encoding_round_trips_through_a_16_bit_png(tmp_path):
    """encode -> png16 -> decode: each axis within half a step of its box side."""
    rng = np.random.default_rng(3)
    lo, hi = np.array([-2.0, 0.5, 10.0]), np.array([3.0, 0.75, 30.0])
    points = lo + rng.random((64, 64, 3)) * (hi - lo)
    write_image(tmp_path / "p.png", encode_position(points, lo, hi), fmt="png16")
    decoded = decode_position(read_image(tmp_path / "p.png"),
                              {"baker:position_min": json.dumps(lo.tolist()), "baker:position_max": json.dumps(hi.tolist())})
    error = np.abs(decoded - points) / (hi - lo)
    assert error.max() <= 0.5 / 65535 + 2.0 ** -23, error.max()  # + the float32 the image reads back as


def test_vertex_mean_curvature_of_a_sphere_is_one_over_r_and_of_a_plane_zero():
    """Cotangent-Laplacian mean curvature: 1/r at every vertex of a 4-times subdivided icosphere
    (2,562 vertices) within 1e-4 relative (measured 1e-5), -1/r inside-out; 0 inside a flat grid,
    whose boundary vertices are flagged and read 0."""
    for r in (0.5, 3.0):
        positions, faces = icosphere(4, r)
        h, boundary = vertex_mean_curvature(positions, faces)
        assert not boundary.any()
        np.testing.assert_allclose(h * r, 1.0, atol=1e-4)
        h, _ = vertex_mean_curvature(positions, faces[:, ::-1])
        np.testing.assert_allclose(h * r, -1.0, atol=1e-4)
    x, y = np.meshgrid(np.linspace(0, 1, 9), np.linspace(0, 2, 9))
    positions = np.stack([x.ravel(), y.ravel(), np.zeros(81)], 1)
    index = np.arange(81).reshape(9, 9)
    a, b, c, d = index[:-1, :-1].ravel(), index[:-1, 1:].ravel(), index[1:, 1:].ravel(), index[1:, :-1].ravel()
    faces = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    h, boundary = vertex_mean_curvature(positions, faces)
    assert boundary.sum() == 32 and np.abs(h).max() < 1e-12


def test_vertex_mean_curvature_of_a_torus_matches_the_closed_form():
    """A torus (R = 1.5, r = 1, 96 x 64 vertices): H = (R + 2 r cos v) / (2 r (R + r cos v)),
    convex outside, concave (negative: dark) on the inner equator; within 1% of max |H|."""
    big, small, nu, nv = 1.5, 1.0, 96, 64
    u, v = np.meshgrid(np.arange(nu) * 2 * np.pi / nu, np.arange(nv) * 2 * np.pi / nv, indexing="ij")
    u, v = u.ravel(), v.ravel()
    positions = np.stack([(big + small * np.cos(v)) * np.cos(u), (big + small * np.cos(v)) * np.sin(u),
                          small * np.sin(v)], 1)
    i, j = np.meshgrid(np.arange(nu), np.arange(nv), indexing="ij")
    a = (i * nv + j).ravel()
    b = (((i + 1) % nu) * nv + j).ravel()
    c = (((i + 1) % nu) * nv + (j + 1) % nv).ravel()
    d = (i * nv + (j + 1) % nv).ravel()
    faces = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    h, _ = vertex_mean_curvature(positions, faces)
    expected = (big + 2 * small * np.cos(v)) / (2 * small * (big + small * np.cos(v)))
    assert expected.min() < 0  # the inner equator is concave
    assert np.abs(h - expected).max() < 0.01 * np.abs(expected).max(), np.abs(h - expected).max()


def test_sphere_curvature_map_reads_one_over_r(sphere):
    """Decoded, H = (2 pixel - 1) / radius is 1/r at every covered texel, within the 16-bit step
    (2 / 65535 / radius) and the vertex values' 1e-4."""
    job, out = sphere
    pixels, metadata = read_image(out / "curvature.png"), read_metadata(out / "curvature.png")
    radius = float(metadata["baker:radius"])
    assert radius == RADIUS / 2
    covered = covered_texels(out, pixels.shape[:2])
    h = (2 * pixels[..., 0][covered].astype(np.float64) - 1) / radius
    assert np.abs(h * RADIUS - 1).max() < 1e-3, np.abs(h * RADIUS - 1).max()
    report = json.loads((out / "report.json").read_text())
    assert report["metrics"]["curvature"]["clipped_texels"] == 0
    assert report["metrics"]["curvature"]["boundary_vertices"] == 0


def test_curvature_without_a_high_poly_is_the_welded_low_polys(tmp_path):
    """Baked onto itself, a sphere stored as a triangle soup (every face its own three vertices, as
    files split at UV and normal seams) still reads 1/r at every covered texel: the curvature is
    taken on the welded mesh, so every vertex keeps its full one-ring (unwelded each would be open
    boundary and read flat)."""
    positions, faces = icosphere(4)
    low = write_obj(tmp_path / "low.obj", positions[faces].reshape(-1, 3), np.arange(faces.size).reshape(-1, 3))
    job, out = bake(tmp_path, low, None, {"curvature": {"radius": RADIUS / 2}}, uv={"method": "spherical"}, size=64)
    pixels = read_image(out / "curvature.png")[..., 0].astype(np.float64)
    h = (2 * pixels[covered_texels(out, pixels.shape)] - 1) / (RADIUS / 2)
    assert np.abs(h * RADIUS - 1).max() < 1e-3, np.abs(h * RADIUS - 1).max()
    assert json.loads((out / "report.json").read_text())["metrics"]["curvature"]["boundary_vertices"] == 0


@pytest.fixture(scope="module")
def slab(tmp_path_factory):
    """A 40 x 40 box of thickness T, its top face under a 2 x 2 low-poly square (planar UVs)."""
    folder = tmp_path_factory.mktemp("slab")
    box = trimesh.creation.box(extents=(40.0, 40.0, SLAB))
    high = write_obj(folder / "high.obj", box.vertices, box.faces)
    square = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], float) + [0, 0, SLAB / 2 + 0.01]
    low = write_obj(folder / "low.obj", square, np.array([[0, 1, 2], [0, 2, 3]]), uv=(square[:, :2] + 1) / 2)
    return folder, low, high


SLAB = 0.2


def test_slab_thickness_reads_its_thickness(slab):
    """Every ray's depth along the normal in a slab of thickness T is T, so thickness x distance = T
    at every texel, to the 16-bit step; grazing rays (cos^2 < 1e-4 of the cosine-distributed ones)
    could reach the far walls 19 units away and read less: at most one ray in 64 (1/64 of T)."""
    folder, low, high = slab
    distance = 4 * SLAB
    job, out = bake(folder, low, high, {"thickness": {"distance": distance}, "normal": {"high_normals": "face"}},
                    size=64)
    pixels = read_image(out / "thickness.png")[..., 0].astype(np.float64)
    values = pixels[covered_texels(out, pixels.shape)] * distance
    assert len(values) == 64 * 64
    assert np.abs(np.median(values) - SLAB) < distance / 65535, np.median(values)
    assert np.abs(values - SLAB).max() < SLAB / 64, np.abs(values - SLAB).max()
    report = json.loads((out / "report.json").read_text())
    assert report["metrics"]["thickness"]["rays"] == 64 * 64 * 64


def test_sphere_thickness_is_its_radius_and_reruns_are_bit_identical(sphere_files, tmp_path):
    """In a sphere of radius r each ray's depth is 2 r cos^2 (uniform on [0, 2r] for cosine rays),
    whose mean is r: thickness x distance = r, within 0.2% on average over the texels and 1% at
    each (64², 64 Owen-scrambled Sobol rays; measured at 128²: mean 0.9998 r, largest deviation 0.46%). Two bakes with one seed are the same bytes; seed + 1
    differs."""
    _, low, high = sphere_files
    distance = 3 * RADIUS
    maps = {"thickness": {"distance": distance}}
    job, out = bake(tmp_path / "a", low, high, maps, uv={"method": "spherical"}, size=64)
    pixels = read_image(out / "thickness.png")[..., 0].astype(np.float64)
    values = pixels[covered_texels(out, pixels.shape)] * distance / RADIUS
    assert abs(values.mean() - 1) < 0.002, values.mean()
    assert np.abs(values - 1).max() < 0.01, np.abs(values - 1).max()
    _, again = bake(tmp_path / "b", low, high, maps, uv={"method": "spherical"}, size=64)
    assert (again / "thickness.png").read_bytes() == (out / "thickness.png").read_bytes()
    _, other = bake(tmp_path / "c", low, high, maps, uv={"method": "spherical"}, size=64, seed=1)
    assert not np.array_equal(read_image(other / "thickness.png"), read_image(out / "thickness.png"))


def test_thickness_verify_measures_the_seed_noise_against_its_budget(sphere_files, tmp_path):
    """verify.thickness.noise_rmse is the RMS difference to the seed + 1 bake / sqrt 2: equal (to
    float32 rounding) to that of the two baked files; 64 rays pass the 0.02 budget, 2 rays fail it."""
    _, low, high = sphere_files
    maps = {"thickness": {"distance": 3 * RADIUS}}
    job, out = bake(tmp_path / "a", low, high, maps, uv={"method": "spherical"}, size=64)
    _, other = bake(tmp_path / "b", low, high, maps, uv={"method": "spherical"}, size=64, seed=1)
    result = verify_job(job, base_dir=Path("/"), out_dir=out)
    measured = result["metrics"]["thickness"]
    a, b = (read_image(folder / "thickness.png")[..., 0].astype(np.float64) for folder in (out, other))
    covered = covered_texels(out, a.shape)
    expected = np.sqrt(np.mean((a - b)[covered] ** 2) / 2)
    assert measured["noise_rmse"] == pytest.approx(expected, rel=1e-5) and 0 < expected < 0.02
    assert measured["nan_fraction"] == 0 and measured["out_of_range_fraction"] == 0
    assert result["passed"], result
    job, out = bake(tmp_path / "c", low, high, {"thickness": {"distance": 3 * RADIUS, "samples": 2}},
                    uv={"method": "spherical"}, size=64)
    result = verify_job(job, base_dir=Path("/"), out_dir=out)
    check = next(c for c in result["checks"] if c["map"] == "thickness" and c["metric"] == "noise_rmse")
    assert not check["passed"] and check["value"] > 0.02 and not result["passed"]


def quads(*corners):
    """Two triangles per quad (four corners each, counter-clockwise seen from the front)."""
    positions = np.concatenate([np.asarray(c, float) for c in corners])
    faces = np.concatenate([np.array([[0, 1, 2], [0, 2, 3]]) + 4 * k for k in range(len(corners))])
    return positions, faces


FLOOR = [[0, -20, 0], [20, -20, 0], [20, 20, 0], [0, 20, 0]]
WALL = [[0, -20, 0], [0, 20, 0], [0, 20, 20], [0, -20, 20]]  # x = 0, facing +x


def test_bent_normal_of_an_open_plane_is_the_normal_and_in_a_corner_tilts_45_degrees():
    """Uniform hemisphere rays: nothing occludes a plane, so the bent normal is the normal (the
    mean of 64 scrambled Sobol directions: within 3 deg, 1 on average; measured max 1.99, mean
    0.66 over 500 points); at the foot of a wall
    (a 90 deg corner, 40 x 20 faces, points 0.001 from it) the open directions are the quarter
    sphere towards +x, whose mean direction lies 45 deg from the floor's normal: within 2 deg."""
    from baker.bakes.bent_normal import bent_normals_at
    from baker.raycast import EmbreeCaster

    rng = np.random.default_rng(0)
    points = np.column_stack([0.001 + np.zeros(500), rng.uniform(-1, 1, 500), np.zeros(500)])
    up = np.tile([0.0, 0.0, 1.0], (500, 1))
    ids = np.arange(500)
    floor = EmbreeCaster(*quads(FLOOR))
    bent, open_fraction = bent_normals_at(points + [5, 0, 0], up, floor, samples=64, distance=100.0, seed=0,
                                          texel_ids=ids)
    angle = np.degrees(np.arccos(np.clip(bent[:, 2], -1, 1)))
    assert (open_fraction == 1).all()
    assert angle.max() < 3.0 and angle.mean() < 1.0, (angle.max(), angle.mean())
    corner = EmbreeCaster(*quads(FLOOR, WALL))
    bent, open_fraction = bent_normals_at(points, up, corner, samples=64, distance=100.0, seed=0, texel_ids=ids)
    expected = np.array([1.0, 0.0, 1.0]) / np.sqrt(2)
    angle = np.degrees(np.arccos(np.clip(bent @ expected, -1, 1)))
    assert abs(open_fraction.mean() - 0.5) < 0.01, open_fraction.mean()
    assert angle.max() < 2.0, angle.max()
    assert np.degrees(np.arccos(np.clip(unit_mean(bent) @ expected, -1, 1))) < 0.5


def unit_mean(vectors):
    mean = vectors.mean(axis=0)
    return mean / np.linalg.norm(mean)


@pytest.mark.parametrize("space, convention", [("tangent", "opengl"), ("tangent", "directx"), ("object", "opengl")])
def test_bent_normal_map_in_tangent_space_beside_a_wall(tmp_path, space, convention):
    """A low-poly square (planar UVs: u along +x, v along +y) over the floor at the foot of a wall
    along x: decoded through the normal map's convention, the tangent-space bent normal leans 45 deg
    towards +v (green) (in object space towards +y: the square's frame is the mesh's axes),
    away from the wall (the wall 20 high, the texels at most 1 from it, so a few % of the directions
    towards it pass over or beside it; with the rays' noise: median within 2 deg, every texel within
    6; measured median 1.46, p99 3.9, max 4.9). A wrong frame or green axis is 90 deg off. Reruns
    are the same bytes."""
    from baker.conventions import decode_normals

    floor = [[-20, 0, 0], [20, 0, 0], [20, 20, 0], [-20, 20, 0]]
    wall = [[-20, 0, 0], [-20, 0, 20], [20, 0, 20], [20, 0, 0]]  # y = 0, facing +y
    high = write_obj(tmp_path / "high.obj", *quads(floor, wall))
    square = np.array([[-0.5, 0, 0.001], [0.5, 0, 0.001], [0.5, 1, 0.001], [-0.5, 1, 0.001]])
    low = write_obj(tmp_path / "low.obj", square, np.array([[0, 1, 2], [0, 2, 3]]), uv=square[:, :2] + [0.5, 0])
    maps = {"bent_normal": {"distance": 100.0, "space": space, "convention": convention},
            "normal": {"high_normals": "face"}}
    job, out = bake(tmp_path / "a", low, high, maps, size=32, ray={"front": 0.01, "back": 0.01})
    pixels = read_image(out / "bent_normal.png")
    assert read_metadata(out / "bent_normal.png")["baker:space"] == space
    covered = covered_texels(out, pixels.shape[:2])
    bent = decode_normals(pixels[covered][:, :3], convention=convention)
    expected = np.array([0.0, 1.0, 1.0]) / np.sqrt(2)
    angle = np.degrees(np.arccos(np.clip(bent @ expected, -1, 1)))
    assert covered.sum() == 32 * 32
    assert np.median(angle) < 2.0 and angle.max() < 6.0, np.percentile(angle, [50, 99, 100])
    _, again = bake(tmp_path / "b", low, high, maps, size=32, ray={"front": 0.01, "back": 0.01})
    assert (again / "bent_normal.png").read_bytes() == (out / "bent_normal.png").read_bytes()
    result = verify_job(job, base_dir=Path("/"), out_dir=out)
    checks = {(c["map"], c["metric"]): c for c in result["checks"]}
    assert checks[("bent_normal", "invalid_fraction")]["passed"], checks[("bent_normal", "invalid_fraction")]


@pytest.mark.parametrize("field", ["thickness.distance", "bent_normal.distance", "curvature.radius"])
def test_a_zero_length_is_a_config_error_naming_the_field(tmp_path, field):
    """A zero distance or radius would divide by zero: the config rejects it, naming the YAML field."""
    from baker.config import load_config
    from baker.errors import BakerError

    name, key = field.split(".")
    (tmp_path / "bake.yaml").write_text(f"jobs:\n  - name: a\n    type: bake\n    low: low.obj\n"
                                        f"    maps: {{{name}: {{{key}: 0%}}}}\n")
    with pytest.raises(BakerError, match=rf"jobs\[0\]\.maps\.{name}\.{key}.*must be above 0"):
        load_config(tmp_path / "bake.yaml")
