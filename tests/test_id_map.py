"""ID maps (maps.id) and the projection's per-texel hit (project(hit_faces=True)) they read: colours
per material / object / bake group on the two-part asset of sample_meshes/multipart/ (closed form:
each part's UV cells hold its colour), vertex colours against a linear function, and the loading
of materials and vertex colours from OBJ and glTF."""

import importlib.util
import json

import numpy as np
import trimesh

from baker.bakes.id_map import MIN_COLOR_DISTANCE, id_color, palette
from baker.io.images import read_image, read_metadata
from baker.io.mesh import load_mesh, load_meshes
from baker.mesh import weld
from baker.projection import project
from baker.raycast import EmbreeCaster
from fixtures import SAMPLES
from test_cli import baker

MULTIPART = SAMPLES / "multipart"
_spec = importlib.util.spec_from_file_location("make_multipart", MULTIPART / "make_multipart.py")
make_multipart = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(make_multipart)
BARREL_PLUS_X = ((1 / 6 + 0.01, 1 / 3 - 0.01), (0.01, 0.49))  # the barrel's +x side's UV cell (u, v ranges)


def _cells(size, u0, margin=1.5):
    """(size, size) bool: texel centres inside the six UV cells of the box whose cells start at u0
    (make_multipart.obj_text), ``margin`` texels in from the cells' sides."""
    u = (np.arange(size) + 0.5) / size
    v = 1 - (np.arange(size) + 0.5) / size
    inside = np.zeros((size, size), bool)
    m = margin / size
    for s in range(6):
        a, b = u0 + (s % 3) / 6 + 0.01, (s // 3) / 2 + 0.01
        inside |= ((u[None, :] > a + m) & (u[None, :] < a + 1 / 6 - 0.02 - m)
                   & (v[:, None] > b + m) & (v[:, None] < b + 0.5 - 0.02 - m))
    return inside


def _within(size, cell, margin=1.5):
    (u0, u1), (v0, v1) = cell
    u = (np.arange(size) + 0.5) / size
    v = 1 - (np.arange(size) + 0.5) / size
    m = margin / size
    return (v[:, None] > v0 + m) & (v[:, None] < v1 - m) & (u[None, :] > u0 + m) & (u[None, :] < u1 - m)


def _hex(pixels):
    """(..., 3) stored values -> (...) int 0xrrggbb."""
    return np.round(np.asarray(pixels)[..., :3] * 255).astype(np.int64) @ np.array([65536, 256, 1])


def test_id_colors_are_stable_and_apart():
    """A name's colour is a function of the name (the value today, pinned: a change recolours every
    user's masks); a map's colours are at least MIN_COLOR_DISTANCE apart."""
    assert id_color("barrel") == "#84d04b" and id_color("steel") == id_color("steel")
    names = tuple(f"material_{k}" for k in range(12))
    colors, table = palette(names)
    assert list(table) == list(names) and len(set(table.values())) == 12
    rgb = colors.astype(np.float64) * 255
    distances = np.linalg.norm(rgb[:, None] - rgb[None], axis=2)[np.triu_indices(12, 1)]
    assert distances.min() >= MIN_COLOR_DISTANCE
    assert palette(("barrel",))[1] == {"barrel": id_color("barrel")}


def test_materials_and_vertex_colors_load_from_obj_and_gltf(tmp_path):
    """usemtl gives each face its material, also with parts; OBJ vertex colours (v x y z r g b)
    and glTF COLOR_0 come back per vertex; weld keeps them at the faces' corners; a list of files
    joins the materials by name."""
    lines = ["mtllib m.mtl", "o a", "v 0 0 0 1 0 0", "v 1 0 0 0 1 0", "v 0 1 0 0 0 1", "v 1 1 0 0.5 0.5 0.5",
             "vt 0 0", "vt 1 0", "vt 0 1", "vt 1 1", "usemtl red", "f 1/1 2/2 3/3", "usemtl blue", "f 2/2 4/4 3/3",
             "o b", "v 0 0 1 1 0 0", "v 1 0 1 0 1 0", "v 0 1 1 0 0 1", "vt 0 0", "vt 1 0", "vt 0 1",
             "usemtl red", "f 5/5 6/6 7/7"]
    (tmp_path / "m.obj").write_text("\n".join(lines) + "\n")
    (tmp_path / "m.mtl").write_text("newmtl red\nKd 1 0 0\nnewmtl blue\nKd 0 0 1\n")
    for parts in (False, True):
        mesh = load_mesh(tmp_path / "m.obj", parts=parts)
        assert sorted(mesh.material_names) == ["blue", "red"]
        names = np.array(mesh.material_names)[mesh.material]
        z = mesh.positions[mesh.faces][:, :, 2].mean(axis=1)
        corner_x = mesh.positions[mesh.faces][:, :, 0].max(axis=1)
        # the blue face is the one in z = 0 that reaches (1, 1)
        blue = (z == 0) & np.all(mesh.positions[mesh.faces][:, :, :2].sum(axis=2).max(axis=1, keepdims=True) == 2, axis=1)
        assert (names == np.where(blue, "blue", "red")).all() and corner_x.max() == 1
        # colour = (1, 0, 0) at (0, 0), (0, 1, 0) at (1, 0), (0, 0, 1) at (0, 1), grey at (1, 1)
        p = mesh.positions
        expected = np.where(p[:, :1] + p[:, 1:2] == 2, 0.5, np.stack([1 - p[:, 0] - p[:, 1], p[:, 0], p[:, 1]], 1))
        assert np.array_equal(mesh.colors[:, :3], expected.astype(np.float32)) and (mesh.colors[:, 3] == 1).all()
    welded = weld(mesh)
    assert len(welded.positions) < len(mesh.positions) and welded.uv is not None
    assert np.array_equal(welded.corner_values("colors"), mesh.colors[mesh.faces])
    assert np.array_equal(welded.corner_values("uv"), mesh.uv[mesh.faces])

    box = trimesh.creation.box()
    box.visual = trimesh.visual.ColorVisuals(box, vertex_colors=np.tile([255, 128, 0, 255], (8, 1)).astype(np.uint8))
    ball = trimesh.creation.icosphere(1)
    ball.visual = trimesh.visual.TextureVisuals(uv=np.zeros((len(ball.vertices), 2)),
                                                material=trimesh.visual.material.PBRMaterial(name="steel"))
    scene = trimesh.Scene()
    scene.add_geometry(box, node_name="box_high", geom_name="box")
    scene.add_geometry(ball, node_name="ball_high", geom_name="ball")
    scene.export(tmp_path / "t.glb")
    glb = load_mesh(tmp_path / "t.glb", parts=True)
    assert sorted(glb.material_names) == ["default", "steel"]
    ball_part = glb.part_names.index("ball_high")
    assert (np.array(glb.material_names)[glb.material[glb.part == ball_part]] == "steel").all()
    assert glb.colors is None  # only one part has colours: none kept (as for UVs)
    box.export(tmp_path / "box.glb")
    colored = load_mesh(tmp_path / "box.glb")
    assert np.allclose(colored.colors, [1, 128 / 255, 0, 1])
    joined = load_meshes([tmp_path / "m.obj", tmp_path / "t.glb"])
    assert set(joined.material_names) == {"red", "blue", "steel", "default"} and len(joined.material) == len(joined.faces)


def test_hit_faces_give_the_hit_point_of_the_sub_sample_nearest_the_centre():
    """Over a bumpy high-poly: at S = 1 the hit's face and barycentrics give the hit point the
    projection's hit_position holds (float32 rays); at S = 2 (adaptive or not) a point within a
    texel's footprint of it; misses are -1."""
    rng = np.random.default_rng(5)
    n = 24
    x, y = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n))
    z = 0.02 * rng.random((n, n)) + 0.01
    positions = np.stack([x, y, z], axis=-1).reshape(-1, 3)
    quads = (np.arange(n - 1)[:, None] * n + np.arange(n - 1)[None, :]).reshape(-1)
    faces = np.concatenate([np.stack([quads, quads + 1, quads + n + 1], 1), np.stack([quads, quads + n + 1, quads + n], 1)])
    high = {"positions": positions, "faces": faces}
    low = {"positions": np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]]), "faces": np.array([[0, 1, 2], [0, 2, 3]]),
           "normals": np.tile([0.0, 0, 1], (4, 1)), "uv": np.array([[0.0, 0], [1, 0], [1, 1], [0, 1]]) * 0.8 + 0.1}
    caster = EmbreeCaster(positions, faces)
    size = 32
    kwargs = dict(height=size, width=size, front=0.05, back=0.05, padding=0, caster=caster, hits=True, hit_faces=True)

    def point(result):
        f = np.maximum(result.hit_face, 0)
        b = result.hit_bary.astype(np.float64)
        c = positions[faces[f]]
        return c[..., 0, :] + b[..., :1] * (c[..., 1, :] - c[..., 0, :]) + b[..., 1:] * (c[..., 2, :] - c[..., 0, :])

    one = project(low, high, supersample=1, **kwargs)
    valid = one.hit_valid
    assert valid.sum() > 0.6 * size * size and ((one.hit_face >= 0) == valid).all()
    assert np.abs(point(one)[valid] - one.hit_position[valid]).max() < 1e-5
    assert (one.hit_bary[~valid] == 0).all()
    texel = 1 / (0.8 * size)  # a texel's width on the surface
    for adaptive in (0.0, 0.5):
        two = project(low, high, supersample=2, adaptive=adaptive, **kwargs)
        both = valid & two.hit_valid
        offset = np.linalg.norm((point(two) - point(one))[both][:, :2], axis=1)
        assert offset.max() <= texel * np.sqrt(2) / 4 + 1e-5  # a sub-sample nearest the centre: a quarter texel each way
        assert ((two.hit_face >= 0) == two.hit_valid).all()


