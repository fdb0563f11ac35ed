"""Bake groups (groups.match: name): part names, the grouped Embree caster, and bakes of the generated
two-part asset of sample_meshes/multipart/ whose parts nearly touch (see its make_multipart.py:
the barrel's +x side lies 0.015 above its own high-poly and 0.01 below the grip's, 0.008 below
the grip's bolt)."""

import hashlib
import importlib.util
import json

import numpy as np
import pytest
import trimesh
from pydantic import ValidationError

from baker.groups import Groups, group_name, match_groups
from baker.io.images import read_image
from baker.io.mesh import load_mesh
from baker.jobs.bake import BakeJob
from baker.lowpoly import prepare_low
from baker.bakes.normal import seam_check, seam_reference
from baker.conventions import decode_normals
from baker.io.gltf import read_glb
from baker.mesh import shading, weld
from baker.projection import project
from baker.raycast import EmbreeCaster, GroupedCaster
from fixtures import ROOT, SAMPLES
from test_cli import baker

MULTIPART = SAMPLES / "multipart"
_spec = importlib.util.spec_from_file_location("make_multipart", MULTIPART / "make_multipart.py")
make_multipart = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(make_multipart)
SIZE = 128
BARREL_PLUS_X = ((1 / 6 + 0.01, 1 / 3 - 0.01), (0.01, 0.49))  # its UV cell (u, v ranges): side 1 of the barrel


def test_group_names_strip_the_suffix_where_it_ends_a_word():
    for name, group in [("barrel_low", "barrel"), ("barrel_low.001", "barrel"), ("barrel", "barrel"),
                        ("barrel_lowres_low", "barrel_lowres"), ("low", "low")]:
        assert group_name(name, "_low") == group
    for name in ("barrel_high", "barrel_high_1", "barrel_high_bolt", "barrel_high.002"):
        assert group_name(name, "_high") == "barrel"
    assert group_name("barrel_highlight_high", "_high") == "barrel_highlight"


def test_match_groups_pairs_parts_and_names_the_unmatched():
    match = match_groups(np.array([0, 0, 1, 2]), ("grip_low", "barrel_low", "stock_low"),
                         np.array([0, 1, 2, 3, 3]), ("barrel_high", "barrel_high_bolt", "grip_high", "scope_high"),
                         Groups(match="name"))
    assert match.names == ("barrel", "grip")
    assert match.low.tolist() == [1, 1, 0, -1] and match.high.tolist() == [0, 0, 1, -1, -1]
    assert match.unmatched_low == ("stock_low",) and match.unmatched_high == ("scope_high",)
    assert match.unmatched_parts == 2


def test_grouped_caster_equals_one_caster_per_group():
    """Each ray of a GroupedCaster finds exactly what an EmbreeCaster over its group's faces alone
    finds (face numbers mapped back to the whole mesh's), closest hits and occlusion (occluded_raw,
    over half the segment: some rays end short of their hit), and a ray of group -1 misses."""
    rng = np.random.default_rng(3)
    vertices = rng.uniform(-1, 1, (300, 3))
    faces = rng.integers(0, 300, (400, 3))
    faces = faces[(faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])]
    groups = rng.integers(0, 3, len(faces))
    n = 5000
    origins = rng.uniform(-1.5, 1.5, (n, 3)).astype(np.float32)
    directions = rng.normal(size=(n, 3)).astype(np.float32)
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    ray_groups = rng.integers(-1, 3, n).astype(np.int32)

    grouped = GroupedCaster(vertices, faces, groups)
    face, t, b1, b2 = grouped.intersect_raw(origins, directions, np.full(n, 4.0, np.float32), ray_groups)
    assert grouped.rays_cast == n
    assert (face[ray_groups < 0] == -1).all() and (t[ray_groups < 0] == 4.0).all()
    half = np.full(n, 2.0, np.float32)
    occluded = grouped.occluded_raw(origins, directions, half, ray_groups)
    assert grouped.rays_cast == 2 * n and (half == 2.0).all() and not occluded[ray_groups < 0].any()
    hits = blocked = 0
    for g in range(3):
        members = np.flatnonzero(groups == g)
        alone = EmbreeCaster(vertices, faces[members])
        rays = ray_groups == g
        f, t_g, b1_g, b2_g = alone.intersect_raw(origins[rays], directions[rays], np.full(rays.sum(), 4.0, np.float32))
        expected = np.where(f >= 0, members[np.maximum(f, 0)], -1)
        assert np.array_equal(face[rays], expected)
        assert np.array_equal(t[rays], t_g) and np.array_equal(b1[rays], b1_g) and np.array_equal(b2[rays], b2_g)
        assert np.array_equal(occluded[rays], alone.occluded_raw(origins[rays], directions[rays], half[rays]))
        hits += int((f >= 0).sum())
        blocked += int(occluded[rays].sum())
    assert hits > 500 and 0 < blocked < hits  # the comparison covers many hits, and rays ending short of them


