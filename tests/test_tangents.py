"""Tangent frames: closed forms on planar grids, orthonormality, handedness splits, MikkTSpace agreement."""

import numpy as np

from baker.io.mesh import load_mesh
from baker.mesh import smooth_normals
from baker.tangents import bitangents, compute_tangents
from fixtures import DATA, SAMPLES, arrays, grid, read_primitive


def test_planar_grid_closed_form():
    """uv = (x, y) on the XY plane: T = +X, B = +Y, w = +1 everywhere; uv = (-x, y) mirrors: T = -X, w = -1."""
    positions, faces, uv = arrays(grid(4))
    normals = np.tile([0.0, 0.0, 1.0], (len(positions), 1))
    frames, new_faces, vertex_map, counts = compute_tangents(positions, faces, normals, uv)
    np.testing.assert_allclose(frames, np.tile([1.0, 0, 0, 1], (len(positions), 1)), atol=1e-12)
    np.testing.assert_allclose(bitangents(normals[vertex_map], frames), np.tile([0, 1.0, 0], (len(positions), 1)), atol=1e-12)
    assert counts == {"split_vertices": 0, "fallback_frames": 0, "degenerate_uv_faces": 0}

    mirrored = uv * [-1.0, 1.0]
    frames, *_ = compute_tangents(positions, faces, normals, mirrored)
    np.testing.assert_allclose(frames, np.tile([-1.0, 0, 0, -1], (len(positions), 1)), atol=1e-12)
    # B = w (N x T) still points along +v (= +Y)
    np.testing.assert_allclose(bitangents(normals, frames), np.tile([0, 1.0, 0], (len(positions), 1)), atol=1e-12)


def test_mirrored_half_splits_the_seam_vertices():
    """Left half uv = (x, y), right half mirrored about x = 0.5: vertices on x = 0.5 split into w = +1 and -1."""
    n = 4
    positions, faces, uv = arrays(grid(n))
    uv = np.column_stack([0.5 - np.abs(positions[:, 0] - 0.5), positions[:, 1]])
    normals = np.tile([0.0, 0.0, 1.0], (len(positions), 1))
    frames, new_faces, vertex_map, counts = compute_tangents(positions, faces, normals, uv)
    on_mirror = np.isclose(positions[:, 0], 0.5)
    assert counts["split_vertices"] == on_mirror.sum() == n + 1
    # every face sees a consistent handedness, equal to the side of the mirror it lies on
    right = positions[faces].mean(axis=1)[:, 0] > 0.5
    np.testing.assert_array_equal(frames[new_faces][:, :, 3], np.where(right, -1.0, 1.0)[:, None].repeat(3, 1))
    # T points along +u on both sides: +X on the left, -X on the right
    np.testing.assert_allclose(frames[new_faces][:, :, 0], np.where(right, -1.0, 1.0)[:, None].repeat(3, 1), atol=1e-12)
    np.testing.assert_array_equal(positions[vertex_map][new_faces], positions[faces])


def test_frames_are_orthonormal_on_a_real_mesh():
    mesh = load_mesh(SAMPLES / "spot" / "spot_triangulated.obj")
    normals = smooth_normals(mesh.positions, mesh.faces)
    frames, new_faces, vertex_map, counts = compute_tangents(mesh.positions, mesh.faces, normals, mesh.uv)
    n = normals[vertex_map]
    np.testing.assert_allclose(np.linalg.norm(frames[:, :3], axis=1), 1.0, atol=1e-6)
    assert np.abs(np.einsum("ij,ij->i", frames[:, :3], n)).max() < 1e-6
    assert set(np.unique(frames[:, 3])) <= {-1.0, 1.0}
    assert counts["fallback_frames"] == 0


def test_degenerate_uv_faces_contribute_nothing_and_fall_back():
    positions, faces, uv = arrays(grid(2))
    normals = np.tile([0.0, 0.0, 1.0], (len(positions), 1))
    # a lone extra triangle whose three UVs coincide: zero UV area
    positions = np.concatenate([positions, [[2.0, 0, 0], [3.0, 0, 0], [2.0, 1, 0]]])
    normals = np.concatenate([normals, np.tile([0.0, 0.0, 1.0], (3, 1))])
    uv = np.concatenate([uv, [[0.3, 0.3]] * 3])
    faces = np.concatenate([faces, [[9, 10, 11]]])
    frames, new_faces, vertex_map, counts = compute_tangents(positions, faces, normals, uv)
    assert counts["degenerate_uv_faces"] == 1 and counts["fallback_frames"] == 3
    # the grid is untouched, and the fallback is a deterministic unit tangent perpendicular to N
    np.testing.assert_allclose(frames[:9], np.tile([1.0, 0, 0, 1], (9, 1)), atol=1e-12)
    np.testing.assert_allclose(frames[9:, :3], np.tile([1.0, 0, 0], (3, 1)), atol=1e-12)


def test_agreement_with_mikktspace_on_normal_tangent_mirror_test():
    """The file's TANGENTs are MikkTSpace (Khronos Blender exporter); 80 vertices are mirrored (w = -1).

    Measured with angle weighting: mean 0.020 deg, p95 0.15 deg, max 0.20 deg, handedness 100%.
    Area weighting, the seed's plain sum, measured mean 1.41 deg, p95 12.2 deg: that is why angle is used.
    """
    _, raw = read_primitive(DATA / "NormalTangentMirrorTest.glb")
    mesh = load_mesh(DATA / "NormalTangentMirrorTest.glb")  # bottom-left UVs, as baker computes with
    reference = raw["TANGENT"]
    assert (reference[:, 3] < 0).sum() == 80

    def errors(weighting):
        frames, _, vertex_map, counts = compute_tangents(mesh.positions, mesh.faces, mesh.normals, mesh.uv, weighting=weighting)
        expected = reference[vertex_map]
        angle = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", frames[:, :3], expected[:, :3]), -1, 1)))
        return angle, (frames[:, 3] == expected[:, 3]).mean(), counts

    angle, handedness, counts = errors("angle")
    assert angle.mean() <= 0.1 and np.percentile(angle, 95) <= 0.5  # issue target: mean <= 1 deg
    assert handedness == 1.0 and counts["split_vertices"] == 0  # the file already splits its mirrored vertices
    area_angle, area_handedness, _ = errors("area")
    assert area_angle.mean() > 5 * angle.mean() and area_handedness == 1.0
