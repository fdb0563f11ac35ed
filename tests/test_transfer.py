"""Texture transfer (maps.transfer): a high-poly textured with known functions onto a low-poly whose
UVs are laid out differently (closed forms within a texel's footprint), and a tangent-space
normal map of a flat high-poly against the plain normal bake of the same detail as geometry.

The scene: the low-poly is the unit square z = 0, UV = 0.1 + 0.8 (x, y); the high-poly a grid over
the same square at z = 0.01 (flat) or z = 0.01 + h(x, y) (the detail as geometry), its UVs
(u_h, v_h) = (0.25 + 0.5 y, 0.75 - 0.5 x): turned a quarter, half the scale, so its tangent frame
(T along +y, B along -x) is not the low-poly's (T along +x, B along +y)."""

import json

import numpy as np
import pytest

from baker.conventions import decode_normals, encode_normals, srgb_to_linear
from baker.io.images import read_image, read_metadata, write_image
from test_cli import baker

SIZE = 64
TEXTURE = 256
AMPLITUDE, WAVES = 0.02, 2  # h = A sin(2 pi k x) sin(2 pi k y)


def _high_uv(x, y):
    return 0.25 + 0.5 * y, 0.75 - 0.5 * x


def _grid_obj(path, n, height=None, columns=None):
    """The high-poly: an n x n vertex grid over the unit square, z = 0.01 (+ height(x, y)), with
    its UVs (_high_uv); no normals (baker shades it smooth). columns: the grid's x instead (n rows)."""
    t = np.linspace(0.0, 1.0, n)
    x, y = np.meshgrid(t if columns is None else columns, t)
    z = 0.01 + (0 if height is None else height(x, y))
    u, v = _high_uv(x, y)
    lines = [f"v {a:.9f} {b:.9f} {c:.9f}" for a, b, c in zip(x.ravel(), y.ravel(), np.broadcast_to(z, x.shape).ravel())]
    lines += [f"vt {a:.9f} {b:.9f}" for a, b in zip(u.ravel(), v.ravel())]
    w = x.shape[1]
    k = (np.arange(n - 1)[:, None] * w + np.arange(w - 1)[None, :]).ravel() + 1
    for a in k:
        lines += [f"f {a}/{a} {a + 1}/{a + 1} {a + w + 1}/{a + w + 1}", f"f {a}/{a} {a + w + 1}/{a + w + 1} {a + w}/{a + w}"]
    path.write_text("\n".join(lines) + "\n")


def _low_obj(path):
    path.write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0.1 0.1\nvt 0.9 0.1\nvt 0.9 0.9\nvt 0.1 0.9\n"
                    "vn 0 0 1\nf 1/1/1 2/2/1 3/3/1\nf 1/1/1 3/3/1 4/4/1\n")


def _texture(function):
    """(TEXTURE, TEXTURE, C) function(u, v) at the texture's texel centres (row 0 = v near 1)."""
    u = (np.arange(TEXTURE) + 0.5) / TEXTURE
    v = 1 - (np.arange(TEXTURE) + 0.5) / TEXTURE
    return np.asarray(function(*np.broadcast_arrays(u[None, :], v[:, None])), np.float32)


def _texel_points(margin):
    """The low-poly's texel centres as points (x, y) of the square, and the texels at least
    ``margin`` texels inside its UV square."""
    u = (np.arange(SIZE) + 0.5) / SIZE
    v = 1 - (np.arange(SIZE) + 0.5) / SIZE
    x, y = np.broadcast_arrays((u[None, :] - 0.1) / 0.8, (v[:, None] - 0.1) / 0.8)
    m = margin / SIZE / 0.8
    return x, y, (x > m) & (x < 1 - m) & (y > m) & (y < 1 - m)


def _run(tmp_path, jobs):
    lines = ["output: out", "jobs:"]
    for name, high, maps in jobs:
        lines += [f"  - name: {name}", "    type: bake", "    low: low.obj", f"    high: {high}", f"    size: {SIZE}",
                  f"    maps: {maps}"]
    (tmp_path / "bake.yaml").write_text("\n".join(lines) + "\n")
    return baker("run", tmp_path / "bake.yaml", "--verify", "--quiet")


