"""Bake groups beyond the shared projection: a group's own cage (groups.overrides.<name>.cage), and
the maps that cast rays of their own from the projection's hits (thickness, bent normals) or read
its heights (cone), on the two-part asset of sample_meshes/multipart/ (see test_groups.py)."""

import json

import numpy as np

from baker.conventions import decode_normals
from baker.io.images import read_image
from test_cli import baker
from test_groups import BARREL_PLUS_X, make_multipart

def _write(tmp_path, files):
    for name, parts in files.items():
        (tmp_path / name).write_text(make_multipart.obj_text(parts))


def _jobs(tmp_path, jobs, common):
    lines = ["output: out", "jobs:"]
    for name, extra in jobs.items():
        lines += [f"  - name: {name}", "    type: bake", *common, *extra]
    (tmp_path / "bake.yaml").write_text("\n".join(lines) + "\n")


def _cell(size, cell, margin=1.0):
    """(H, W) bool: texel centres inside the UV rectangle ``cell``, ``margin`` texels in."""
    (u0, u1), (v0, v1) = cell
    u = (np.arange(size) + 0.5) / size
    v = 1 - (np.arange(size) + 0.5) / size
    m = margin / size
    return (v[:, None] > v0 + m) & (v[:, None] < v1 - m) & (u[None, :] > u0 + m) & (u[None, :] < u1 - m)


