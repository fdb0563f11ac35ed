"""Mesh loading: clear errors for each defect, cleaning counts, scene flattening, and the glTF UV flip."""

import numpy as np
import pytest
import trimesh

from baker.conventions import decode_normals
from baker.errors import MeshError
from baker.io.images import read_image
from baker.io.mesh import load_mesh
from baker.tangents import compute_tangents
from fixtures import DATA, SAMPLES, angles_deg, arrays, grid, read_primitive, write_obj


def test_missing_unsupported_and_unreadable(tmp_path):
    with pytest.raises(MeshError, match="nope.obj: file not found"):
        load_mesh(tmp_path / "nope.obj")
    (tmp_path / "mesh.fbx").write_text("x")
    with pytest.raises(MeshError, match=r"unsupported mesh format '\.fbx'"):
        load_mesh(tmp_path / "mesh.fbx")
    (tmp_path / "garbage.glb").write_bytes(b"\x00\x01not a glb at all" * 10)
    with pytest.raises(MeshError, match="garbage.glb: cannot read mesh"):
        load_mesh(tmp_path / "garbage.glb")


def test_empty_mesh(tmp_path):
    (tmp_path / "empty.obj").write_text("# nothing here\nv 0 0 0\n")
    with pytest.raises(MeshError, match="empty.obj: mesh has no triangles"):
        load_mesh(tmp_path / "empty.obj")


def test_nan_vertices(tmp_path):
    positions, faces, _ = arrays(grid(2))
    positions[3, 1] = np.nan
    with pytest.raises(MeshError, match=r"nan.ply: 1 vertices have NaN/inf coordinates \(first: vertex 3\)"):
        load_mesh(trimesh.Trimesh(positions, faces, process=False).export(tmp_path / "nan.ply") and tmp_path / "nan.ply")


def test_out_of_range_indices(tmp_path):
    header = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
    faces = "element face 2\nproperty list uchar int vertex_indices\nend_header\n"
    (tmp_path / "bad.ply").write_text(header + faces + "0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n3 0 1 7\n")
    with pytest.raises(MeshError, match=r"bad.ply: 1 faces index vertices outside 0..2 \(first: face 1 = \[0, 1, 7\]\)"):
        load_mesh(tmp_path / "bad.ply")
    # trimesh's OFF reader checks indices itself; its message is passed on with the file name
    (tmp_path / "bad.off").write_text("OFF\n3 2 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n3 0 1 7\n")
    with pytest.raises(MeshError, match=r"bad.off: cannot read mesh .*outside the range"):
        load_mesh(tmp_path / "bad.off")


def test_degenerate_and_duplicate_faces_are_removed_and_counted(tmp_path):
    positions, faces, uv = arrays(grid(2))  # 8 faces
    extra = np.array([[0, 0, 1],        # repeated index
                      [0, 1, 2],        # collinear: zero area
                      faces[0][[1, 2, 0]],  # duplicate of face 0, rotated
                      faces[3][::-1]])  # duplicate of face 3, flipped
    mesh = load_mesh(write_obj(tmp_path / "defects.obj", positions, np.concatenate([faces, extra]), uv))
    assert mesh.counts["degenerate_faces"] == 2 and mesh.counts["duplicate_faces"] == 2
    assert len(mesh.faces) == len(faces)
    np.testing.assert_array_equal(np.sort(mesh.faces, axis=1), np.sort(faces, axis=1))


def test_loaded_obj_matches_the_file_corner_for_corner():
    """Positions and UVs per face corner equal the OBJ's v / vt records (UV seams stay split)."""
    path = SAMPLES / "spot" / "spot_triangulated.obj"
    mesh = load_mesh(path)
    v, vt, f = [], [], []
    for line in path.read_text().splitlines():
        parts = line.split()
        if parts and parts[0] == "v":
            v.append([float(x) for x in parts[1:4]])
        elif parts and parts[0] == "vt":
            vt.append([float(x) for x in parts[1:3]])
        elif parts and parts[0] == "f":
            f.append([[int(k) - 1 for k in corner.split("/")[:2]] for corner in parts[1:]])
    v, vt, f = np.array(v), np.array(vt), np.array(f)
    assert len(mesh.positions) == 3225 and len(mesh.faces) == 5856  # SOURCES.md: 3,225 loaded, split at seams
    np.testing.assert_array_equal(mesh.positions[mesh.faces], v[f[..., 0]])
    np.testing.assert_array_equal(mesh.uv[mesh.faces], vt[f[..., 1]])


