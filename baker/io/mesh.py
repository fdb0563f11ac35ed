"""Mesh loading through trimesh: OBJ, PLY, STL, OFF, glTF/GLB (scenes flattened, node transforms applied).

UVs come back in baker's bottom-left convention (trimesh already converts glTF's top-left UVs on load;
tests/test_mesh_io.py proves it on NormalTangentTest.glb). Vertices keep the file's layout
(``process=False``): seams in the file stay split, nothing is merged or reordered.

Normals: the file's own (OBJ ``vn``, glTF NORMAL, PLY normals), split where the file splits them.
An OBJ without ``vn`` but with smoothing groups (``s`` records) gets its normals from the groups
(smooth within a group, hard between groups, faceted under ``s off``; baker.mesh.group_normals),
its vertices split at the hard edges; ``counts['normals']`` says which: "file", "smoothing groups"
or "none".
"""

import re
import zlib
from pathlib import Path

import numpy as np

from baker.errors import MeshError
from baker.mesh import Mesh, group_normals, split_by_corners, validate_and_clean

FORMATS = (".obj", ".ply", ".stl", ".off", ".glb", ".gltf")
# a glTF material's textures by baker's key: (trimesh PBRMaterial attribute, channels kept)
GLTF_TEXTURES = {"base_color": ("baseColorTexture", 4), "metallic_roughness": ("metallicRoughnessTexture", 3),
                 "normal": ("normalTexture", 3), "occlusion": ("occlusionTexture", 1),
                 "emissive": ("emissiveTexture", 3)}


def load_mesh(path, *, parts=False, textures=False) -> Mesh:
    """Load, flatten, validate and clean a mesh file.

    Returns a Mesh with positions, faces, the file's normals (if any), UVs (if any) and counts
    (``file_vertices``, ``file_faces``, ``degenerate_faces``, ``duplicate_faces``...).
    parts : also each face's part (``Mesh.part``, ``Mesh.part_names``): a glTF/GLB scene node's
    name, an OBJ object's (``o``) and group's (``g``; trimesh names a group inside an object
    ``<object>_<group>``); a file of one unnamed mesh is one part named after the file's stem.
    An OBJ is then read split by object and group, so its faces come in another order than without.
    textures : also a glTF's material textures and factors (``Mesh.textures``, see _material_textures;
    another format's materials have none).
    Raises MeshError naming the file for a missing, unreadable, empty or defective mesh.
    """
    import trimesh  # half a second to import: off the `baker schema` / `baker --help` path

    path = Path(path)
    if not path.is_file():
        raise MeshError(f"{path}: file not found")
    if path.suffix.lower() not in FORMATS:
        raise MeshError(f"{path}: unsupported mesh format {path.suffix!r} (one of {', '.join(FORMATS)})")
    try:
        split = dict(split_objects=True, split_groups=True) if parts and path.suffix.lower() == ".obj" else {}
        loaded = trimesh.load(str(path), process=False, **split)
    except Exception as exc:  # trimesh raises many types for corrupt files
        raise MeshError(f"{path}: cannot read mesh ({type(exc).__name__}: {exc})") from exc
    want_parts, parts = parts, _flatten(loaded, trimesh)
    if not parts or sum(len(p.faces) for p, _, _ in parts) == 0:
        raise MeshError(f"{path}: mesh has no triangles")

    # concatenate the parts, offsetting indices; keep UVs/normals/colours only if every part has them
    positions, faces, uvs, normals, colors, offset = [], [], [], [], [], 0
    for part, part_normals, _ in parts:
        positions.append(np.asarray(part.vertices, np.float64))
        faces.append(np.asarray(part.faces, np.int64) + offset if offset else np.asarray(part.faces, np.int64))
        offset += len(part.vertices)
        uv = getattr(part.visual, "uv", None)
        uvs.append(None if uv is None or len(uv) != len(part.vertices) else np.asarray(uv, np.float64))
        normals.append(part_normals)
        colors.append(_vertex_colors(part))
    join = (lambda arrays: arrays[0]) if len(parts) == 1 else np.concatenate  # one part (the usual): no copies
    material_of_part = [_material_name(part) for part, _, _ in parts]
    material_names = tuple(dict.fromkeys(material_of_part))
    sizes = [len(p.faces) for p, _, _ in parts]
    gltf = path.suffix.lower() in (".glb", ".gltf")
    texture_sets = _texture_sets(path, material_names, material_of_part, [p for p, _, _ in parts]) \
        if textures and gltf else ()
    mesh = Mesh(
        positions=join(positions),
        faces=join(faces),
        uv=join(uvs) if all(u is not None for u in uvs) else None,
        normals=_unit(join(normals)) if all(n is not None for n in normals) else None,
        colors=join(colors) if all(c is not None for c in colors) else None,
        material=np.repeat([material_names.index(name) for name in material_of_part], sizes).astype(np.int64),
        material_names=material_names,
        textures=texture_sets,
        source=str(path),
        counts={"file_vertices": offset, "file_faces": int(sum(sizes)), "parts": len(parts)},
    )
    if want_parts:
        names = [name or path.stem for _, _, name in parts]
        mesh = mesh.with_(part=np.repeat(np.arange(len(parts)), [len(p.faces) for p, _, _ in parts]),
                          part_names=tuple(names))
    if path.suffix.lower() == ".obj":
        materials = obj_materials(path, mesh.positions, mesh.faces)
        if materials is not None:
            mesh = mesh.with_(material=materials[0], material_names=materials[1])
    if textures and not gltf:  # no glTF materials: every material without textures
        mesh = mesh.with_(textures=tuple(_material_textures(None) for _ in mesh.material_names))
    mesh.counts["normals"] = "file" if mesh.normals is not None else "none"
    if mesh.normals is None and path.suffix.lower() == ".obj":
        mesh = _smoothing_group_normals(mesh, path)
    return validate_and_clean(mesh)