def test_transfer_reproduces_known_functions(tmp_path):
    """A linear ramp (roughness = u_h), an sRGB ramp (base colour stored = v_h, RGB) and a checker
    (4 x 4 cells, 0.2 / 0.8) on the high-poly's UVs: the transferred maps hold them at the
    low-poly's texel centres. A linear function survives box mips and bilinear lookups exactly, so
    the ramps are off only by the hit's offset from the texel centre (a sub-sample: at most a
    quarter texel along each axis), |grad| sqrt(2) / 4 texel, and the sRGB round trip; the checker
    is exact farther than the filter's reach from its edges (8 texture texels: a level 2 texel
    spans 4, bilinear reaches one more each way) and blurred near them. The mip level
    matches the footprint: a texel is 0.5 / (0.8 * 64) of the high-poly's UVs, 2.5 texture texels,
    level log2(2.5) = 1.32."""
    _low_obj(tmp_path / "low.obj")
    _grid_obj(tmp_path / "high.obj", 17)
    write_image(tmp_path / "roughness.png", _texture(lambda u, v: u[..., None]), fmt="png16")
    write_image(tmp_path / "albedo.png", _texture(lambda u, v: np.stack([v, v, v], -1)), fmt="png16")
    checker = lambda u, v: np.where((np.floor(4 * u) + np.floor(4 * v)) % 2 == 0, 0.8, 0.2)  # noqa: E731
    write_image(tmp_path / "mask.png", _texture(lambda u, v: checker(u, v)[..., None]), fmt="png16")
    maps = "{transfer: {inputs: {roughness: roughness.png, base_color: albedo.png, mask: mask.png}, format: png16}}"
    result = _run(tmp_path, [("ramps", "high.obj", maps)])
    assert result.returncode == 0, result.stderr
    out = tmp_path / "out" / "ramps"
    report = json.loads((out / "report.json").read_text())
    assert report["outputs"]["transfer"] == {f"transfer_{k}": f"transfer_{k}.png" for k in ("roughness", "base_color", "mask")}
    assert np.allclose(report["metrics"]["transfer"]["levels"]["roughness"], np.log2(2.5), atol=1e-6)
    assert read_metadata(out / "transfer_base_color.png")["baker:encoding"] == "sRGB"

    x, y, inside = _texel_points(1.5)
    u_h, v_h = _high_uv(x, y)
    texel = 1 / (0.8 * SIZE)  # mesh units
    reach = 0.5 * texel * np.sqrt(2) / 4  # |grad u_h| = |grad v_h| = 0.5 per unit
    roughness = read_image(out / "transfer_roughness.png")[..., 0]
    assert np.abs(roughness - u_h)[inside].max() < reach + 1e-4
    assert np.ptp(u_h[inside]) > 0.45  # the ramp spans the map
    base = read_image(out / "transfer_base_color.png")
    assert base.shape[2] == 3
    # the sRGB ramp is filtered in linear: off by the footprint's mean of a curve, below 1e-3 here
    assert np.abs(base[..., 1] - v_h)[inside].max() < reach + 1e-3
    mask = read_image(out / "transfer_mask.png")[..., 0]
    edge = np.minimum(np.abs(4 * u_h - np.round(4 * u_h)), np.abs(4 * v_h - np.round(4 * v_h))) / 4
    far = inside & (edge > 8 / TEXTURE)
    assert far.sum() > 1000
    assert np.abs(mask - checker(u_h, v_h))[far].max() < 1e-4
    near = inside & (edge < 3 / TEXTURE)
    assert near.sum() and np.abs(mask - checker(u_h, v_h))[near].min() > 0.02  # filtered at the edges: the test can tell


def _detail_normal(x, y):
    """The world normal of z = h(x, y) (unnormalised (-h_x, -h_y, 1))."""
    w = 2 * np.pi * WAVES
    hx = AMPLITUDE * w * np.cos(w * x) * np.sin(w * y)
    hy = AMPLITUDE * w * np.sin(w * x) * np.cos(w * y)
    n = np.stack(np.broadcast_arrays(-hx, -hy, np.ones_like(x)), -1)
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