def test_scene_is_flattened_with_node_transforms(tmp_path):
    box = trimesh.creation.box(extents=[4.0, 1.0, 1.0])
    box.vertex_normals  # noqa: B018 - computed now, so the GLB carries NORMAL
    scene = trimesh.Scene()
    shift = trimesh.transformations.translation_matrix([10.0, 0.0, 0.0])
    turn = trimesh.transformations.rotation_matrix(np.pi / 2, [0, 0, 1])
    scene.add_geometry(box, node_name="a", transform=shift)
    scene.add_geometry(box, node_name="b", transform=turn)
    scene.export(tmp_path / "scene.glb")
    mesh = load_mesh(tmp_path / "scene.glb")
    assert len(mesh.faces) == 24
    np.testing.assert_allclose(mesh.positions[:, 0].max(), 12.0, atol=1e-6)
    # each vertex maps back to a box vertex through its node's transform, and its normal rotates with it
    rotation = np.where((mesh.positions[:, 0] > 5)[:, None, None], np.eye(3), turn[:3, :3])
    local = np.einsum("vji,vj->vi", rotation, mesh.positions - np.where(mesh.positions[:, :1] > 5, [10.0, 0, 0], 0.0))
    source = np.abs(local[:, None, :] - box.vertices[None]).sum(axis=2).argmin(axis=1)
    np.testing.assert_allclose(local, box.vertices[source], atol=1e-6)
    expected = np.einsum("vij,vj->vi", rotation, box.vertex_normals[source])
    np.testing.assert_allclose(mesh.normals, expected, atol=1e-6)


def test_gltf_uv_flip_makes_normal_tangent_test_look_right():
    """NormalTangentTest.glb pairs each real hemisphere with a normal-mapped flat quad 0.32 to its right.

    With baker's UV convention (trimesh's top-left -> bottom-left flip on load, tangents from those UVs,
    texel row = (1 - v) H), the normal map decoded on a quad reproduces the real hemisphere's normals
    at the same relative position. Measured: mean 0.38 deg with the flip, 43 deg without it. The
    threshold (2 deg) leaves room for 8-bit quantisation and nearest-texel lookup.
    """
    path = DATA / "NormalTangentTest.glb"
    gltf, raw = read_primitive(path)
    mesh = load_mesh(path)
    np.testing.assert_allclose(mesh.uv[:, 1], 1.0 - raw["TEXCOORD_0"][:, 1], atol=1e-7)  # the flip itself

    texture = _embedded_image(gltf, gltf.materials[0].normalTexture.index)
    height, width = texture.shape[:2]
    positions, faces = mesh.positions, mesh.faces
    face_normals = np.cross(positions[faces[:, 1]] - positions[faces[:, 0]], positions[faces[:, 2]] - positions[faces[:, 0]])
    face_normals /= np.linalg.norm(face_normals, axis=1, keepdims=True)
    caps = np.flatnonzero((face_normals[:, 2] > 0.3) & (face_normals[:, 2] < 0.97))
    quads = np.flatnonzero((face_normals[:, 2] > 0.999) & (np.abs(positions[faces][:, :, 2]).max(axis=1) < 1e-4))

    # points on the real hemispheres, and their twins on the normal-mapped quads
    rng = np.random.default_rng(1)
    face, bary = rng.choice(caps, 2000), _random_barycentrics(rng, 2000)
    normal_geometry = _unit((mesh.normals[faces[face]] * bary[..., None]).sum(1))
    points = (positions[faces[face]] * bary[..., None]).sum(1)[:, :2] + [0.32, 0.0]
    twin_face, twin_bary, inside = _locate_2d(points, positions[faces[quads]][:, :, :2])
    assert inside.all()
    twin_face = quads[twin_face]

    def decoded_error(uv):
        frames, new_faces, vertex_map, _ = compute_tangents(positions, faces, mesh.normals, uv)
        corners = new_faces[twin_face]
        lerp = lambda values: (values[corners] * twin_bary[..., None]).sum(1)  # noqa: E731
        n = _unit(lerp(mesh.normals[vertex_map]))
        t = lerp(frames[:, :3])
        t = _unit(t - (t * n).sum(1, keepdims=True) * n)
        b = frames[corners[:, 0], 3:] * np.cross(n, t)
        st = lerp(uv[vertex_map])
        col = np.clip((st[:, 0] * width).astype(int), 0, width - 1)
        row = np.clip(((1.0 - st[:, 1]) * height).astype(int), 0, height - 1)
        n_ts = decode_normals(texture[row, col, :3])
        n_ws = n_ts[:, :1] * t + n_ts[:, 1:2] * b + n_ts[:, 2:] * n
        return np.degrees(np.arccos(np.clip((n_ws * normal_geometry).sum(1), -1, 1)))

    right = decoded_error(mesh.uv)
    wrong = decoded_error(np.column_stack([mesh.uv[:, 0], 1.0 - mesh.uv[:, 1]]))
    assert right.mean() < 2.0 and np.percentile(right, 95) < 3.0
    assert wrong.mean() > 20.0  # the test can tell the two apart


