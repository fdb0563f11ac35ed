"""The mesh as validated arrays: no I/O here (see baker.io.mesh for loading).

Shapes: V vertices, F triangles. Positions and normals are float64, faces int64, UVs float64 with
the bottom-left (OBJ/OpenGL) origin of baker.conventions.
"""

from dataclasses import dataclass, field, replace

import numpy as np

from baker.errors import MeshError

# degrees: the default split angle of auto-sharp low-poly normals (low_normals: auto_sharp): edges
# whose two faces' normals differ by more than this become hard (corner_normals)
SHARP_ANGLE = 60.0
# degrees: a vertex's normals on the two faces of an edge that differ by more than this make it a hard
# edge of the mesh (hard_edges); below it a split is quantisation, not a crease anyone can see
HARD_EDGE_ANGLE = 1.0


@dataclass(frozen=True)
class Mesh:
    """A triangle mesh.

    positions : (V, 3) float64
    faces     : (F, 3) int64, indices into positions
    normals   : (V, 3) float64 unit vertex normals, or None
    uv        : (V, 2) float64, bottom-left origin, or None
    tangents  : (V, 4) float64 (xyz unit, w = +-1 handedness), or None
    source    : where it came from (a file path), for error messages
    part      : (F,) int64 each face's part (a scene node or OBJ object/group), an index into
                part_names; None when loaded without parts (baker.io.mesh.load_mesh(parts=False))
    part_names: the parts' names, in file order
    material  : (F,) int64 each face's material (OBJ ``usemtl``, a glTF primitive's material), an
                index into material_names (a face without one: the name 'default'); None: not loaded
    material_names: the materials' names, in the order they first occur
    textures  : per material (material_names' order) its glTF textures {key: (pixels (H, W, C)
                float32 in [0, 1] as stored, row 0 = the image's top, or None without that
                texture; factor (C,) float64)}, keys baker.io.mesh.GLTF_TEXTURES (all None for
                another format); () when not loaded (baker.io.mesh.load_mesh(textures=False))
    colors    : (V, 4) float32 RGBA vertex colours as the file stores them (OBJ ``v x y z r g b``,
                glTF COLOR_0; 8-bit ones / 255, alpha 1 when the file has none), or None
    attribute_faces : (F, 3) int64 the rows of ``uv`` and ``colors`` each face's corners take when
                they are not its positions' rows (a welded mesh keeps its loaded UVs and colours so),
                or None: ``faces``; ``corner_values`` reads either
    welded    : (V,) int64 weld_index(positions) (ids in the order they first occur), or None (not
                computed yet); validate_and_clean sets it, ``with_`` drops it when the positions or
                faces change
    """

    positions: np.ndarray
    faces: np.ndarray
    normals: np.ndarray | None = None
    uv: np.ndarray | None = None
    tangents: np.ndarray | None = None
    source: str = "<mesh>"
    counts: dict = field(default_factory=dict)
    welded: np.ndarray | None = None
    part: np.ndarray | None = None
    part_names: tuple = ()
    material: np.ndarray | None = None
    material_names: tuple = ()
    textures: tuple = ()
    colors: np.ndarray | None = None
    attribute_faces: np.ndarray | None = None

    def with_(self, **changes):
        if ("positions" in changes or "faces" in changes) and "welded" not in changes:
            changes["welded"] = None
        return replace(self, **changes)

    def weld_index(self):
        """weld_index(positions), computed once."""
        return self.welded if self.welded is not None else weld_index(self.positions)

    def corner_values(self, name):
        """(F, 3, C) the ``uv`` or ``colors`` at each face's corners, or None without them."""
        values = getattr(self, name)
        if values is None:
            return None
        return values[self.faces if self.attribute_faces is None else self.attribute_faces]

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
    positions64, faces64 = np.ascontiguousarray(positions, np.float64), np.ascontiguousarray(faces, np.int64)
    area2, repeated, lo, hi = _kernels().face_areas(positions64, faces64)
    diagonal = float(np.linalg.norm(hi - lo))
    degenerate = repeated | (area2 <= 1e-12 * diagonal**2)

    # duplicate faces: the same three positions (welded), whatever the order or UV split
    welded = weld_index(positions64)
    first = unique_rows(_kernels().sorted_corners(welded, faces64))[1]
    duplicate = np.ones(len(faces), bool)
    duplicate[first] = False
    duplicate &= ~degenerate
    keep = ~(degenerate | duplicate)
    if not keep.any():
        raise MeshError(f"{where}: every face is degenerate (zero area or repeated vertex)")

    # drop vertices no face uses, remembering where each came from
    faces = faces[keep] if not keep.all() else faces
    used = np.zeros(len(positions), bool)
    used[faces] = True
    everything = bool(used.all())  # the usual case: nothing to drop, no copies
    used = np.flatnonzero(used)
    counts = dict(mesh.counts, degenerate_faces=int(degenerate.sum()), duplicate_faces=int(duplicate.sum()),
                  unreferenced_vertices=int(len(positions) - len(used)))
    counts["input_vertex"] = used
    part, material = (a if a is None or keep.all() else a[keep] for a in (mesh.part, mesh.material))
    if everything:
        return mesh.with_(faces=faces, counts=counts, welded=welded, part=part, material=material)
    remap = np.full(len(positions), -1, np.int64)
    remap[used] = np.arange(len(used))
    return mesh.with_(
        positions=positions[used], faces=remap[faces],
        normals=None if mesh.normals is None else mesh.normals[used],
        uv=None if mesh.uv is None else mesh.uv[used],
        colors=None if mesh.colors is None else mesh.colors[used],
        counts=counts, welded=_kernels().renumber(welded[used]), part=part, material=material,
    )