def load_meshes(paths, *, parts=False, textures=False) -> Mesh:
    """load_mesh of each file (a list: one file's mesh is returned as it is), joined into one mesh:
    the files' faces and vertices one after another, normals and UVs kept when every file has
    them, the counts summed; with ``parts`` the files' parts in turn (a file of one unnamed mesh is
    one part named after its stem); with ``textures`` the materials' textures by name (a name
    whose textures differ between files is a MeshError)."""
    meshes = [load_mesh(path, parts=parts, textures=textures) for path in paths]
    if len(meshes) == 1:
        return meshes[0]
    offsets = np.cumsum([0] + [len(m.positions) for m in meshes])
    counts = {key: sum(m.counts[key] for m in meshes) for key in
              ("file_vertices", "file_faces", "parts", "degenerate_faces", "duplicate_faces", "unreferenced_vertices")}
    labels = {m.counts["normals"] for m in meshes}
    counts["normals"] = labels.pop() if len(labels) == 1 else "mixed"
    mesh = Mesh(positions=np.concatenate([m.positions for m in meshes]),
                faces=np.concatenate([m.faces + o for m, o in zip(meshes, offsets)]),
                normals=None if any(m.normals is None for m in meshes) else np.concatenate([m.normals for m in meshes]),
                uv=None if any(m.uv is None for m in meshes) else np.concatenate([m.uv for m in meshes]),
                source=", ".join(m.source for m in meshes), counts=counts)
    names = tuple(dict.fromkeys(name for m in meshes for name in m.material_names))
    sets = {}
    for m in meshes if textures else ():  # a loop over files and their materials: a handful
        for name, found in zip(m.material_names, m.textures):
            if name in sets and not _same_textures(sets[name], found):
                raise MeshError(f"{m.source}: material {name!r} has other textures than in another file; "
                                "name the materials apart")
            sets.setdefault(name, found)
    mesh = mesh.with_(material=np.concatenate([np.array([names.index(n) for n in m.material_names], np.int64)[m.material]
                                               for m in meshes]), material_names=names,
                      textures=tuple(sets[name] for name in names) if textures else (),
                      colors=None if any(m.colors is None for m in meshes) else np.concatenate([m.colors for m in meshes]))
    if parts:
        first = np.cumsum([0] + [len(m.part_names) for m in meshes])
        mesh = mesh.with_(part=np.concatenate([m.part + f for m, f in zip(meshes, first)]),
                          part_names=tuple(name for m in meshes for name in m.part_names))
    return mesh