def _embedded_image(gltf, texture_index):
    import OpenImageIO as oiio

    view = gltf.bufferViews[gltf.images[gltf.textures[texture_index].source].bufferView]
    data = gltf.binary_blob()[view.byteOffset: view.byteOffset + view.byteLength]
    buffer = oiio.ImageBuf(oiio.IOMemReader(np.frombuffer(data, np.uint8))) if hasattr(oiio, "IOMemReader") else None
    if buffer is None or buffer.has_error:
        import tempfile
        from pathlib import Path

        with tempfile.TemporaryDirectory() as folder:
            png = Path(folder) / "texture.png"
            png.write_bytes(data)
            return read_image(png)
    return buffer.get_pixels(oiio.FLOAT)


def _random_barycentrics(rng, n):
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    return np.stack([1 - s, s * (1 - r2), s * r2], axis=1)


def _unit(v):
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _locate_2d(points, triangles):
    """Brute-force point-in-triangle: points (Q, 2), triangles (F, 3, 2) -> (face (Q,), bary (Q, 3), inside (Q,))."""
    a, b, c = triangles[:, 0], triangles[:, 1], triangles[:, 2]
    e1, e2 = b - a, c - a
    det = e1[:, 0] * e2[:, 1] - e2[:, 0] * e1[:, 1]
    w = points[:, None, :] - a[None]
    l1 = (w[..., 0] * e2[None, :, 1] - e2[None, :, 0] * w[..., 1]) / det
    l2 = (e1[None, :, 0] * w[..., 1] - w[..., 0] * e1[None, :, 1]) / det
    hit = (l1 >= -1e-9) & (l2 >= -1e-9) & (l1 + l2 <= 1 + 1e-9)
    face = hit.argmax(axis=1)
    rows = np.arange(len(points))
    return face, np.stack([1 - l1[rows, face] - l2[rows, face], l1[rows, face], l2[rows, face]], 1), hit.any(axis=1)


def test_corner_normals_split_at_sharp_edges_only():
    from baker.mesh import corner_normals, smooth_normals

    box = trimesh.creation.box()
    # a box's 90 deg edges are sharp: every corner gets its face's normal exactly
    split = corner_normals(box.vertices, box.faces, 60)
    assert np.abs(split - box.face_normals[:, None, :]).max() < 1e-12
    # no split: the corners of the welded smooth normals, (+-1, +-1, +-1) / sqrt(3)
    for angle in (None, 180):
        smooth = corner_normals(box.vertices, box.faces, angle)
        assert np.array_equal(smooth, smooth_normals(box.vertices, box.faces)[box.faces])
        assert np.allclose(np.abs(smooth), 1 / np.sqrt(3))
    # a 16-sided prism: its sides (22.5 deg apart) stay smooth, each corner half a step from its
    # face's normal and horizontal; its caps (90 deg from the sides) stay flat
    prism = trimesh.creation.cylinder(radius=1.0, height=1.0, sections=16)
    normals = corner_normals(prism.vertices, prism.faces, 60)
    side = np.abs(prism.face_normals[:, 2]) < 0.5
    assert np.allclose(angles_deg(normals[side], prism.face_normals[side][:, None]), 22.5 / 2)
    assert np.abs(normals[side][..., 2]).max() < 1e-12
    assert np.abs(normals[~side] - prism.face_normals[~side][:, None]).max() < 1e-12
    # the threshold is on the angle between the two faces' normals: below it, smooth again
    assert np.allclose(corner_normals(prism.vertices, prism.faces, 95), smooth_normals(prism.vertices, prism.faces)[prism.faces])


def test_corner_normals_on_a_scan_change_only_its_sharp_corners():
    from baker.mesh import corner_normals, smooth_normals, weld

    bunny = weld(load_mesh(SAMPLES / "bunny" / "stanford-bunny_full.obj"))
    split = corner_normals(bunny.positions, bunny.faces, 60)
    smooth = smooth_normals(bunny.positions, bunny.faces)[bunny.faces]
    changed = angles_deg(split, smooth) > 1e-6
    # measured: 0.18% of the corners, those of the 0.1% of edges sharper than 60 deg
    assert 0 < changed.mean() < 0.005, changed.mean()