def weld_index(positions):
    """Index of each vertex's position among the distinct positions, in the order they first
    occur: (V,) int64 (an already welded mesh gets 0, 1, 2, ...).

    Vertices split at UV or normal seams share a welded index, so smoothing across seams is possible.
    """
    return unique_rows(_position_keys(positions))[0]


def unique_rows(keys):
    """Distinct rows of an integer array, by hashing (O(n), unlike np.unique's sort of rows):
    (ids (N,) int64: each row's distinct row, numbered in the order they first occur; first (U,)
    int64: the index of each distinct row's first occurrence). keys : (N, K) integers."""
    keys = np.ascontiguousarray(keys).reshape(len(keys), -1)
    return _kernels().unique_rows(keys.view(np.uint64) if keys.dtype.itemsize == 8 else keys.astype(np.int64).view(np.uint64))


def connected_components(count, a, b):
    """Connected components of the undirected graph on ``count`` nodes with edges a[e] - b[e] ((E,)
    ints each): (number of components, (count,) int64 labels numbered in the order of each
    component's smallest node, as scipy.sparse.csgraph.connected_components numbers them)."""
    return _kernels().component_labels(int(count), np.ascontiguousarray(a, np.int64), np.ascontiguousarray(b, np.int64))


def _kernels():
    """baker.mesh_kernels, imported on first use (numba: off the config-loading path)."""
    from baker import mesh_kernels

    return mesh_kernels


def _position_keys(positions):
    """Float64 positions as integer keys equal exactly when the positions are (-0.0 counts as 0.0)."""
    return (np.asarray(positions, np.float64).reshape(len(positions), -1) + 0.0).view(np.uint64)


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


def smooth_normals(positions, faces, welded=None):
    """Angle-weighted vertex normals, welded by position so UV seams do not split the shading.

    positions : (V, 3); faces : (F, 3). Returns (V, 3) unit normals (a vertex with no usable face
    gets +Z). Angle weighting is independent of how the surface is triangulated.
    welded : weld_index(positions) when known (Mesh.weld_index()).
    """
    positions = np.ascontiguousarray(positions, np.float64)
    welded = weld_index(positions) if welded is None else welded
    normals = _kernels().angle_weighted_sums(positions, np.ascontiguousarray(faces, np.int64), welded, welded.max() + 1)[welded]
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    return np.where(length > 1e-12, normals / np.maximum(length, 1e-300), np.array([0.0, 0.0, 1.0]))