def test_id_maps_colour_the_parts(tmp_path):
    """The two-part asset, its high-poly's parts given materials: with groups every texel of the
    barrel's UV cells takes steel's colour and every one of the grip's rubber's (material source),
    barrel's and grip's (group source); without groups (object source) the barrel's +x side takes
    grip_high's colour, as its rays hit the grip there. The colours are the names' (palette),
    listed in the report and the file, and the bake verifies (no unknown colour)."""
    high = []
    for line in make_multipart.high_text().splitlines():
        high.append(line)
        if line.startswith("o "):
            high.append("usemtl steel" if "barrel" in line else "usemtl rubber")
    (tmp_path / "high.obj").write_text("\n".join(high) + "\n")
    low = MULTIPART / "multipart_low.obj"
    size = 96
    common = ["    low_normals: auto_sharp", f"    size: {size}"]
    lines = ["output: out", "jobs:"]
    for name, source, extra, high_file in (("material", "material", ["    groups: {match: name}"], "high.obj"),
                                           ("group", "group", ["    groups: {match: name}"], "high.obj"),
                                           ("object", "object", [], MULTIPART / "multipart_high.obj")):
        lines += [f"  - name: {name}", "    type: bake", f"    low: {low}", f"    high: {high_file}", *common, *extra,
                  f"    maps: {{id: {{source: {source}}}}}"]
    (tmp_path / "bake.yaml").write_text("\n".join(lines) + "\n")
    result = baker("run", tmp_path / "bake.yaml", "--verify", "--quiet")
    assert result.returncode == 0, result.stderr
    barrel, grip = _cells(size, 0.0), _cells(size, 0.5)
    assert barrel.sum() > 1500 and grip.sum() > 1500
    for job, names in (("material", ("steel", "rubber")), ("group", ("barrel", "grip"))):
        pixels = _hex(read_image(tmp_path / "out" / job / "id.png"))
        report = json.loads((tmp_path / "out" / job / "report.json").read_text())
        table = report["metrics"]["id"]["colors"]
        assert table == palette(names)[1] and table[names[0]] == id_color(names[0])
        assert json.loads(read_metadata(tmp_path / "out" / job / "id.png")["baker:id_colors"]) == table
        assert (pixels[barrel] == int(table[names[0]][1:], 16)).all(), job
        assert (pixels[grip] == int(table[names[1]][1:], 16)).all(), job
        counts = report["metrics"]["id"]["texels"]
        assert counts[names[0]] >= barrel.sum() and counts[names[1]] >= grip.sum()
        assert report["verify"]["metrics"]["id"]["unknown_color_fraction"] == 0
    pixels = _hex(read_image(tmp_path / "out" / "object" / "id.png"))
    table = json.loads((tmp_path / "out" / "object" / "report.json").read_text())["metrics"]["id"]["colors"]
    assert set(table) == {"barrel_high", "grip_high", "grip_high_bolt"}
    side = _within(size, BARREL_PLUS_X)
    assert np.isin(pixels[side], [int(table[k][1:], 16) for k in ("grip_high", "grip_high_bolt")]).all()
    assert (pixels[barrel & ~side] == int(table["barrel_high"][1:], 16)).mean() > 0.95


