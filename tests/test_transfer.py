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


def _grid_obj(path, n, height=None):
    """The high-poly: an n x n vertex grid over the unit square, z = 0.01 (+ height(x, y)), with
    its UVs (_high_uv); no normals (baker shades it smooth)."""
    t = np.linspace(0.0, 1.0, n)
    x, y = np.meshgrid(t, t)
    z = 0.01 + (0 if height is None else height(x, y))
    u, v = _high_uv(x, y)
    lines = [f"v {a:.9f} {b:.9f} {c:.9f}" for a, b, c in zip(x.ravel(), y.ravel(), np.broadcast_to(z, x.shape).ravel())]
    lines += [f"vt {a:.9f} {b:.9f}" for a, b in zip(u.ravel(), v.ravel())]
    k = (np.arange(n - 1)[:, None] * n + np.arange(n - 1)[None, :]).ravel() + 1
    for a in k:
        lines += [f"f {a}/{a} {a + 1}/{a + 1} {a + n + 1}/{a + n + 1}", f"f {a}/{a} {a + n + 1}/{a + n + 1} {a + n}/{a + n}"]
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