@pytest.mark.parametrize("convention", ["opengl", "directx"])
def test_a_transferred_normal_map_equals_the_bake_of_the_same_detail(tmp_path, convention):
    """The detail h = 0.02 sin(4 pi x) sin(4 pi y) as geometry (a 161 x 161 grid), normal-baked; and
    as a tangent-space normal map of the flat high-poly in its own (quarter-turned) tangent frame,
    transferred: the two normal maps agree within 1 degree mean over the covered texels (and the
    detail bends the normals by far more than that)."""
    _low_obj(tmp_path / "low.obj")
    _grid_obj(tmp_path / "flat.obj", 17)
    _grid_obj(tmp_path / "detail.obj", 161, lambda x, y: AMPLITUDE * np.sin(2 * np.pi * WAVES * x) * np.sin(2 * np.pi * WAVES * y))

    def high_tangent_space(u, v):  # (u_h, v_h) -> (x, y) = (1.5 - 2 v_h, 2 u_h - 0.5); T_h = +y, B_h = -x
        n = _detail_normal(1.5 - 2 * v, 2 * u - 0.5)
        return encode_normals(np.stack([n[..., 1], -n[..., 0], n[..., 2]], -1), convention=convention)

    write_image(tmp_path / "high_normal.png", _texture(high_tangent_space), fmt="png16")
    result = _run(tmp_path, [
        ("bake", "detail.obj", f"{{normal: {{convention: {convention}}}}}"),
        ("transfer", "flat.obj", f"{{transfer: {{inputs: {{normal: high_normal.png}}, convention: {convention}, format: png16}}}}")])
    assert result.returncode == 0, result.stderr
    baked = decode_normals(read_image(tmp_path / "out" / "bake" / "normal.png"), convention=convention)
    moved = decode_normals(read_image(tmp_path / "out" / "transfer" / "transfer_normal.png"), convention=convention)
    *_, inside = _texel_points(0.5)
    angle = np.degrees(np.arccos(np.clip((baked * moved).sum(-1), -1, 1)))[inside]
    assert angle.mean() < 1.0, angle.mean()
    flat = np.degrees(np.arccos(np.clip(baked[..., 2], -1, 1)))[inside]
    assert flat.mean() > 5.0  # the detail is there to transfer


def _ramp(t):
    """The stored value of an 8-bit ramp whose texel k of 256 holds k / 255: linear in the texel
    centre's coordinate t = (k + 0.5) / 256, so bilinear lookups and box mips keep it exactly."""
    return (256 * t - 0.5) / 255


def _image(function):
    """A PIL 8-bit image of function(u, v) -> (..., C) in [0, 1] at TEXTURE^2 texel centres (row 0 = v near 1)."""
    from PIL import Image

    values = _texture(function)
    values = np.round(np.broadcast_to(values, (TEXTURE, TEXTURE, values.shape[-1])) * 255).astype(np.uint8)
    return Image.fromarray(values[..., 0] if values.shape[2] == 1 else values)


def _glb(path, parts):
    """A GLB of the high-poly grid (_grid_obj's, 17 x 17, z = 0.01, UVs _high_uv) cut at x = 0.5
    into the parts [(node name, x range, trimesh PBRMaterial keywords)], each its own material."""
    import trimesh
    from trimesh.visual import TextureVisuals
    from trimesh.visual.material import PBRMaterial

    scene = trimesh.Scene()
    for name, (x0, x1), material in parts:
        columns = np.linspace(x0, x1, int(round(16 * (x1 - x0))) + 1)
        x, y = np.meshgrid(columns, np.linspace(0.0, 1.0, 17))
        rows, cols = x.shape
        k = (np.arange(rows - 1)[:, None] * cols + np.arange(cols - 1)[None, :]).ravel()
        faces = np.concatenate([np.stack([k, k + 1, k + cols + 1], 1), np.stack([k, k + cols + 1, k + cols], 1)])
        vertices = np.stack([x.ravel(), y.ravel(), np.full(x.size, 0.01)], 1)
        uv = np.stack(_high_uv(x.ravel(), y.ravel()), 1)
        mesh = trimesh.Trimesh(vertices, faces, process=False,
                               visual=TextureVisuals(uv=uv, material=PBRMaterial(name=f"{name}_material", **material)))
        scene.add_geometry(mesh, node_name=name, geom_name=f"{name}_mesh")
    scene.export(path)