def test_the_sample_files_are_what_the_script_writes():
    assert (MULTIPART / "multipart_low.obj").read_text() == make_multipart.low_text()
    assert (MULTIPART / "multipart_high.obj").read_text() == make_multipart.high_text()
    assert (MULTIPART / "multipart_barrel_cage.obj").read_text() == make_multipart.cage_text()


def test_load_mesh_parts_of_an_obj_and_a_glb(tmp_path):
    low = load_mesh(MULTIPART / "multipart_low.obj", parts=True)
    assert sorted(low.part_names) == ["barrel_low", "grip_low"]
    assert np.bincount(low.part).tolist() == [12, 12]
    for k, name in enumerate(low.part_names):  # each part's faces lie on its side of the gap
        x = low.positions[low.faces[low.part == k]][..., 0]
        assert (x <= -0.02).all() if name.startswith("barrel") else (x >= 0.02).all()
    assert load_mesh(MULTIPART / "multipart_low.obj").part is None  # without parts: as before

    scene = trimesh.Scene()
    for name, offset in (("scope_high", 0.0), ("scope_high_lens", 3.0)):
        box = trimesh.creation.box()
        scene.add_geometry(box, node_name=name, geom_name=f"mesh_{name}",
                           transform=trimesh.transformations.translation_matrix([offset, 0, 0]))
    scene.export(tmp_path / "scope.glb")
    high = load_mesh(tmp_path / "scope.glb", parts=True)
    assert sorted(high.part_names) == ["scope_high", "scope_high_lens"]  # the nodes' names, not the meshes'
    lens = high.part_names.index("scope_high_lens")
    assert np.allclose(high.positions[high.faces[high.part == lens]][..., 0].mean(), 3.0)


def _bake(low_text, high_text, tmp_path, *, grouped, rule="nearest"):
    """The normal, distance and hit maps of the low onto the high, as the bake job prepares them,
    with or without bake groups."""
    (tmp_path / "low.obj").write_text(low_text)
    (tmp_path / "high.obj").write_text(high_text)
    low_mesh = load_mesh(tmp_path / "low.obj", parts=True)
    high = weld(load_mesh(tmp_path / "high.obj", parts=True))
    low = prepare_low(low_mesh, normals="auto_sharp", size=(SIZE, SIZE)).arrays()
    front = back = 0.04 * high.diagonal
    if grouped:
        match = match_groups(low_mesh.part, low_mesh.part_names, high.part, high.part_names, Groups(match="name"))
        assert match.unmatched_parts == 0
        caster, low_groups = GroupedCaster(high.positions, high.faces, match.high), match.low
    else:
        caster, low_groups = EmbreeCaster(high.positions, high.faces), None
    return project(low, {"positions": high.positions, "faces": high.faces}, height=SIZE, width=SIZE, supersample=2,
                   front=front, back=back, normal=dict(space="tangent", convention="opengl"), distance=True,
                   hits=True, high_normals="face", caster=caster, low_groups=low_groups, padding=0, rule=rule)


def _texels_within(cell, margin):
    """(H, W) bool: texel centres inside the UV rectangle cell, ``margin`` texels in from its sides."""
    (u0, u1), (v0, v1) = cell
    u = (np.arange(SIZE) + 0.5) / SIZE
    v = 1 - (np.arange(SIZE) + 0.5) / SIZE
    m = margin / SIZE
    return ((v[:, None] > v0 + m) & (v[:, None] < v1 - m)) & ((u[None, :] > u0 + m) & (u[None, :] < u1 - m))