def interior_edges(faces):
    """The edges shared by exactly two faces, as matched corners: (corners_a, corners_b), each (E, 2)
    int64 corner ids 3 f + k (corner k of face f, into ``faces.reshape(-1)``), where corners_a[i, j]
    and corners_b[i, j] are the two faces' corners at the same end of edge i.

    faces : (F, 3) vertex ids, welded (baker.mesh.weld_index) when split vertices should count as
    one: an edge of one face only (a boundary) or of three or more (non-manifold) is left out.
    """
    faces = np.asarray(faces, np.int64)
    # half-edge 3 f + k runs from corner k to corner k + 1 of face f
    start, end = faces.reshape(-1), faces[:, [1, 2, 0]].reshape(-1)
    key = np.minimum(start, end) * (int(faces.max(initial=0)) + 1) + np.maximum(start, end)
    order = np.argsort(key, kind="stable")
    run = np.flatnonzero(np.r_[True, key[order][1:] != key[order][:-1], True])
    pair = run[:-1][np.diff(run) == 2]
    edge_a, edge_b = order[pair], order[pair + 1]
    after = lambda edge: edge - edge % 3 + (edge % 3 + 1) % 3  # noqa: E731 - the half-edge's end corner
    same = (start[edge_a] == start[edge_b])[:, None]  # both faces run the edge the same way (misoriented)
    corners_a = np.stack([edge_a, after(edge_a)], axis=1)
    corners_b = np.where(same, np.stack([edge_b, after(edge_b)], axis=1), np.stack([after(edge_b), edge_b], axis=1))
    return corners_a, corners_b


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
    corners_a, corners_b = interior_edges(weld_index(positions)[faces])
    cos = np.einsum("ij,ij->i", normals_of_faces[corners_a[:, 0] // 3], normals_of_faces[corners_b[:, 0] // 3])
    smooth = cos >= np.cos(np.radians(sharp_angle))
    return _group_means(positions, faces, corners_a[smooth].reshape(-1), corners_b[smooth].reshape(-1))


def group_normals(positions, faces, groups):
    """Corner normals (F, 3, 3) by smoothing group, as OBJ's ``s`` records mean them: smooth
    (angle-weighted) across the edges between faces of the same group, hard between groups;
    faces of group 0 (``s off``) faceted. groups : (F,) int."""
    positions = np.asarray(positions, np.float64)
    faces = np.asarray(faces, np.int64)
    groups = np.asarray(groups)
    corners_a, corners_b = interior_edges(weld_index(positions)[faces])
    group_a, group_b = groups[corners_a[:, 0] // 3], groups[corners_b[:, 0] // 3]
    smooth = (group_a == group_b) & (group_a != 0)
    return _group_means(positions, faces, corners_a[smooth].reshape(-1), corners_b[smooth].reshape(-1))


def _group_means(positions, faces, links_from, links_to):
    """Corners linked (corner ids 3 f + k, pairs links_from[i] - links_to[i]) share the angle-weighted
    mean of their faces' normals: (F, 3, 3) unit (the face normal where a mean vanishes)."""
    normals_of_faces = face_normals(positions, faces)
    groups, group = connected_components(3 * len(faces), links_from, links_to)
    weighted = (normals_of_faces[:, None, :] * corner_angles(positions, faces)[:, :, None]).reshape(-1, 3)
    sums = np.stack([np.bincount(group, weights=weighted[:, c], minlength=groups) for c in range(3)], axis=1)
    normals = sums[group]
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    fallback = np.repeat(normals_of_faces, 3, axis=0)
    normals = np.where(length > 1e-12, normals / np.maximum(length, 1e-300), fallback)
    return normals.reshape(len(faces), 3, 3)


def split_by_corners(faces, corners):
    """Per-vertex values from per-corner ones, splitting a vertex once per distinct value its corners
    carry (hard edges become split vertices, as a glTF or OBJ file stores them).

    faces : (F, 3); corners : (F, 3, C). Returns (vertex_map (V',) into the input vertices,
    faces (F, 3) into the new vertices, values (V', C)).
    """
    flat = np.asarray(corners, np.float64).reshape(len(faces) * 3, -1)
    keys = np.column_stack([np.asarray(faces, np.float64).reshape(-1), flat])
    unique, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    return unique[:, 0].astype(np.int64), inverse.reshape(-1, 3).astype(np.int64), flat[first]


def hard_edges(positions, faces, normals, *, angle=None):
    """The edges where the mesh's own normals jump: (corners_a, corners_b) of baker.mesh.interior_edges
    (over welded positions) whose two faces' normals at an end differ by more than ``angle`` degrees
    (default HARD_EDGE_ANGLE). normals : (V, 3) per vertex (split vertices carry a hard edge)."""
    corners_a, corners_b, hard = _hard(positions, faces, normals, HARD_EDGE_ANGLE if angle is None else angle)
    return corners_a[hard], corners_b[hard]


def _hard(positions, faces, normals, angle):
    """interior_edges over welded positions, and which are hard at ``angle`` degrees."""
    corners_a, corners_b = interior_edges(weld_index(positions)[faces])
    flat = np.asarray(normals, np.float64)[np.asarray(faces).reshape(-1)]
    cos = np.einsum("ejc,ejc->ej", flat[corners_a], flat[corners_b])
    return corners_a, corners_b, (cos < np.cos(np.radians(angle))).any(axis=1)


def smooth_patches(positions, faces, normals):
    """The faces grouped into patches that no hard edge crosses (connected through edges that are
    not hard, see hard_edges): (F,) int64 patch labels. A hard edge that does not close a loop
    leaves its patch in one piece."""
    corners_a, corners_b, hard = _hard(positions, faces, normals, HARD_EDGE_ANGLE)
    return connected_components(len(faces), corners_a[~hard, 0] // 3, corners_b[~hard, 0] // 3)[1]


def faceted_fraction(positions, faces, corners):
    """Share of face corners whose normal (corners (F, 3, 3)) lies within HARD_EDGE_ANGLE of its
    face's normal: 1 for a file whose normals are its face normals."""
    cos = np.einsum("fkc,fc->fk", corners, face_normals(positions, faces))
    return float((cos >= np.cos(np.radians(HARD_EDGE_ANGLE))).mean())


@dataclass(frozen=True)
class Shading:
    """How a high-poly is shaded: unit ``normals`` (N, 3) float32 and ``faces`` (F, 3) indices into
    them, one row per face in the mesh's face order (both None: face normals, faceted); ``label``
    says which, for the report. Per-vertex normals stay per vertex (no (F, 3, 3) copy)."""

    normals: np.ndarray | None
    faces: np.ndarray | None
    label: str

    @property
    def corners(self):
        """(F, 3, 3) float32 normals at the face corners, or None (faceted)."""
        return None if self.normals is None else self.normals[self.faces]


SHADINGS = ("file", "smooth", "face")


def shading(mesh: Mesh, normals=None, sharp_angle=None) -> Shading:
    """The shading normals of a high-poly as loaded (baker.io.mesh.load_mesh, before welding).

    normals : 'file' (the file's own: OBJ vn or smoothing groups, glTF NORMAL), 'smooth'
    (angle-weighted over the welded surface, split only at edges sharper than ``sharp_angle``
    degrees) or 'face'; None: 'smooth' when a sharp_angle is given, else 'file' when the mesh has
    normals, else 'smooth'. This is how Blender, xNormal and Substance shade a high-poly: with the
    author's normals, smooth when the file has none.
    """
    if normals is None:
        normals = "smooth" if sharp_angle is not None else "file" if mesh.normals is not None else "smooth"
    if normals not in SHADINGS:
        raise ValueError(f"high-poly normals must be one of {', '.join(SHADINGS)} (got {normals!r})")
    if normals == "face":
        return Shading(None, None, "face")
    if normals == "file":
        if mesh.normals is None:
            raise MeshError(f"{mesh.source}: high_normals is 'file' but the mesh has no normals "
                            "(no vn, NORMAL or smoothing groups); use high_normals: smooth or face")
        source = mesh.counts.get("normals", "file")
        return Shading(mesh.normals.astype(np.float32), mesh.faces, "file" if source == "file" else f"file ({source})")
    if sharp_angle is None or sharp_angle >= 180:
        return Shading(smooth_normals(mesh.positions, mesh.faces, mesh.weld_index()).astype(np.float32), mesh.faces,
                       "smooth")
    corners = corner_normals(mesh.positions, mesh.faces, sharp_angle).reshape(-1, 3).astype(np.float32)
    return Shading(corners, np.arange(len(corners)).reshape(-1, 3), f"smooth, split at {sharp_angle:g} deg")


def weld(mesh: Mesh) -> Mesh:
    """Merge vertices with identical positions (UV and normal seams disappear); drops normals and
    tangents. UVs and vertex colours stay as loaded, read through ``attribute_faces`` (the loaded
    faces; same face order), so texture transfer and ID maps still find them at a face's corners.

    For the high-poly, which is only ray-cast: its shading normals are computed over the welded
    surface, so a file that splits every vertex per face (OBJ with per-face ``vn``) still shades smooth.
    """
    ids = mesh.weld_index()  # numbered in the order they first occur: a new id is a first occurrence
    first = np.flatnonzero(ids > np.maximum.accumulate(np.r_[-1, ids[:-1]]))
    keeps = mesh.uv is not None or mesh.colors is not None
    attribute_faces = (mesh.faces if mesh.attribute_faces is None else mesh.attribute_faces) if keeps else None
    return mesh.with_(positions=mesh.positions[first], faces=ids[mesh.faces], normals=None,
                      tangents=None, welded=np.arange(len(first)), attribute_faces=attribute_faces)