def test_transfer_takes_the_gltf_material_textures(tmp_path):
    """maps.transfer with one file input (mask) and a GLB high-poly whose material has all five glTF
    textures: the five come from the GLB, the mask from its file. Closed forms (u_h, v_h the hit's
    high-poly UV, f the 8-bit ramp, exact under the filters): base colour RGB = (f(u_h), f(v_h),
    128/255), sRGB, so off by the hit's offset and the sRGB round trip as in the file test;
    metallic-roughness G = 0.5 f(u_h) (roughnessFactor 0.5), B = f(v_h); occlusion f(v_h); emissive
    (sRGB) = srgb(emissiveFactor * linear(f(u_h))) with the factor (1, 0.5, 0.25); the flat normal
    texture (128, 128, 255) in the high-poly's quarter-turned frame: (-e, e, 1) in the low-poly's,
    e = 1/255 (the 8-bit 128's offset from 0.5, decoded)."""
    from baker.conventions import linear_to_srgb

    _low_obj(tmp_path / "low.obj")
    base = _image(lambda u, v: np.stack(np.broadcast_arrays(_ramp(u), _ramp(v), 128 / 255), -1))
    grey_u = _image(lambda u, v: np.stack([_ramp(u)] * 3, -1))
    metal_rough = _image(lambda u, v: np.stack(np.broadcast_arrays(0.0, _ramp(u), _ramp(v)), -1))
    occlusion = _image(lambda u, v: np.stack([_ramp(v)] * 3, -1))
    flat = _image(lambda u, v: np.stack(np.broadcast_arrays(128 / 255, 128 / 255, 1.0), -1))
    _glb(tmp_path / "high.glb", [("plate_high", (0.0, 1.0), dict(
        baseColorTexture=base, metallicRoughnessTexture=metal_rough, roughnessFactor=0.5, occlusionTexture=occlusion,
        emissiveTexture=grey_u, emissiveFactor=[1.0, 0.5, 0.25], normalTexture=flat))])
    checker = lambda u, v: np.where((np.floor(4 * u) + np.floor(4 * v)) % 2 == 0, 0.8, 0.2)  # noqa: E731
    write_image(tmp_path / "mask.png", _texture(lambda u, v: checker(u, v)[..., None]), fmt="png16")
    result = _run(tmp_path, [("gltf", "high.glb", "{transfer: {inputs: {mask: mask.png}, format: png16}}")])
    assert result.returncode == 0, result.stderr
    out = tmp_path / "out" / "gltf"
    report = json.loads((out / "report.json").read_text())
    keys = ("mask", "base_color", "metallic_roughness", "normal", "occlusion", "emissive")
    assert list(report["outputs"]["transfer"]) == [f"transfer_{k}" for k in keys]
    assert read_metadata(out / "transfer_base_color.png")["baker:source"] == "glTF material plate_high_material"
    assert read_metadata(out / "transfer_emissive.png")["baker:encoding"] == "sRGB"

    x, y, inside = _texel_points(1.5)
    u_h, v_h = _high_uv(x, y)
    reach = 0.5 / (0.8 * SIZE) * np.sqrt(2) / 4 * 256 / 255  # the hit's offset times the ramp's slope
    maps = {k: read_image(out / f"transfer_{k}.png") for k in keys}
    assert maps["base_color"].shape[2] == 3 and maps["occlusion"].shape[2] == 1
    assert np.abs(maps["base_color"][..., 0] - _ramp(u_h))[inside].max() < reach + 1e-3
    assert np.abs(maps["base_color"][..., 1] - _ramp(v_h))[inside].max() < reach + 1e-3
    assert np.abs(maps["base_color"][..., 2] - 128 / 255)[inside].max() < 1e-3
    assert np.abs(maps["metallic_roughness"][..., 1] - 0.5 * _ramp(u_h))[inside].max() < 0.5 * reach + 1e-4
    assert np.abs(maps["metallic_roughness"][..., 2] - _ramp(v_h))[inside].max() < reach + 1e-4
    assert np.abs(maps["occlusion"][..., 0] - _ramp(v_h))[inside].max() < reach + 1e-4
    emissive = linear_to_srgb(np.array([1.0, 0.5, 0.25]) * srgb_to_linear(_ramp(u_h))[..., None])
    assert np.abs(maps["emissive"] - emissive)[inside].max() < reach + 2e-3
    assert np.ptp(_ramp(u_h)[inside]) > 0.45  # the ramps span the map
    e = 1 / 255
    normal = encode_normals(np.array([-e, e, 1.0]) / np.sqrt(1 + 2 * e * e))
    assert np.abs(maps["normal"] - normal)[inside].max() < 2e-4
    assert np.abs(maps["mask"][..., 0] - checker(u_h, v_h))[inside & (np.minimum(
        np.abs(4 * u_h - np.round(4 * u_h)), np.abs(4 * v_h - np.round(4 * v_h))) / 4 > 8 / TEXTURE)].max() < 1e-4