def _barrel_cells(size):
    """The texels inside the barrel's six UV cells (make_multipart.obj_text's layout, u0 = 0)."""
    cells = [(((s % 3) / 6 + 0.01, (s % 3) / 6 + 1 / 6 - 0.01), ((s // 3) / 2 + 0.01, (s // 3) / 2 + 0.49))
             for s in range(6)]
    return np.any([_cell(size, cell) for cell in cells], axis=0)


def test_a_groups_own_cage_moves_that_groups_rays_only(tmp_path):
    """groups.overrides.barrel.cage: the barrel's low box grown by g = 0.1 on every side. On its +x
    side (x = -0.02, its high-poly's plane at x = -0.035) the cage point over P = (y, z) is
    P + g (1, 2y, 2z) (the corners move by (g, +-g, +-g), affine over the side), so the ray from C
    through P meets the plane 0.015 / cos(theta) beyond P: displacement d = -0.015 sqrt(1 + 4y^2 +
    4z^2) (-0.015 without the cage, by the nearest rule), within 1e-5 (float32 rays, one ray a
    texel centre). Every grip texel is bit-identical to the bake without the cage, and report.json
    counts the faces that cast from a cage (the barrel's 12)."""
    lo, hi = make_multipart.BARREL
    g = 0.1
    _write(tmp_path, {"low.obj": [("barrel_low", *make_multipart.BARREL, 0.0), ("grip_low", *make_multipart.GRIP, 0.5)],
                      "high.obj": [("barrel_high", *make_multipart.BARREL_HIGH, None),
                                   ("grip_high", *make_multipart.GRIP_HIGH, None),
                                   ("grip_high_bolt", *make_multipart.BOLT, None)],
                      "barrel_cage.obj": [("barrel_cage", [c - g for c in lo], [c + g for c in hi], 0.0)]})
    size = 64
    common = ["    low: low.obj", "    high: high.obj", "    low_normals: auto_sharp", f"    size: {size}",
              "    supersample: 1", "    maps: {normal: , displacement: }"]
    _jobs(tmp_path, {"plain": ["    groups: {match: name}"],
                     "caged": ["    groups: {match: name, overrides: {barrel: {cage: barrel_cage.obj}}}"]}, common)
    result = baker("run", tmp_path / "bake.yaml", "--quiet")
    assert result.returncode == 0, result.stderr
    out = tmp_path / "out"
    report = json.loads((out / "caged" / "report.json").read_text())
    assert report["metrics"]["projection"]["cage_faces"] == 12
    assert "groups.overrides.barrel.cage" in report["inputs"]
    maps = {job: {key: read_image(out / job / f"{key}.{ext}") for key, ext in (("displacement", "exr"), ("normal", "png"))}
            for job in ("plain", "caged")}

    side = _cell(size, BARREL_PLUS_X, margin=0.5)
    assert side.sum() > 150
    (u0, u1), (v0, v1) = BARREL_PLUS_X
    u = (np.arange(size) + 0.5) / size
    v = 1 - (np.arange(size) + 0.5) / size
    y = np.broadcast_to((-0.5 + (u - u0) / (u1 - u0))[None, :], (size, size))
    z = np.broadcast_to((-0.5 + (v - v0) / (v1 - v0))[:, None], (size, size))
    expected = -0.015 * np.sqrt(1 + 4 * y ** 2 + 4 * z ** 2)
    caged, plain = maps["caged"]["displacement"][..., 0], maps["plain"]["displacement"][..., 0]
    assert np.abs(plain[side] + 0.015).max() < 1e-5
    assert np.abs(caged[side] - expected[side]).max() < 1e-5, np.abs(caged[side] - expected[side]).max()
    assert (expected[side] < -0.0155).sum() > 0.5 * side.sum()  # the cage moved most of the side measurably

    grip = np.zeros((size, size), bool)
    grip[:, size // 2 + 1:] = True  # the grip's cells (u > 0.5; the column at 0.5 takes padding from both)
    assert (plain[grip] != 0).sum() > 1000
    for key in ("displacement", "normal"):
        assert np.array_equal(maps["caged"][key][grip], maps["plain"][key][grip]), key


def test_group_cage_errors_name_the_field(tmp_path):
    """A group cage with another topology than its group's low parts, a missing one and one on an
    unknown group each fail naming groups.overrides.<name>(.cage)."""
    _write(tmp_path, {"low.obj": [("barrel_low", *make_multipart.BARREL, 0.0), ("grip_low", *make_multipart.GRIP, 0.5)],
                      "high.obj": [("barrel_high", *make_multipart.BARREL_HIGH, None),
                                   ("grip_high", *make_multipart.GRIP_HIGH, None)],
                      "both.obj": [("a", *make_multipart.BARREL, 0.0), ("b", *make_multipart.GRIP, 0.5)]})
    common = ["    low: low.obj", "    high: high.obj", "    size: 32", "    maps: {normal: }"]
    _jobs(tmp_path, {"topology": ["    groups: {match: name, overrides: {barrel: {cage: both.obj}}}"],
                     "unknown": ["    groups: {match: name, overrides: {scope: {cage: both.obj}}}"]}, common)
    result = baker("run", tmp_path / "bake.yaml", "--quiet")
    assert result.returncode == 1
    assert "groups.overrides.barrel.cage:" in result.stderr and "topology of group barrel's low parts (24 vertices, " \
        "12 faces in the same order); it has 48 vertices, 24 faces" in result.stderr, result.stderr
    assert "groups.overrides.scope: no bake group of that name" in result.stderr
    _jobs(tmp_path, {"missing": ["    groups: {match: name, overrides: {barrel: {cage: nowhere.obj}}}"]}, common)
    result = baker("run", tmp_path / "bake.yaml", "--quiet")
    assert result.returncode == 2 and "missing.groups.overrides.barrel.cage:" in result.stderr, result.stderr
    assert "nowhere.obj: file not found" in result.stderr


def test_ray_maps_of_a_part_see_only_its_group(tmp_path):
    """Thickness, bent normals and the cone map of the two-part asset, against the barrel baked
    alone (its low and high parts only, the same UVs). On the barrel's +x side the grip lies 0.01
    outside it: without groups its projection hits the grip, whose solid is 1.02 deep, not the
    barrel's 0.975 (thickness, distance 2: measured mean difference > 0.005) and whose surface
    faces the barrel (bent normals turn: median > 45 degrees); and the bent normals' rays from the
    barrel's own high-poly would meet the grip 0.025 away. With groups every barrel texel equals
    the barrel alone: thickness bit for bit in more than 95% of them and within 1e-3 in all (the
    rays' origin offset scales with the caster's bounding box, the alone bake's smaller, so a ray
    through a box's edge may pass it on the other side: measured 35 of 1232 texels differ, by at
    most 3.5e-4), bent normals within 0.05 degrees (measured: bit for bit), the cone's depth bit for
    bit (it is the grouped projection's height; its cone ratios span the whole map, the grip's
    texels too); without groups the depth there differs (the grip's +0.01 for the barrel's -0.015)."""
    parts = {"barrel_low": ("barrel_low", *make_multipart.BARREL, 0.0), "grip_low": ("grip_low", *make_multipart.GRIP, 0.5),
             "barrel_high": ("barrel_high", *make_multipart.BARREL_HIGH, None),
             "grip_high": ("grip_high", *make_multipart.GRIP_HIGH, None),
             "grip_high_bolt": ("grip_high_bolt", *make_multipart.BOLT, None)}
    _write(tmp_path, {"low.obj": [parts["barrel_low"], parts["grip_low"]],
                      "high.obj": [parts["barrel_high"], parts["grip_high"], parts["grip_high_bolt"]],
                      "barrel_low.obj": [parts["barrel_low"]], "barrel_high.obj": [parts["barrel_high"]]})
    size = 64
    maps = ("    maps: {thickness: {samples: 16, distance: 2.0}, bent_normal: {samples: 16, distance: 0.5},"
            " height: {range: [-0.05, 0.05]}, cone: }")
    common = ["    low_normals: auto_sharp", f"    size: {size}", "    ray: {front: 0.05, back: 0.05}", maps,
              "    verify: {thickness: {noise_rmse: 0.1}}"]
    _jobs(tmp_path, {"grouped": ["    low: low.obj", "    high: high.obj", "    groups: {match: name}"],
                     "plain": ["    low: low.obj", "    high: high.obj"],
                     "alone": ["    low: barrel_low.obj", "    high: barrel_high.obj"]}, common)
    result = baker("run", tmp_path / "bake.yaml", "--quiet", "--verify")
    assert result.returncode == 0, result.stderr
    out = tmp_path / "out"
    # verify's seed + 1 thickness re-bake runs in the groups (its caster the grouped one)
    checks = json.loads((out / "grouped" / "report.json").read_text())["verify"]["metrics"]["thickness"]
    assert checks["nan_fraction"] == 0 and 0 < checks["noise_rmse"] < 0.1, checks
    images = {job: {key: read_image(out / job / f"{key}.png") for key in ("thickness", "bent_normal", "cone")}
              for job in ("grouped", "plain", "alone")}
    barrel = _barrel_cells(size)
    side = _cell(size, BARREL_PLUS_X)
    assert barrel.sum() > 1000 and side.sum() > 150

    def angle(a, b):
        return np.degrees(np.arccos(np.clip((decode_normals(a) * decode_normals(b)).sum(-1), -1, 1)))

    thick = {job: images[job]["thickness"][..., 0] for job in images}
    difference = np.abs(thick["grouped"][barrel] - thick["alone"][barrel])
    assert (difference == 0).mean() > 0.95 and difference.max() < 1e-3, (np.count_nonzero(difference), difference.max())
    assert np.abs(thick["plain"][side] - thick["alone"][side]).mean() > 0.005
    bent = {job: images[job]["bent_normal"][..., :3] for job in images}
    assert angle(bent["grouped"], bent["alone"])[barrel].max() < 0.05
    assert np.median(angle(bent["plain"], bent["alone"])[side]) > 45  # measured: 87 degrees
    depth = {job: images[job]["cone"][..., 0] for job in images}
    assert np.array_equal(depth["grouped"][barrel], depth["alone"][barrel])
    assert (np.abs(depth["plain"][side] - depth["alone"][side]) > 0.2).all()  # 0.025 of a 0.1 range
