"""Per-vertex tangent frames (T, B, N, handedness w) from UV deltas, as glTF's TANGENT expects.

Derivation (the seed's TNB frame): for a triangle with edges e1 = p1 - p0, e2 = p2 - p0 and UV
deltas (du1, dv1), (du2, dv2),

    [e1]   [du1 dv1] [T]          [T]      1       [ dv2 -dv1] [e1]
    [e2] = [du2 dv2] [B]    =>    [B] = -------- * [-du2  du1] [e2],   det = du1 dv2 - du2 dv1.
                                        det

T points along +u and B along +v. The triangle's handedness is sign(det): +1 when (u, v) winds the
same way as the triangle around its normal. Each corner contributes T projected onto the plane of
the vertex normal N, normalised and weighted by the corner's angle (MikkTSpace's weighting; area
weighting is kept for the measurement in tests/test_tangents.py). Per vertex the sum is
Gram-Schmidt orthogonalised against N: T = normalize(t - (t.N) N), and B = w (N x T).

A vertex whose faces disagree in handedness (mirrored UVs) is split into one vertex per sign.
Triangles with (near-)zero UV area contribute nothing; a vertex left with no contribution gets a
deterministic frame perpendicular to N (counted as ``fallback_frames``).
"""

import numpy as np

from baker.mesh import corner_angles

# a UV triangle is degenerate when |sin| of its UV corner angle is below this, or an edge is
# shorter than UV_EDGE_EPS times the UV layout's extent (both scale-free)
UV_SIN_EPS = 1e-6
UV_EDGE_EPS = 1e-9


def compute_tangents(positions, faces, normals, uv, *, weighting="angle"):
    """Tangent frames with handedness splits.

    positions : (V, 3) float64; faces : (F, 3) int64; normals : (V, 3) unit; uv : (V, 2) bottom-left.
    weighting : "angle" (MikkTSpace) or "area" (unnormalised per-face tangents summed).
    Returns (tangents (V', 4) float64, faces (F, 3) into the new vertices, vertex_map (V',) into the
    input vertices, counts {split_vertices, fallback_frames, degenerate_uv_faces}). V' >= V: a vertex
    is duplicated once per handedness its faces disagree on.
    """
    positions, normals, uv = (np.asarray(a, np.float64) for a in (positions, normals, uv))
    faces = np.asarray(faces, np.int64)

    # per-face T, B from the 2x2 system
    e1 = positions[faces[:, 1]] - positions[faces[:, 0]]
    e2 = positions[faces[:, 2]] - positions[faces[:, 0]]
    d1 = uv[faces[:, 1]] - uv[faces[:, 0]]
    d2 = uv[faces[:, 2]] - uv[faces[:, 0]]
    det = d1[:, 0] * d2[:, 1] - d2[:, 0] * d1[:, 1]
    tangent_face = d2[:, 1:2] * e1 - d1[:, 1:2] * e2  # = det * T

    # degenerate UV triangles contribute nothing (scale-free thresholds)
    extent = max(float(np.ptp(uv, axis=0).max()), 1e-300)
    l1, l2 = np.linalg.norm(d1, axis=1), np.linalg.norm(d2, axis=1)
    l3 = np.linalg.norm(d2 - d1, axis=1)
    degenerate = (np.abs(det) <= UV_SIN_EPS * l1 * l2) | (np.minimum(np.minimum(l1, l2), l3) <= UV_EDGE_EPS * extent)
    sign_face = np.where(degenerate, 0.0, np.sign(det))
    tangent_face = tangent_face * sign_face[:, None]  # = |det| * T, pointing along +u

    # handedness per corner; a degenerate face's corners follow the vertex's majority (else +1)
    vote = np.bincount(faces.reshape(-1), weights=np.repeat(sign_face, 3), minlength=len(positions))
    majority = np.where(vote < 0, -1.0, 1.0)
    sign_corner = np.where(degenerate[:, None], majority[faces], sign_face[:, None])  # (F, 3)

    # split: one output vertex per (input vertex, handedness)
    keys = faces.reshape(-1) * 2 + (sign_corner.reshape(-1) < 0)
    unique_keys, new_corner = np.unique(keys, return_inverse=True)
    vertex_map = unique_keys // 2
    handedness = np.where(unique_keys % 2 == 1, -1.0, 1.0)
    new_faces = new_corner.reshape(-1, 3)

    # corner contributions: T projected onto the vertex normal's plane
    corner_normals = normals[faces]  # (F, 3, 3)
    t = np.broadcast_to(tangent_face[:, None, :], corner_normals.shape)
    t = t - np.einsum("fkc,fkc->fk", t, corner_normals)[..., None] * corner_normals
    if weighting == "angle":
        length = np.linalg.norm(t, axis=2, keepdims=True)
        t = np.where(length > 0, t / np.maximum(length, 1e-300), 0.0) * corner_angles(positions, faces)[..., None]
    elif weighting == "area":
        # tangent_face is |det| T; dividing by |det| gives T, times the face area 0.5|e1 x e2|
        area = 0.5 * np.linalg.norm(np.cross(e1, e2), axis=1)
        t = t * np.where(degenerate, 0.0, area / np.maximum(np.abs(det), 1e-300))[:, None, None]
    else:
        raise ValueError(f"weighting must be 'angle' or 'area', not {weighting!r}")
    t = t * (~degenerate)[:, None, None]

    # accumulate and Gram-Schmidt against N
    accumulated = np.zeros((len(vertex_map), 3))
    np.add.at(accumulated, new_faces.reshape(-1), t.reshape(-1, 3))
    n = normals[vertex_map]
    accumulated -= np.einsum("vc,vc->v", accumulated, n)[:, None] * n
    length = np.linalg.norm(accumulated, axis=1)
    fallback = length <= 1e-12 * max(float(length.max(initial=0.0)), 1e-300)
    tangents_xyz = np.where(fallback[:, None], perpendicular(n), accumulated / np.maximum(length, 1e-300)[:, None])

    counts = {"split_vertices": int(len(vertex_map) - len(np.unique(faces))), "fallback_frames": int(fallback.sum()),
              "degenerate_uv_faces": int(degenerate.sum())}
    return np.concatenate([tangents_xyz, handedness[:, None]], axis=1), new_faces, vertex_map, counts


def perpendicular(normals):
    """A deterministic unit vector perpendicular to each normal: (V, 3) -> (V, 3).

    Gram-Schmidt of the world axis least aligned with the normal.
    """
    normals = np.asarray(normals, np.float64)
    axis = np.eye(3)[np.argmin(np.abs(normals), axis=1)]
    t = axis - np.einsum("vc,vc->v", axis, normals)[:, None] * normals
    return t / np.linalg.norm(t, axis=1, keepdims=True)


def bitangents(normals, tangents):
    """B = w (N x T): normals (V, 3), tangents (V, 4) -> (V, 3)."""
    return tangents[:, 3:4] * np.cross(normals, tangents[:, :3])
