"""The mesh as validated arrays: no I/O here (see baker.io.mesh for loading).

Shapes: V vertices, F triangles. Positions and normals are float64, faces int64, UVs float64 with
the bottom-left (OBJ/OpenGL) origin of baker.conventions.
"""

from dataclasses import dataclass, field, replace

import numpy as np

from baker.errors import MeshError

# degrees: edges whose two faces' normals differ by more than this split the smooth vertex normals
# (corner_normals), the default of maps.normal.sharp_angle and of the projection's high-poly shading
SHARP_ANGLE = 60.0


@dataclass(frozen=True)
class Mesh:
    """A triangle mesh.

    positions : (V, 3) float64
    faces     : (F, 3) int64, indices into positions
    normals   : (V, 3) float64 unit vertex normals, or None
    uv        : (V, 2) float64, bottom-left origin, or None
    tangents  : (V, 4) float64 (xyz unit, w = +-1 handedness), or None
    source    : where it came from (a file path), for error messages
    """

    positions: np.ndarray
    faces: np.ndarray
    normals: np.ndarray | None = None
    uv: np.ndarray | None = None
    tangents: np.ndarray | None = None
    source: str = "<mesh>"
    counts: dict = field(default_factory=dict)

    def with_(self, **changes):
        return replace(self, **changes)

    @property
    def diagonal(self) -> float:
        """Length of the axis-aligned bounding box diagonal (mesh units)."""
        return float(np.linalg.norm(self.positions.max(axis=0) - self.positions.min(axis=0)))


def validate_and_clean(mesh: Mesh) -> Mesh:
    """Check a freshly loaded mesh and remove degenerate and duplicate faces.

    Errors (MeshError naming ``mesh.source``): no faces, non-finite positions, out-of-range or
    negative indices, non-finite UVs or normals. Removed and counted in ``counts``:
    ``degenerate_faces`` (repeated index or area <= 1e-12 * diagonal^2) and ``duplicate_faces``
    (same three vertex positions as an earlier face, in any order); unreferenced vertices are dropped.
    ``counts['input_vertex']`` maps each remaining vertex to its index in the loaded file.
    """
    where = mesh.source
    positions, faces = mesh.positions, mesh.faces
    if faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0:
        raise MeshError(f"{where}: mesh has no triangles")
    if not np.all(np.isfinite(positions)):
        bad = np.flatnonzero(~np.all(np.isfinite(positions), axis=1))
        raise MeshError(f"{where}: {len(bad)} vertices have NaN/inf coordinates (first: vertex {bad[0]})")
    if faces.min() < 0 or faces.max() >= len(positions):
        bad = np.flatnonzero((faces < 0).any(axis=1) | (faces >= len(positions)).any(axis=1))
        raise MeshError(f"{where}: {len(bad)} faces index vertices outside 0..{len(positions) - 1} "
                        f"(first: face {bad[0]} = {faces[bad[0]].tolist()})")
    for name in ("uv", "normals"):
        values = getattr(mesh, name)
        if values is not None and not np.all(np.isfinite(values)):
            raise MeshError(f"{where}: {name} contain NaN/inf values")

    # degenerate faces: a repeated index, or (near-)zero area relative to the mesh size
    corners = positions[faces]
    area2 = np.linalg.norm(np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]), axis=1)
    diagonal = float(np.linalg.norm(np.ptp(positions[faces.ravel()], axis=0)))
    repeated = (faces[:, 0] == faces[:, 1]) | (faces[:, 1] == faces[:, 2]) | (faces[:, 0] == faces[:, 2])
    degenerate = repeated | (area2 <= 1e-12 * diagonal**2)

    # duplicate faces: the same three positions (welded), whatever the order or UV split
    _, welded = np.unique(positions, axis=0, return_inverse=True)
    key = np.sort(welded.reshape(-1)[faces], axis=1)
    _, first = np.unique(key, axis=0, return_index=True)
    duplicate = np.ones(len(faces), bool)
    duplicate[first] = False
    duplicate &= ~degenerate
    keep = ~(degenerate | duplicate)
    if not keep.any():
        raise MeshError(f"{where}: every face is degenerate (zero area or repeated vertex)")

    # drop vertices no face uses, remembering where each came from
    faces = faces[keep]
    used = np.unique(faces)
    remap = np.full(len(positions), -1, np.int64)
    remap[used] = np.arange(len(used))
    counts = dict(mesh.counts, degenerate_faces=int(degenerate.sum()), duplicate_faces=int(duplicate.sum()),
                  unreferenced_vertices=int(len(positions) - len(used)))
    counts["input_vertex"] = used
    return mesh.with_(
        positions=positions[used], faces=remap[faces],
        normals=None if mesh.normals is None else mesh.normals[used],
        uv=None if mesh.uv is None else mesh.uv[used],
        counts=counts,
    )


def weld_index(positions):
    """Index of each vertex's position among the distinct positions: (V,) int64.

    Vertices split at UV or normal seams share a welded index, so smoothing across seams is possible.
    """
    _, inverse = np.unique(positions, axis=0, return_inverse=True)
    return inverse.reshape(-1)