def _smoothing_group_normals(mesh, path):
    """The mesh with normals from the OBJ's smoothing groups (vertices split at hard edges), or as
    it is when the file has no ``s`` record naming a group."""
    groups = obj_smoothing_groups(path, mesh.positions, mesh.faces)
    if groups is None:
        return mesh
    vertex_map, faces, normals = split_by_corners(mesh.faces, group_normals(mesh.positions, mesh.faces, groups))
    counts = dict(mesh.counts, normals="smoothing groups", smoothing_groups=int(len(np.unique(groups[groups > 0]))))
    return mesh.with_(positions=mesh.positions[vertex_map], faces=faces, normals=normals,
                      uv=None if mesh.uv is None else mesh.uv[vertex_map],
                      colors=None if mesh.colors is None else mesh.colors[vertex_map], counts=counts)


def obj_smoothing_groups(path, positions, faces):
    """The smoothing group of each loaded triangle of an OBJ: (F,) int64, 0 for ``s off`` / ``s 0``
    (and faces before any ``s``); None when no ``s`` record names a group.

    positions, faces : the triangles as trimesh loaded them (its order and triangulation may differ
    from the file's): each is matched to the file's polygons, fan-triangulated, by its three
    positions (`_obj_polygons`). A triangle no polygon matches gets a group of its own kind
    (smooth, with the others like it).
    """
    text = Path(path).read_bytes()
    if not re.search(rb"^s[ \t]+(?!(?:off|0)\s)\S", text, re.M):  # no s record names a group: one quick scan
        return None
    kinds, values = _obj_records(text)
    is_s = kinds == b"s"
    named = [values[i].strip() for i in np.flatnonzero(is_s)]
    group_of_s = np.array([0 if v in (b"off", b"0", b"") else _group_number(v) for v in named], np.int64)
    if not (group_of_s > 0).any():
        return None
    # each face record's group: that of the last s record before it
    s_rank = _last_of(kinds, b"s")
    polygon_group = np.where(s_rank >= 0, group_of_s[np.maximum(s_rank, 0)], 0)[kinds == b"f"]
    polygon = _obj_polygons(path, kinds, values, positions, faces)
    return np.where(polygon >= 0, polygon_group[np.maximum(polygon, 0)], group_of_s.max() + 1)


def obj_materials(path, positions, faces):
    """The material (``usemtl``) of each loaded triangle of an OBJ as (material (F,) int64, names),
    names in the order the file first uses them ('default': faces before any usemtl, or that no
    polygon matches); None when the file has no usemtl record. trimesh loses the names without
    the .mtl file and reorders the faces by material, so with two or more names each triangle is
    matched to the file's polygons as `obj_smoothing_groups` does."""
    text = Path(path).read_bytes()
    if not (text.startswith(b"usemtl") or b"\nusemtl" in text):  # a byte search: 200x a multi-line regex
        return None
    kinds, values = _obj_records(text)
    rank = _last_of(kinds, b"u")[kinds == b"f"]
    names = [values[i].strip().decode("utf-8", "replace") for i in np.flatnonzero(kinds == b"u")]
    table = tuple(dict.fromkeys((["default"] if (rank < 0).any() else []) + names))
    if len(table) == 1:  # one material: every face's, nothing to match
        return np.zeros(len(faces), np.int64), table
    of_record = np.array([table.index(name) for name in names], np.int64)
    polygon_material = np.where(rank >= 0, of_record[np.maximum(rank, 0)], 0)
    polygon = _obj_polygons(path, kinds, values, positions, faces)
    if (polygon < 0).any() and "default" not in table:
        table += ("default",)
    return np.where(polygon >= 0, polygon_material[np.maximum(polygon, 0)], table.index("default") if "default" in table else 0), table


def _obj_records(text):
    """The v, f, s and usemtl records of an OBJ's text: kinds (R,) S1 (b"v", b"f", b"s", b"u"), values."""
    records = re.findall(rb"^(v|f|s|usemtl)[ \t]+([^\r\n#]*)", text, re.M)
    return np.array([kind for kind, _ in records], dtype="S1"), [value for _, value in records]