def test_groups_keep_each_parts_rays_on_its_own_high_poly(tmp_path):
    """Without groups the barrel's +x side bakes the grip (measured: every texel of it, the distance
    +0.01 or +0.008 outward); with groups none of the barrel's texels hit the grip, nor the grip's
    the barrel, and that side is at its own high-poly's -0.015 (float32 rays: 1e-5)."""
    low, high = make_multipart.low_text(), make_multipart.high_text()
    plain = _bake(low, high, tmp_path, grouped=False)
    grouped = _bake(low, high, tmp_path, grouped=True)
    barrel_uv = np.zeros((SIZE, SIZE), bool)
    barrel_uv[:, :SIZE // 2] = True  # the barrel's UVs are u < 0.5, the grip's u > 0.5
    side = _texels_within(BARREL_PLUS_X, 1.5)
    assert side.sum() > 800

    def crossing(result):  # texels whose mean hit is on the other part's high-poly (barrel x <= -0.035, grip >= -0.012)
        valid, x = result.hit_valid, result.hit_position[..., 0]
        return valid & barrel_uv & (x > -0.025) | valid & ~barrel_uv & (x < -0.025)

    crossed = crossing(plain)
    assert crossed[side].all() and crossed.sum() >= side.sum()
    assert np.all((np.abs(plain.distance[side] - 0.01) < 1e-5) | (np.abs(plain.distance[side] - 0.008) < 1e-5))
    assert crossing(grouped).sum() == 0
    assert np.abs(grouped.distance[side] + 0.015).max() < 1e-5
    assert grouped.hit_valid[side].all()


def test_groups_hold_for_the_first_hit_rule(tmp_path):
    """rule: first casts from 0.099 outside the barrel's +x side, inside the grip's high-poly:
    without groups it hits the grip's -x side (x = -0.01) or the bolt's (-0.012) first; with groups
    the barrel's own high-poly at -0.015."""
    low, high = make_multipart.low_text(), make_multipart.high_text()
    side = _texels_within(BARREL_PLUS_X, 1.5)
    plain = _bake(low, high, tmp_path, grouped=False, rule="first")
    grouped = _bake(low, high, tmp_path, grouped=True, rule="first")
    assert (plain.hit_position[side][:, 0] > -0.013).all()
    assert np.abs(grouped.distance[side] + 0.015).max() < 1e-5


def test_groups_change_nothing_where_parts_are_apart(tmp_path):
    """With the grip moved 3 units away no ray reaches another part, and the grouped bake equals the
    plain one bit for bit: the grouped scenes hit the same triangles at the same points."""
    shift = lambda lo, hi: ([lo[0] + 3, *lo[1:]], [hi[0] + 3, *hi[1:]])  # noqa: E731
    low = make_multipart.obj_text([("barrel_low", *make_multipart.BARREL, 0.0),
                                   ("grip_low", *shift(*make_multipart.GRIP), 0.5)])
    high = make_multipart.obj_text([("barrel_high", *make_multipart.BARREL_HIGH, None),
                                    ("grip_high", *shift(*make_multipart.GRIP_HIGH), None),
                                    ("grip_high_bolt", *shift(*make_multipart.BOLT), None)])
    plain = _bake(low, high, tmp_path, grouped=False)
    grouped = _bake(low, high, tmp_path, grouped=True)
    assert plain.hit_valid.sum() > 0.5 * plain.covered.sum()
    for key in ("normal", "distance", "hit_position", "hit_normal", "hit_valid"):
        assert np.array_equal(getattr(plain, key), getattr(grouped, key)), key
    assert plain.metrics["missed_rays"] == grouped.metrics["missed_rays"]


def test_groups_need_a_high_poly_and_known_keys():
    job = {"name": "j", "type": "bake", "low": "a.obj"}
    with pytest.raises(ValidationError, match="give high"):
        BakeJob.model_validate({**job, "groups": {"match": "name"}})
    with pytest.raises(ValidationError, match="low_sufix"):
        BakeJob.model_validate({**job, "high": "b.obj", "groups": {"match": "name", "low_sufix": "_lo"}})
    assert BakeJob.model_validate(job).groups.match == "none"


def test_multipart_config_and_unmatched_parts(tmp_path):
    """configs/multipart.yaml bakes and verifies; a high-poly missing the grip (and with a scope no
    low part has) fails verify on unmatched_parts, naming both; groups: {match: none} bakes what no
    groups key bakes, byte for byte."""
    result = baker("run", ROOT / "configs" / "multipart.yaml", "--verify", "--quiet", "--out", tmp_path / "sample")
    assert result.returncode == 0, result.stderr
    report = json.loads((tmp_path / "sample" / "multipart_groups" / "report.json").read_text())
    assert report["counts"]["groups"] == 2 and report["counts"]["high_parts"] == 3
    assert report["metrics"]["groups"]["unmatched_parts"] == 0

    (tmp_path / "high.obj").write_text(make_multipart.obj_text([
        ("barrel_high", *make_multipart.BARREL_HIGH, None), ("scope_high", [0, 2, 0], [1, 3, 1], None)]))
    low = MULTIPART / "multipart_low.obj"
    common = ["    high: high.obj", "    size: 64", "    low_normals: auto_sharp", "    maps: {normal: }"]
    jobs = [("unmatched", ["    groups: {match: name}"]), ("default", []),
            ("none", ["    groups: {match: none, high_suffix: _hi}"])]
    lines = ["output: out", "jobs:"]
    for name, extra in jobs:
        lines += [f"  - name: {name}", "    type: bake", f"    low: {low}", *common, *extra]
    (tmp_path / "bake.yaml").write_text("\n".join(lines) + "\n")
    result = baker("run", tmp_path / "bake.yaml", "--verify", "--quiet")
    assert result.returncode == 1 and "failed unmatched:" in result.stderr
    assert "unmatched_parts 2 > 0" in result.stderr, result.stderr
    report = json.loads((tmp_path / "out" / "unmatched" / "report.json").read_text())
    assert report["metrics"]["groups"]["unmatched_low"] == ["grip_low"]
    assert report["metrics"]["groups"]["unmatched_high"] == ["scope_high"]
    assert any("grip_low" in w for w in report["warnings"]) and any("scope_high" in w for w in report["warnings"])
    digest = lambda job: hashlib.sha256((tmp_path / "out" / job / "normal.png").read_bytes()).hexdigest()  # noqa: E731
    assert digest("default") == digest("none")
    for job in ("default", "none"):
        assert "groups" not in json.loads((tmp_path / "out" / job / "report.json").read_text())["metrics"]


def test_a_list_of_files_is_one_scene(tmp_path):
    """low: and high: as lists of files, one part each (named after the file: no o records), bake
    with groups as the one-file scene does: the same metrics and the same normal map within one
    16-bit step (the parts' faces come in another order)."""
    files = {"barrel_low": ("barrel_low", *make_multipart.BARREL, 0.0), "grip_low": ("grip_low", *make_multipart.GRIP, 0.5),
             "barrel_high": ("barrel_high", *make_multipart.BARREL_HIGH, None),
             "grip_high": ("grip_high", *make_multipart.GRIP_HIGH, None),
             "grip_high_bolt": ("grip_high_bolt", *make_multipart.BOLT, None)}
    for name, part in files.items():
        text = make_multipart.obj_text([part])
        (tmp_path / f"{name}.obj").write_text("\n".join(line for line in text.splitlines() if not line.startswith("o ")) + "\n")
    common = ["    size: 64", "    low_normals: auto_sharp", "    groups: {match: name}", "    maps: {normal: }"]
    lines = ["output: out", "jobs:",
             "  - name: files", "    type: bake", "    low: [barrel_low.obj, grip_low.obj]",
             "    high: [barrel_high.obj, grip_high.obj, grip_high_bolt.obj]", *common,
             "  - name: scene", "    type: bake", f"    low: {MULTIPART / 'multipart_low.obj'}",
             f"    high: {MULTIPART / 'multipart_high.obj'}", *common]
    (tmp_path / "bake.yaml").write_text("\n".join(lines) + "\n")
    result = baker("run", tmp_path / "bake.yaml", "--quiet")
    assert result.returncode == 0, result.stderr
    reports = {job: json.loads((tmp_path / "out" / job / "report.json").read_text()) for job in ("files", "scene")}
    assert reports["files"]["counts"]["low_parts"] == 2 and reports["files"]["counts"]["high_parts"] == 3
    assert reports["files"]["metrics"]["groups"]["names"] == ["barrel", "grip"]
    assert set(reports["files"]["inputs"]) >= {"low.0", "low.1", "high.0", "high.1", "high.2"}
    for key in ("missed_rays", "covered_texels", "sample_rays"):
        assert reports["files"]["metrics"]["projection"][key] == reports["scene"]["metrics"]["projection"][key]
    normals = [read_image(tmp_path / "out" / job / "normal.png") for job in ("files", "scene")]
    assert np.abs(normals[0] - normals[1]).max() <= 1.01 / 65535


def test_ao_rays_and_verify_seam_reference_see_only_their_group(tmp_path):
    """AO of the two-part asset, shaded faceted (the rays' hemisphere the face's own): with groups the
    barrel's +x side faces the grip 0.045 away but its occlusion rays see the barrel's own
    high-poly only, a convex box: AO is exactly 1 there (and
    verify's seed + 1 re-bake, grouped too, finds no noise); without groups the grip occludes it
    (measured: mean AO there below 0.5). Verify's seam check takes its reference in the groups too:
    0.001 deg p95 (16-bit steps); an ungrouped reference would see the grip from the barrel's +x
    side's seams (measured: 179.6 deg p95)."""
    size = 64
    lines = ["output: out", "jobs:"]
    for name, extra in (("grouped", ["    groups: {match: name}"]), ("plain", [])):
        lines += [f"  - name: {name}", "    type: bake", f"    low: {MULTIPART / 'multipart_low.obj'}",
                  f"    high: {MULTIPART / 'multipart_high.obj'}", "    low_normals: auto_sharp", f"    size: {size}",
                  *extra, "    maps: {normal: {high_normals: face}, ao: {samples: 32, distance: 0.5}}",
                  "    verify: {normal: {miss_fraction: 0.02}}"]  # 1.16%: rays at the boxes' UV cell edges at 64^2
    (tmp_path / "bake.yaml").write_text("\n".join(lines) + "\n")
    result = baker("run", tmp_path / "bake.yaml", "--verify", "--quiet")
    grouped = read_image(tmp_path / "out" / "grouped" / "ao.png")[..., 0]
    plain = read_image(tmp_path / "out" / "plain" / "ao.png")[..., 0]
    u = (np.arange(size) + 0.5) / size
    v = 1 - (np.arange(size) + 0.5) / size
    (u0, u1), (v0, v1) = BARREL_PLUS_X
    m = 1.5 / size
    side = (v[:, None] > v0 + m) & (v[:, None] < v1 - m) & (u[None, :] > u0 + m) & (u[None, :] < u1 - m)
    assert side.sum() > 150
    assert (grouped[side] == 1.0).all()
    assert plain[side].mean() < 0.5, plain[side].mean()
    report = json.loads((tmp_path / "out" / "grouped" / "report.json").read_text())
    assert report["verify"]["metrics"]["ao"]["noise_rmse"] < 0.03, report["verify"]["metrics"]["ao"]
    assert "failed grouped" not in result.stderr, result.stderr
    assert report["verify"]["metrics"]["normal"]["seam_p95_deg"] < 0.01

    out = tmp_path / "out" / "grouped"
    high = weld(load_mesh(MULTIPART / "multipart_high.obj", parts=True))
    reference = seam_reference(high, shading(load_mesh(MULTIPART / "multipart_high.obj", parts=True), "face"),
                               front=report["counts"]["ray_front"], back=report["counts"]["ray_back"], rule="nearest")
    ungrouped = seam_check(read_glb(out / "mesh.glb"), read_image(out / "normal.png"), space="tangent",
                           convention="opengl", reference=reference)
    assert ungrouped["seam_p95_deg"] > 90


def test_per_group_ray_distances_and_high_normals(tmp_path):
    """groups.overrides: the barrel's own ray.back of 0.01 cannot reach its high-poly 0.015 inside
    its +x side, so that side misses (and is filled: the displacement there is not -0.015) while
    every grip texel is bit-identical to the bake without overrides; the barrel's own
    high_normals: face makes its normal map exactly flat (the boxes' smooth default bends it near
    the edges), the grip again bit-identical, and that bake verifies (verify shades and casts per
    group as the bake did)."""
    size = 64
    jobs = {"base": "", "short": "overrides: {barrel: {ray: {back: 0.01}}}",
            "faceted": "overrides: {barrel: {high_normals: face}}"}
    lines = ["output: out", "jobs:"]
    for name, override in jobs.items():
        lines += [f"  - name: {name}", "    type: bake", f"    low: {MULTIPART / 'multipart_low.obj'}",
                  f"    high: {MULTIPART / 'multipart_high.obj'}", "    low_normals: auto_sharp", f"    size: {size}",
                  f"    groups: {{match: name, {override}}}", "    maps: {normal: , displacement: }",
                  "    verify: {normal: {miss_fraction: 0.02}}"]
    (tmp_path / "bake.yaml").write_text("\n".join(lines) + "\n")
    baker("run", tmp_path / "bake.yaml", "--verify", "--quiet")
    out = tmp_path / "out"
    reports = {name: json.loads((out / name / "report.json").read_text()) for name in jobs}
    assert all(r["status"] == "ok" for r in reports.values())
    assert reports["short"]["metrics"]["groups"]["ray"] == {"barrel": [reports["short"]["counts"]["ray_front"], 0.01]}
    assert reports["faceted"]["verify"]["passed"], reports["faceted"]["verify"]["checks"]

    u = (np.arange(size) + 0.5) / size
    v = 1 - (np.arange(size) + 0.5) / size
    (u0, u1), (v0, v1) = BARREL_PLUS_X
    m = 1.5 / size
    side = (v[:, None] > v0 + m) & (v[:, None] < v1 - m) & (u[None, :] > u0 + m) & (u[None, :] < u1 - m)
    barrel = np.zeros((size, size), bool)
    barrel[:, :size // 2] = True
    covered = read_image(out / "base" / "displacement.exr")[..., 0] != 0
    grip = covered & ~barrel
    assert grip.sum() > 1000
    maps = {name: {key: read_image(out / name / f"{key}.{ext}") for key, ext in (("normal", "png"), ("displacement", "exr"))}
            for name in jobs}
    assert np.abs(maps["base"]["displacement"][..., 0][side] + 0.015).max() < 1e-4
    assert (np.abs(maps["short"]["displacement"][..., 0][side] + 0.015) > 1e-3).all()
    assert reports["short"]["metrics"]["projection"]["missed_texels"] >= side.sum()
    flat = lambda image: np.degrees(np.arccos(np.clip(decode_normals(image)[..., 2], -1, 1)))  # noqa: E731
    cells = barrel & covered
    interior = np.zeros_like(cells)
    interior[1:-1, 1:-1] = cells[1:-1, 1:-1] & cells[:-2, 1:-1] & cells[2:, 1:-1] & cells[1:-1, :-2] & cells[1:-1, 2:]
    assert flat(maps["base"]["normal"])[interior].max() > 5
    assert flat(maps["faceted"]["normal"])[interior].max() < 0.01
    for name in ("short", "faceted"):
        for key in ("normal", "displacement"):
            assert np.array_equal(maps[name][key][grip], maps["base"][key][grip]), (name, key)


def test_overrides_name_existing_groups(tmp_path):
    """An override of a group the parts do not have fails the job naming it; overrides without
    match: name are a config error."""
    with pytest.raises(ValidationError, match="set match: name"):
        BakeJob.model_validate({"name": "j", "type": "bake", "low": "a.obj", "high": "b.obj",
                                "groups": {"overrides": {"barrel": {"high_normals": "face"}}}})
    lines = ["output: out", "jobs:", "  - name: j", "    type: bake", f"    low: {MULTIPART / 'multipart_low.obj'}",
             f"    high: {MULTIPART / 'multipart_high.obj'}", "    size: 32",
             "    groups: {match: name, overrides: {scope: {ray: {front: 1%}}}}", "    maps: {normal: }"]
    (tmp_path / "bake.yaml").write_text("\n".join(lines) + "\n")
    result = baker("run", tmp_path / "bake.yaml", "--quiet")
    assert result.returncode == 1 and "groups.overrides.scope: no bake group of that name (groups: barrel, grip)" in result.stderr
