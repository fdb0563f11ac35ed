"""Hard edges: a bevelled cube (a rounded box, its file normals the closed-form ones) baked onto a
hard-edged cube (split normals, one UV chart a face) with the defaults matches the closed form and
passes verify; one chart's tangents rotated fails the seam check; the high-poly's file normals are
what the bake uses; OBJ smoothing groups read; xatlas cuts its charts along hard edges."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from baker.config import Config, ConfigError, load_config
from baker.errors import MeshError
from baker.io.gltf import read_glb, write_glb
from baker.io.images import read_image
from baker.io.mesh import load_mesh
from baker.lowpoly import prepare_low
from baker.mesh import hard_edges
from baker.pipeline import run_job, verify_job
from baker.shading import sample_bilinear
from baker.unwrap import UVKeep, UVXatlas, count_uv_charts
from fixtures import angles_deg, grid

INNER, RADIUS = 0.9, 0.1  # the rounded box: the points within RADIUS of the cube [-INNER, INNER]^3
SIZE = [768, 512]  # 3 x 2 cells of 256 x 256 texels, one face of the cube each

# the six faces of the cube: a rotation taking the +z face (x, y, 1) there, proper (orientation kept)
FACES = [np.array(r, float) for r in (
    [[0, 0, 1], [1, 0, 0], [0, 1, 0]],     # +x: local (s, t, 1) -> (1, s, t)
    [[0, 0, -1], [-1, 0, 0], [0, 1, 0]],   # -x
    [[0, 1, 0], [0, 0, 1], [1, 0, 0]],     # +y: (t, 1, s)
    [[0, -1, 0], [0, 0, -1], [1, 0, 0]],   # -y
    [[1, 0, 0], [0, 1, 0], [0, 0, 1]],     # +z
    [[-1, 0, 0], [0, 1, 0], [0, 0, -1]],   # -z
)]


def face_grid(coords):
    """The +z face of the cube, a grid over ``coords`` x ``coords`` at z = 1: (positions, faces)."""
    s, t = np.meshgrid(coords, coords, indexing="xy")
    positions = np.stack([s.ravel(), t.ravel(), np.ones(s.size)], axis=1)
    n = len(coords)
    a = (np.arange(n - 1)[None, :] + n * np.arange(n - 1)[:, None]).ravel()
    faces = np.concatenate([np.stack([a, a + 1, a + n + 1], 1), np.stack([a, a + n + 1, a + n], 1)])
    return positions, faces


def rounded_box(path, bevel_steps=8, flat_steps=18):
    """The bevelled high-poly as an OBJ with its closed-form normals (vn): the cube's surface, fine
    near the edges, pushed onto the rounded box p -> c + RADIUS (p - c) / |p - c|, c = clamp(p)."""
    coords = np.concatenate([np.linspace(-1, -INNER, bevel_steps + 1), np.linspace(-INNER, INNER, flat_steps + 1)[1:-1],
                             np.linspace(INNER, 1, bevel_steps + 1)])
    local, local_faces = face_grid(coords)
    positions = np.concatenate([local @ r.T for r in FACES])
    faces = np.concatenate([local_faces + k * len(local) for k in range(6)])
    _, welded = np.unique(np.round(positions, 12), axis=0, return_inverse=True)
    welded = welded.reshape(-1)
    cube = np.zeros((welded.max() + 1, 3))
    cube[welded] = positions
    centre = np.clip(cube, -INNER, INNER)
    normals = (cube - centre) / np.linalg.norm(cube - centre, axis=1, keepdims=True)
    surface = centre + RADIUS * normals
    lines = [f"v {x:.17g} {y:.17g} {z:.17g}" for x, y, z in surface]
    lines += [f"vn {x:.17g} {y:.17g} {z:.17g}" for x, y, z in normals]
    lines += [f"f {a}//{a} {b}//{b} {c}//{c}" for a, b, c in welded[faces] + 1]
    Path(path).write_text("\n".join(lines) + "\n")
    return Path(path)


def cell_uv(k, s, t):
    """Face k's UVs at local (s, t) in [-1, 1]^2: cell (k % 3, k // 3) of the 3 x 2 layout, u along s, v along t."""
    return np.stack([(k % 3 + 0.5 + 0.45 * s) / 3, (k // 3 + 0.5 + 0.45 * t) / 2], axis=-1)


def hard_cube(path, groups=False):
    """The hard-edged low-poly cube: four vertices a face with the face's normal (vn), or with
    ``groups`` no vn and one smoothing group a face; UVs one chart a face (``cell_uv``)."""
    corners = np.array([[-1, -1, 1], [1, -1, 1], [1, 1, 1], [-1, 1, 1]], float)
    lines, faces = [], []
    for k, r in enumerate(FACES):
        lines += [f"v {x:g} {y:g} {z:g}" for x, y, z in corners @ r.T]
        lines += [f"vt {u:.17g} {v:.17g}" for u, v in cell_uv(k, corners[:, 0], corners[:, 1])]
        lines += [] if groups else ["vn {:g} {:g} {:g}".format(*r[:, 2])]
        base = 4 * k + 1
        quad = [base, base + 1, base + 2, base + 3]
        if groups:
            faces.append(f"s {k + 1}")
            faces.append("f " + " ".join(f"{i}/{i}" for i in quad))
        else:
            faces.append("f " + " ".join(f"{i}/{i}/{k + 1}" for i in quad))
    Path(path).write_text("\n".join(lines + faces) + "\n")
    return Path(path)


@pytest.fixture(scope="module")
def meshes(tmp_path_factory):
    folder = tmp_path_factory.mktemp("hard")
    return rounded_box(folder / "bevelled.obj"), hard_cube(folder / "cube.obj")


def bake(out, low, high, **changes):
    job = Config.model_validate({"jobs": [{"name": "cube", "type": "bake", "low": str(low), "high": str(high),
                                           "size": SIZE, "maps": {"normal": {}}, **changes}]}).jobs[0]
    run_job(job, base_dir=Path("/"), out_dir=out)
    return job


@pytest.fixture(scope="module")
def baked(meshes, tmp_path_factory):
    out = tmp_path_factory.mktemp("baked") / "cube"
    return bake(out, *reversed(meshes)), out


def closed_form(s, t):
    """The rounded box's normal where the ray from the +z face's point (s, t, 1) along -z meets it
    (local frame), and whether it does (not near the cube's corners)."""
    a, b = np.maximum(np.abs(s) - INNER, 0), np.maximum(np.abs(t) - INNER, 0)
    inside = RADIUS**2 - a * a - b * b
    hit = inside > 0
    z = np.sqrt(np.maximum(inside, 0))
    return np.stack([np.sign(s) * a, np.sign(t) * b, z], axis=-1) / RADIUS, hit


def test_hard_edged_cube_matches_the_closed_form_and_passes_verify(baked):
    """Defaults (file normals on both meshes): decoded at random points of every face through the
    face's known frame (T along +u = s, B along +v = t), the map is the rounded box's closed-form
    normal at the point the ray along the face normal meets; within 1 deg at p95."""
    job, out = baked
    report = json.loads((out / "report.json").read_text())
    assert report["counts"]["high_normals"] == "file" and report["counts"]["normals"] == "file"
    assert report["counts"]["hard_edges"] == 12 and report["metrics"]["hard_edges_in_charts"] == 0
    normal_map = read_image(out / "normal.png")
    rng = np.random.default_rng(0)
    errors = []
    for k, r in enumerate(FACES):
        s, t = rng.uniform(-1, 1, (2, 4000))
        expected, hit = closed_form(s, t)
        colour = sample_bilinear(normal_map, cell_uv(k, s, t))
        decoded = colour[:, :3] * 2 - 1  # (x along T, y along B, z along N) = the local frame's axes
        errors.append(angles_deg(decoded @ r.T, expected @ r.T)[hit])
    errors = np.concatenate(errors)
    assert np.percentile(errors, 95) < 1.0, np.percentile(errors, [50, 95, 99])
    result = verify_job(job, base_dir=Path("/"), out_dir=out)
    assert result["passed"], [c for c in result["checks"] if not c["passed"]]
    assert result["metrics"]["normal"]["seam_edges"] == 12


def break_chart_tangents(out, face_axis, how):
    """mesh.glb with the tangents of the chart whose face normal is ``face_axis`` turned 90 deg
    about it (``how`` 'rotate') or mirrored (handedness w negated: 'flip')."""
    low = read_glb(out / "mesh.glb")
    chart = np.abs(low["normals"] @ face_axis - 1) < 1e-6
    tangents = low["tangents"].copy()
    if how == "rotate":
        tangents[chart, :3] = np.cross(low["normals"][chart], tangents[chart, :3])
    else:
        tangents[chart, 3] *= -1
    textures = {"normalTexture": out / "normal.png"}
    write_glb(out / "mesh.glb", positions=low["positions"], faces=low["faces"], normals=low["normals"], uv=low["uv"],
              tangents=tangents, textures=textures)
    return int(chart.sum())


@pytest.mark.parametrize("how", ["rotate", "flip"])
def test_a_chart_with_mismatched_tangents_fails_the_seam_check(baked, tmp_path, how):
    job, out = baked
    shutil.copytree(out, tmp_path / "cube")
    assert break_chart_tangents(tmp_path / "cube", np.array([1.0, 0.0, 0.0]), how) == 4
    result = verify_job(job, base_dir=Path("/"), out_dir=tmp_path / "cube")
    failed = {c["metric"] for c in result["checks"] if not c["passed"]}
    assert "seam_p95_deg" in failed, result["metrics"]["normal"]


def test_seam_check_without_the_high_polys_jump_would_fail_the_correct_bake(baked):
    """The seam metric of before (the two sides' angle alone) fails this correct bake, so the test
    above is not passing on a metric that ignores seams."""
    from baker.bakes.normal import seam_check

    _, out = baked
    low = read_glb(out / "mesh.glb")
    metrics = seam_check(low, read_image(out / "normal.png"), space="tangent", convention="opengl")
    assert metrics["seam_p95_deg"] > 15.0


def test_file_normals_are_what_the_high_poly_bakes_to(tmp_path):
    """A flat high-poly whose file normals lean 20 deg: the default bakes the file's normals (the
    report says 'file'), high_normals: smooth bakes the flat plane's."""
    high = grid(8, x0=-0.1, x1=1.1)
    high["positions"][:, 1] = high["positions"][:, 1] * 1.2 - 0.1
    lean = np.array([np.sin(np.radians(20)), 0.0, np.cos(np.radians(20))])
    lines = [f"v {x:.17g} {y:.17g} {z:.17g}" for x, y, z in high["positions"]] + ["vn {:.17g} {:.17g} {:.17g}".format(*lean)]
    lines += [f"f {a}//1 {b}//1 {c}//1" for a, b, c in high["faces"] + 1]
    (tmp_path / "high.obj").write_text("\n".join(lines) + "\n")
    low = grid(4)
    lines = [f"v {x:g} {y:g} {z:g}" for x, y, z in low["positions"]] + [f"vt {u:g} {v:g}" for u, v in low["uv"]]
    lines += [f"f {a}/{a} {b}/{b} {c}/{c}" for a, b, c in low["faces"] + 1]
    (tmp_path / "low.obj").write_text("\n".join(lines) + "\n")
    for high_normals, expected in ((None, lean), ("smooth", np.array([0.0, 0.0, 1.0]))):
        out = tmp_path / f"out_{high_normals}"
        maps = {"normal": {} if high_normals is None else {"high_normals": high_normals}}
        bake(out, tmp_path / "low.obj", tmp_path / "high.obj", size=32, maps=maps)
        decoded = read_image(out / "normal.png")[..., :3] * 2 - 1  # tangent frame = object axes here
        assert angles_deg(decoded, expected).max() < 0.1
        report = json.loads((out / "report.json").read_text())
        assert report["counts"]["high_normals"] == (high_normals or "file")
    # every face has one vn: its face normal would warn "faceted"; this lean is not the face normal
    assert not any("faceted" in w for w in report["warnings"])


def test_file_normals_that_are_face_normals_are_warned_of(tmp_path):
    high = grid(6, lambda x, y: (0.1 * x * x, 0.2 * x, 0 * y))
    corners = high["positions"][high["faces"]]
    normals = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    lines = [f"v {x:.17g} {y:.17g} {z:.17g}" for x, y, z in high["positions"]]
    lines += [f"vn {x:.17g} {y:.17g} {z:.17g}" for x, y, z in normals]
    lines += [f"f {a}//{k} {b}//{k} {c}//{k}" for k, (a, b, c) in enumerate(high["faces"] + 1, start=1)]
    (tmp_path / "high.obj").write_text("\n".join(lines) + "\n")
    bake(tmp_path / "out", tmp_path / "high.obj", tmp_path / "high.obj", size=16, uv={"method": "spherical"})
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert any("face normals (faceted)" in w for w in report["warnings"]), report["warnings"]


def test_obj_smoothing_groups_read_as_hard_edges(tmp_path):
    """A cube with one smoothing group a face and no vn loads with the face normals at every corner
    (12 hard edges), and bakes onto the bevelled cube as the vn cube does."""
    cube = load_mesh(hard_cube(tmp_path / "groups.obj", groups=True))
    assert cube.counts["normals"] == "smoothing groups" and cube.counts["smoothing_groups"] == 6
    corners = cube.positions[cube.faces]
    face = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    face /= np.linalg.norm(face, axis=1, keepdims=True)
    np.testing.assert_allclose(cube.normals[cube.faces], np.repeat(face[:, None], 3, axis=1), atol=1e-12)
    assert len(hard_edges(cube.positions, cube.faces, cube.normals)[0]) == 12


def test_smoothing_groups_smooth_within_a_group(tmp_path):
    """Two groups on a box: the four sides in one (smooth around), top and bottom off (faceted):
    the side corners get the mean of their two side faces, z = 0; the caps their own normal."""
    import trimesh

    box = trimesh.creation.box()
    side = np.abs(box.face_normals[:, 2]) < 0.5
    lines = [f"v {x:g} {y:g} {z:g}" for x, y, z in box.vertices]
    for group, chosen in (("1", side), ("off", ~side)):
        lines.append(f"s {group}")
        lines += ["f " + " ".join(str(i + 1) for i in face) for face in box.faces[chosen]]
    (tmp_path / "box.obj").write_text("\n".join(lines) + "\n")
    mesh = load_mesh(tmp_path / "box.obj")
    corners = mesh.normals[mesh.faces]
    positions = mesh.positions[mesh.faces]
    loaded_side = np.abs(np.cross(positions[:, 1] - positions[:, 0], positions[:, 2] - positions[:, 0])[:, 2]) < 1e-9
    expected_side = np.concatenate([np.sign(positions[..., :2]) / np.sqrt(2), np.zeros(positions.shape[:2] + (1,))], axis=-1)
    np.testing.assert_allclose(corners[loaded_side], expected_side[loaded_side], atol=1e-12)
    np.testing.assert_allclose(np.abs(corners[~loaded_side][..., 2]), 1.0, atol=1e-12)
    assert len(mesh.positions) == 16  # 8 corners, each split once between the sides and a cap


def folded_strip():
    """Two 4 x 4 grids meeting at a 10 deg fold (x = 1): faces xatlas would chart as one."""
    positions, faces = [], []
    for k, sign in enumerate((-1, 1)):
        half = grid(4)
        p = half["positions"].copy()
        x = p[:, 0] * sign
        p[:, 0], p[:, 2] = 1 + x * np.cos(np.radians(5)), np.abs(x) * np.sin(np.radians(5))
        positions.append(p)
        faces.append(half["faces"][:, ::sign] + k * len(p))
    return np.concatenate(positions), np.concatenate(faces)


def test_xatlas_cuts_its_charts_along_hard_edges():
    """auto_sharp at 5 deg makes the fold hard: xatlas charts it in two and nothing is left inside
    a chart; left to itself (low_normals: smooth, no hard edge) it charts the strip in one."""
    from baker.mesh import Mesh

    positions, faces = folded_strip()
    mesh = Mesh(positions, faces, source="fold")
    xatlas = UVXatlas(method="xatlas")
    smooth = prepare_low(mesh, uv=xatlas, size=(64, 64), normals="smooth")
    assert smooth.counts["uv_charts"] == 1 and smooth.counts["hard_edges"] == 0
    sharp = prepare_low(mesh, uv=xatlas, size=(64, 64), normals="auto_sharp", sharp_angle=5)
    assert sharp.counts["hard_edges"] == 4 and sharp.counts["hard_edge_patches"] == 2
    assert sharp.counts["uv_charts"] == 2 and sharp.metrics["hard_edges_in_charts"] == 0
    # the same hard edges under authored UVs that run across the fold: counted and warned of
    uv = np.column_stack([positions[:, 0] / 2, positions[:, 1]])
    kept = prepare_low(mesh.with_(uv=uv), uv=UVKeep(), size=(64, 64), normals="auto_sharp", sharp_angle=5)
    assert kept.metrics["hard_edges_in_charts"] == 4
    assert any("hard edges of the low-poly lie inside UV charts" in w for w in kept.warnings)
    assert count_uv_charts(kept.faces, kept.uv) == 1


def strip_obj(path):
    """The folded strip as an OBJ: each half's vertices with its face normal (vn: the fold is a
    hard edge) and UVs continuous across the fold (one chart)."""
    positions, faces = folded_strip()
    corners = positions[faces]
    face = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    half = (np.arange(len(faces)) >= len(faces) // 2).astype(int)
    normals = [face[half == k].mean(axis=0) / np.linalg.norm(face[half == k].mean(axis=0)) for k in (0, 1)]
    lines = [f"v {x:.17g} {y:.17g} {z:.17g}" for x, y, z in positions]
    lines += [f"vt {x / 2:.17g} {y:.17g}" for x, y, _ in positions]
    lines += ["vn {:.17g} {:.17g} {:.17g}".format(*n) for n in normals]
    lines += [f"f {a}/{a}/{k + 1} {b}/{b}/{k + 1} {c}/{c}/{k + 1}" for (a, b, c), k in zip(faces + 1, half)]
    Path(path).write_text("\n".join(lines) + "\n")
    return Path(path)


def test_hard_edges_inside_a_chart_fail_verify(tmp_path):
    """File normals with a hard fold under authored UVs that run across it: the bake warns, and
    verify's UV budget hard_edges_in_charts fails; low_normals: smooth (no hard edge) passes it."""
    strip = strip_obj(tmp_path / "strip.obj")
    for low_normals, expected in ((None, 4), ("smooth", 0)):
        out = tmp_path / f"out_{low_normals}"
        changes = {} if low_normals is None else {"low_normals": low_normals}
        job = bake(out, strip, strip, size=32, **changes)
        report = json.loads((out / "report.json").read_text())
        assert report["metrics"]["hard_edges_in_charts"] == expected
        assert any("inside UV charts" in w for w in report["warnings"]) == bool(expected)
        result = verify_job(job, base_dir=Path("/"), out_dir=out)
        failed = {c["metric"] for c in result["checks"] if not c["passed"]}
        assert ("hard_edges_in_charts" in failed) == bool(expected), result["checks"]


def test_option_errors(tmp_path, meshes):
    high, low = meshes
    config = tmp_path / "c.yaml"
    for line, message in (
        ("low_normals: file\n    low_sharp_angle: 30", "low_sharp_angle: splits auto_sharp normals"),
        ("maps: {normal: {high_normals: file, sharp_angle: 30}}", "sharp_angle: splits smooth high-poly normals"),
    ):
        config.write_text(f"jobs:\n  - name: a\n    type: bake\n    low: {low}\n    high: {high}\n    {line}\n")
        with pytest.raises(ConfigError, match=message):
            load_config(config)
    # file normals asked of meshes that have none: the error names the mesh and the way out
    bare = tmp_path / "bare.obj"
    positions, faces = folded_strip()
    bare.write_text("\n".join([f"v {x:g} {y:g} {z:g}" for x, y, z in positions]
                              + [f"f {a} {b} {c}" for a, b, c in faces + 1]) + "\n")
    for changes, message in (({"low_normals": "file", "uv": {"method": "spherical"}}, "low_normals is 'file' but the mesh has no"),
                             ({"maps": {"normal": {"high_normals": "file"}}, "uv": {"method": "spherical"}},
                              "high_normals is 'file' but the mesh has no normals")):
        with pytest.raises(MeshError, match=message):
            bake(tmp_path / "x", bare, bare, size=8, **changes)