def corner_angles(positions, faces):
    """Interior angle of every triangle corner: (F, 3) float64 radians."""
    corners = positions[faces]
    angles = np.empty(faces.shape)
    for k in range(3):
        a = corners[:, (k + 1) % 3] - corners[:, k]
        b = corners[:, (k + 2) % 3] - corners[:, k]
        cos = np.einsum("ij,ij->i", a, b) / np.maximum(np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1), 1e-300)
        angles[:, k] = np.arccos(np.clip(cos, -1.0, 1.0))
    return angles


def face_normals(positions, faces):
    """Unit geometric normals (F, 3) of counter-clockwise faces (zero for degenerate faces)."""
    corners = positions[faces]
    n = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)


def smooth_normals(positions, faces):
    """Angle-weighted vertex normals, welded by position so UV seams do not split the shading.

    positions : (V, 3); faces : (F, 3). Returns (V, 3) unit normals (a vertex with no usable face
    gets +Z). Angle weighting is independent of how the surface is triangulated.
    """
    normals_of_faces = face_normals(positions, faces)
    weights = corner_angles(positions, faces)
    welded = weld_index(positions)
    accumulated = np.zeros((welded.max() + 1, 3))
    for k in range(3):
        np.add.at(accumulated, welded[faces[:, k]], normals_of_faces * weights[:, k:k + 1])
    normals = accumulated[welded]
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    return np.where(length > 1e-12, normals / np.maximum(length, 1e-300), np.array([0.0, 0.0, 1.0]))


def corner_normals(positions, faces, sharp_angle=None):
    """Angle-weighted smooth normals per face corner, split at sharp edges: (F, 3, 3) unit.

    Corners of one (welded) vertex share a normal when they are linked through the fan of faces
    around it by edges whose two faces' normals differ by less than ``sharp_angle`` degrees
    (edges of exactly two faces; a boundary or non-manifold edge links nothing); each such group
    gets the angle-weighted mean of its faces' normals. This is the auto-smooth of Blender and
    trimesh's smooth_shade (20 deg), per vertex fan. ``sharp_angle`` None (or >= 180): no split,
    the corners of ``smooth_normals``. A group whose mean vanishes gets its face normal.
    """
    positions = np.asarray(positions, np.float64)
    faces = np.asarray(faces, np.int64)
    if sharp_angle is None or sharp_angle >= 180:
        return smooth_normals(positions, faces)[faces]
    normals_of_faces = face_normals(positions, faces)
    vertex = weld_index(positions)[faces]  # (F, 3) welded vertex of every corner
    n_faces = len(faces)
    # edge 3f + k runs from corner k to corner k + 1 of face f; find the edges shared by 2 faces
    start, end = vertex.reshape(-1), vertex[:, [1, 2, 0]].reshape(-1)
    key = np.minimum(start, end) * (int(vertex.max()) + 1) + np.maximum(start, end)
    order = np.argsort(key, kind="stable")
    run = np.flatnonzero(np.r_[True, key[order][1:] != key[order][:-1], True])
    pair = run[:-1][np.diff(run) == 2]
    edge_a, edge_b = order[pair], order[pair + 1]
    face_a, face_b = edge_a // 3, edge_b // 3
    cos = np.einsum("ij,ij->i", normals_of_faces[face_a], normals_of_faces[face_b])
    smooth = cos >= np.cos(np.radians(sharp_angle))
    edge_a, edge_b = edge_a[smooth], edge_b[smooth]
    # link the corners at each end of a smooth edge: start of a with the corner of b at the
    # same vertex (b's start if the faces run the edge the same way, else b's end), end likewise
    next_corner = lambda edge: edge - edge % 3 + (edge % 3 + 1) % 3  # noqa: E731
    same = start[edge_a] == start[edge_b]
    links_from = np.concatenate([edge_a, next_corner(edge_a)])
    links_to = np.concatenate([np.where(same, edge_b, next_corner(edge_b)), np.where(same, next_corner(edge_b), edge_b)])
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    graph = coo_matrix((np.ones(len(links_from), np.int8), (links_from, links_to)), shape=(3 * n_faces,) * 2)
    groups, group = connected_components(graph, directed=False)
    weighted = (normals_of_faces[:, None, :] * corner_angles(positions, faces)[:, :, None]).reshape(-1, 3)
    sums = np.stack([np.bincount(group, weights=weighted[:, c], minlength=groups) for c in range(3)], axis=1)
    normals = sums[group]
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    fallback = np.repeat(normals_of_faces, 3, axis=0)
    normals = np.where(length > 1e-12, normals / np.maximum(length, 1e-300), fallback)
    return normals.reshape(n_faces, 3, 3)


def weld(mesh: Mesh) -> Mesh:
    """Merge vertices with identical positions (UV and normal seams disappear); drops UVs and normals.

    For the high-poly, which is only ray-cast: its shading normals are computed over the welded
    surface, so a file that splits every vertex per face (OBJ with per-face ``vn``) still shades smooth.
    """
    unique, inverse = np.unique(mesh.positions, axis=0, return_inverse=True)
    return mesh.with_(positions=unique, faces=inverse.reshape(-1)[mesh.faces], normals=None, uv=None, tangents=None)