def test_id_map_of_vertex_colours_interpolates_them(tmp_path):
    """A flat low-poly under a high-poly plane whose vertex colours are linear in x, y: at one ray a
    texel (its centre) the map holds c(x, y) = (0.2 + 0.6 x, 0.1 + 0.8 y, 0.9 - 0.5 x) at the
    texel's centre within the 16-bit step (vertex colours are float in the OBJ, interpolation of a
    linear function is exact). A high-poly without colours is an error naming the file."""
    n = 9
    grid = np.linspace(0.0, 1.0, n)
    color = lambda x, y: np.stack(np.broadcast_arrays(0.2 + 0.6 * x, 0.1 + 0.8 * y, 0.9 - 0.5 * x), -1)  # noqa: E731
    lines = []
    for y in grid:
        for x in grid:
            r, g, b = color(x, y)
            lines.append(f"v {x:.9f} {y:.9f} 0.01 {r:.9f} {g:.9f} {b:.9f}")
    lines += [f"vt {x:.9f} {y:.9f}" for y in grid for x in grid]
    for i in range(n - 1):
        for j in range(n - 1):
            a = i * n + j + 1
            lines += [f"f {a}/{a} {a + 1}/{a + 1} {a + n + 1}/{a + n + 1}", f"f {a}/{a} {a + n + 1}/{a + n + 1} {a + n}/{a + n}"]
    (tmp_path / "high.obj").write_text("\n".join(lines) + "\n")
    (tmp_path / "low.obj").write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\n"
                                      "vn 0 0 1\nf 1/1/1 2/2/1 3/3/1\nf 1/1/1 3/3/1 4/4/1\n")
    (tmp_path / "plain.obj").write_text("v 0 0 0.01\nv 1 0 0.01\nv 1 1 0.01\nv 0 1 0.01\nf 1 2 3\nf 1 3 4\n")
    size = 48
    lines = ["output: out", "jobs:"]
    for name, high in (("colors", "high.obj"), ("plain", "plain.obj")):
        lines += [f"  - name: {name}", "    type: bake", "    low: low.obj", f"    high: {high}", f"    size: {size}",
                  "    supersample: 1", "    maps: {id: {source: vertex_color, format: png16}}"]
    (tmp_path / "bake.yaml").write_text("\n".join(lines) + "\n")
    result = baker("run", tmp_path / "bake.yaml", "--quiet")
    assert result.returncode == 1 and "plain.obj has no vertex colours" in result.stderr, result.stderr
    pixels = read_image(tmp_path / "out" / "colors" / "id.png")[..., :3]
    u = (np.arange(size) + 0.5) / size
    v = 1 - (np.arange(size) + 0.5) / size
    expected = color(u[None, :], v[:, None])
    assert np.abs(pixels - expected).max() < 1.5 / 65535