def _last_of(kinds, kind):
    """(R,) int64 for each record, the rank among the ``kind`` records of the last one at or before it; -1: none."""
    is_kind = kinds == kind
    last = np.maximum.accumulate(np.where(is_kind, np.arange(len(kinds)), -1))
    rank = np.cumsum(is_kind) - 1
    return np.where(last >= 0, rank[np.maximum(last, 0)], -1)


def _obj_polygons(path, kinds, values, positions, faces):
    """(F,) int64 the file polygon (rank among the f records) of each loaded triangle, matched by
    its three welded positions to the polygons' fan triangles (0, k + 1, k + 2); -1 where none."""
    is_v, is_f = kinds == b"v", kinds == b"f"
    face_records = np.flatnonzero(is_f)
    # the polygons' position indices (v/vt/vn tokens: the first number), negative ones relative
    face_text = [values[i] for i in face_records]
    sizes = np.array([len(value.split()) for value in face_text], np.int64)
    numbers = re.findall(rb"(?:^|(?<=\s))(-?\d+)", b" ".join(face_text))
    if len(numbers) != sizes.sum() or (sizes < 3).any():
        raise MeshError(f"{path}: cannot read its face records")
    index = np.array(numbers, dtype="S").astype(np.int64)
    v_before = np.repeat((np.cumsum(is_v) - is_v)[face_records], sizes)
    index = np.where(index < 0, v_before + index, index - 1)
    file_positions = np.array([value.split()[:3] for value in (values[i] for i in np.flatnonzero(is_v))], np.float64)

    # fan triangles (0, k + 1, k + 2) of every polygon, keyed by their welded positions
    offsets = np.cumsum(sizes) - sizes
    triangles = sizes - 2
    polygon = np.repeat(np.arange(len(sizes)), triangles)
    k = np.arange(triangles.sum()) - np.repeat(np.cumsum(triangles) - triangles, triangles)
    first = offsets[polygon]
    fan = index[np.stack([first, first + k + 1, first + k + 2], axis=1)]
    _, welded = np.unique(np.concatenate([file_positions, positions]), axis=0, return_inverse=True)
    welded = welded.reshape(-1)
    file_keys = np.sort(welded[fan], axis=1)
    loaded_keys = np.sort(welded[len(file_positions) + np.asarray(faces)], axis=1)
    _, key = np.unique(np.concatenate([file_keys, loaded_keys]), axis=0, return_inverse=True)
    key = key.reshape(-1)
    polygon_of_key = np.full(key.max() + 1, -1, np.int64)
    polygon_of_key[key[:len(file_keys)]] = polygon
    return polygon_of_key[key[len(file_keys):]]


def _group_number(value):
    try:
        return int(value)
    except ValueError:  # a name instead of a number: a group of its own, the same on every run
        return (1 << 32) + zlib.crc32(value)


def _flatten(loaded, trimesh):
    """[(Trimesh part, file normals (V, 3) or None, name or None)] with scene-graph transforms
    applied; a part's name is its scene node's."""
    if isinstance(loaded, trimesh.Trimesh):
        return [(loaded, _file_normals(loaded), None)]
    if isinstance(loaded, trimesh.Scene):
        parts = []
        for node in loaded.graph.nodes_geometry:
            transform, name = loaded.graph[node]
            geometry = loaded.geometry[name]
            if not isinstance(geometry, trimesh.Trimesh):
                continue
            normals = _file_normals(geometry)
            if normals is not None:  # normals transform by the inverse transpose
                normals = normals @ np.linalg.inv(transform[:3, :3])
            part = trimesh.Trimesh(geometry.vertices @ transform[:3, :3].T + transform[:3, 3], geometry.faces,
                                   visual=geometry.visual, vertex_attributes=dict(geometry.vertex_attributes),
                                   process=False)
            parts.append((part, normals, str(node)))
        return parts
    return []  # point clouds, paths: no triangles


def _texture_sets(path, names, material_of_part, parts):
    """Each material name's textures (_material_textures of its first part's material); a name
    whose parts' materials have other textures is a MeshError naming it."""
    sets = {}
    for name, part in zip(material_of_part, parts):  # a loop over parts: a handful
        found = _material_textures(getattr(part.visual, "material", None))
        if name in sets and not _same_textures(sets[name], found):
            raise MeshError(f"{path}: two materials named {name!r} with other textures; name them apart")
        sets.setdefault(name, found)
    return tuple(sets[name] for name in names)