def test_each_part_of_a_gltf_high_poly_transfers_its_own_textures(tmp_path):
    """A high-poly of two parts (x < 0.5 and x > 0.5), each with its own material: the left's base
    colour R = f(u_h) and a metallic-roughness texture (G = f(u_h), B = f(v_h)); the right's base
    colour R = f(v_h) (and its baseColorFactor (1, 0.5, 1, 1) halving G's 200/255, in linear) and
    no metallic-roughness texture but roughnessFactor 0.25, metallicFactor 0.75. Every texel more
    than 1.5 texels from the cut holds its own part's values (the closed forms as in the one-part
    test); the right's metallic-roughness is its factors exactly (to the 16-bit step)."""
    from baker.conventions import linear_to_srgb

    _low_obj(tmp_path / "low.obj")
    left_base = _image(lambda u, v: np.stack(np.broadcast_arrays(_ramp(u), 0.0, 0.0), -1))
    right_base = _image(lambda u, v: np.stack(np.broadcast_arrays(_ramp(v), 200 / 255, 0.0), -1))
    metal_rough = _image(lambda u, v: np.stack(np.broadcast_arrays(0.0, _ramp(u), _ramp(v)), -1))
    _glb(tmp_path / "high.glb", [
        ("left_high", (0.0, 0.5), dict(baseColorTexture=left_base, metallicRoughnessTexture=metal_rough)),
        ("right_high", (0.5, 1.0), dict(baseColorTexture=right_base, baseColorFactor=[1.0, 0.5, 1.0, 1.0],
                                        roughnessFactor=0.25, metallicFactor=0.75))])
    result = _run(tmp_path, [("parts", "high.glb", "{transfer: {format: png16}}")])
    assert result.returncode == 0, result.stderr
    out = tmp_path / "out" / "parts"
    report = json.loads((out / "report.json").read_text())
    assert list(report["outputs"]["transfer"]) == ["transfer_base_color", "transfer_metallic_roughness"]
    assert read_metadata(out / "transfer_base_color.png")["baker:source"] == \
        "glTF material left_high_material, right_high_material"
    x, y, inside = _texel_points(1.5)
    u_h, v_h = _high_uv(x, y)
    margin = 1.5 / (0.8 * SIZE)
    left, right = inside & (x < 0.5 - margin), inside & (x > 0.5 + margin)
    assert left.sum() > 1000 and right.sum() > 1000
    reach = 0.5 / (0.8 * SIZE) * np.sqrt(2) / 4 * 256 / 255
    base = read_image(out / "transfer_base_color.png")
    assert np.abs(base[..., 0] - _ramp(u_h))[left].max() < reach + 1e-3
    assert np.abs(base[..., 0] - _ramp(v_h))[right].max() < reach + 1e-3
    assert np.abs(base[..., 1][left]).max() < 1e-4
    # 0.5 is stored as 128/255 by trimesh (8-bit factors)
    assert np.abs(base[..., 1][right] - linear_to_srgb(128 / 255 * srgb_to_linear(200 / 255))).max() < 1e-4
    mr = read_image(out / "transfer_metallic_roughness.png")
    assert np.abs(mr[..., 1] - _ramp(u_h))[left].max() < reach + 1e-4
    assert np.abs(mr[..., 2] - _ramp(v_h))[left].max() < reach + 1e-4
    assert np.abs(mr[..., 1][right] - 0.25).max() < 1e-4 and np.abs(mr[..., 2][right] - 0.75).max() < 1e-4


def test_transfer_without_inputs_needs_gltf_textures(tmp_path):
    """maps.transfer with no inputs on an OBJ high-poly (no glTF material) fails the job naming why."""
    _low_obj(tmp_path / "low.obj")
    _grid_obj(tmp_path / "high.obj", 17)
    result = _run(tmp_path, [("none", "high.obj", "{transfer: }")])
    assert result.returncode == 1
    assert "maps.transfer: no inputs given and" in result.stderr and "has no glTF material textures" in result.stderr


def test_a_list_of_a_glb_and_an_obj_high_poly_transfers_each_files_materials(tmp_path):
    """high: [left.glb, right.obj]: the GLB's half (x < 0.5) carries a base colour ramp R = f(u_h);
    the OBJ's half has no glTF material, so its texels take glTF's default factor, white (1, 1, 1)."""
    _low_obj(tmp_path / "low.obj")
    _glb(tmp_path / "left.glb", [("left_high", (0.0, 0.5), dict(
        baseColorTexture=_image(lambda u, v: np.stack(np.broadcast_arrays(_ramp(u), 0.0, 0.0), -1))))])
    _grid_obj(tmp_path / "right.obj", 17, columns=np.linspace(0.5, 1.0, 9))
    result = _run(tmp_path, [("mixed", "[left.glb, right.obj]", "{transfer: {format: png16}}")])
    assert result.returncode == 0, result.stderr
    base = read_image(tmp_path / "out" / "mixed" / "transfer_base_color.png")
    x, y, inside = _texel_points(1.5)
    u_h, _ = _high_uv(x, y)
    margin = 1.5 / (0.8 * SIZE)
    left, right = inside & (x < 0.5 - margin), inside & (x > 0.5 + margin)
    assert left.sum() > 1000 and right.sum() > 1000
    reach = 0.5 / (0.8 * SIZE) * np.sqrt(2) / 4 * 256 / 255
    assert np.abs(base[..., 0] - _ramp(u_h))[left].max() < reach + 1e-3
    assert (base[right] == 1.0).all()