def _material_textures(material):
    """A glTF material's textures and factors by GLTF_TEXTURES key: {key: (pixels (H, W, C) float32
    in [0, 1] as the image stores them (8-bit / 255, 16-bit grey / 65535; row 0 the image's top) or
    None without that texture, factor (C,) float64)}. Factors: base_color its RGBA
    baseColorFactor (trimesh keeps it in 8 bits), metallic_roughness (1, roughnessFactor,
    metallicFactor) over the texture's (-, G = roughness, B = metallic), emissive emissiveFactor
    (with a texture and no factor: 1, as exporters mean it; without either: 0), normal and
    occlusion 1 (their scale and strength are not read). base_color keeps 3 channels when its
    image has no alpha."""
    def pixels(image, channels):
        if image is None:
            return None
        if image.mode.startswith("I"):  # 16-bit (or 32-bit) grey
            grey = np.asarray(image, np.float64) / (65535.0 if image.mode.startswith("I;16") else 1.0)
            values = np.concatenate([np.repeat(grey[..., None], 3, axis=2), np.ones(grey.shape + (1,))], axis=2)
        else:
            values = np.asarray(image.convert("RGBA"), np.float64) / 255.0
        if channels == 4 and not ("A" in image.mode or "transparency" in image.info):
            channels = 3
        return np.ascontiguousarray(values[..., :channels], np.float32)

    def factor(value, default):
        if value is None:
            return np.asarray(default, np.float64)
        value = np.asarray(value)
        return value / 255.0 if value.dtype.kind in "ui" else value.astype(np.float64)

    get = (lambda attribute: getattr(material, attribute, None))
    found = {key: pixels(get(attribute), channels) for key, (attribute, channels) in GLTF_TEXTURES.items()}
    rough, metal = get("roughnessFactor"), get("metallicFactor")
    glow = [1.0, 1.0, 1.0] if found["emissive"] is not None else [0.0, 0.0, 0.0]
    factors = {"base_color": factor(get("baseColorFactor"), [1.0, 1.0, 1.0, 1.0]),
               "metallic_roughness": np.array([1.0, 1.0 if rough is None else rough, 1.0 if metal is None else metal]),
               "normal": np.ones(3), "occlusion": np.ones(1),
               "emissive": factor(get("emissiveFactor"), glow)}
    if found["base_color"] is not None:
        factors["base_color"] = factors["base_color"][:found["base_color"].shape[2]]
    return {key: (found[key], factors[key]) for key in GLTF_TEXTURES}


def _same_textures(a, b):
    """Whether two _material_textures results hold equal textures and factors."""
    def same(x, y):
        return (x is None) == (y is None) and (x is None or (x.shape == y.shape and np.array_equal(x, y)))

    return a.keys() == b.keys() and all(same(a[k][0], b[k][0]) and same(a[k][1], b[k][1]) for k in a)


def _material_name(part):
    """The name of a part's material (OBJ ``usemtl``, glTF material), 'default' without one."""
    material = getattr(part.visual, "material", None)
    return str(getattr(material, "name", None) or "default")


def _vertex_colors(part):
    """(V, 4) float32 RGBA vertex colours of a part as the file stores them (8-bit ones / 255,
    alpha 1 when absent), or None. trimesh keeps them as the visual's colours, or beside a
    texture's UVs as the vertex attribute 'color'."""
    visual = part.visual
    colors = visual.vertex_colors if getattr(visual, "kind", None) == "vertex" else part.vertex_attributes.get("color")
    if colors is None or len(colors) != len(part.vertices):
        return None
    colors = np.asarray(colors)
    colors = colors / np.float32(255) if colors.dtype == np.uint8 else colors
    if colors.shape[1] == 3:
        colors = np.concatenate([colors, np.ones((len(colors), 1))], axis=1)
    return np.asarray(colors, np.float32)


def _file_normals(part):
    """The vertex normals stored in the file (trimesh caches them on load), or None if it had none."""
    cached = part._cache.cache.get("vertex_normals")
    return None if cached is None else np.asarray(cached, np.float64)


def _unit(normals):
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    return np.where(length > 1e-12, normals / np.maximum(length, 1e-300), 0.0)
