"""Mesh loading through trimesh: OBJ, PLY, STL, OFF, glTF/GLB (scenes flattened, node transforms applied).

UVs come back in baker's bottom-left convention (trimesh already converts glTF's top-left UVs on load;
tests/test_mesh_io.py proves it on NormalTangentTest.glb). Vertices keep the file's layout
(``process=False``): seams in the file stay split, nothing is merged or reordered.
"""

from pathlib import Path

import numpy as np

from baker.errors import MeshError
from baker.mesh import Mesh, validate_and_clean

FORMATS = (".obj", ".ply", ".stl", ".off", ".glb", ".gltf")


def load_mesh(path) -> Mesh:
    """Load, flatten, validate and clean a mesh file.

    Returns a Mesh with positions, faces, the file's normals (if any), UVs (if any) and counts
    (``file_vertices``, ``file_faces``, ``degenerate_faces``, ``duplicate_faces``...).
    Raises MeshError naming the file for a missing, unreadable, empty or defective mesh.
    """
    import trimesh  # half a second to import: off the `baker schema` / `baker --help` path

    path = Path(path)
    if not path.is_file():
        raise MeshError(f"{path}: file not found")
    if path.suffix.lower() not in FORMATS:
        raise MeshError(f"{path}: unsupported mesh format {path.suffix!r} (one of {', '.join(FORMATS)})")
    try:
        loaded = trimesh.load(str(path), process=False)
    except Exception as exc:  # trimesh raises many types for corrupt files
        raise MeshError(f"{path}: cannot read mesh ({type(exc).__name__}: {exc})") from exc
    parts = _flatten(loaded, trimesh)
    if not parts or sum(len(p.faces) for p, _ in parts) == 0:
        raise MeshError(f"{path}: mesh has no triangles")

    # concatenate the parts, offsetting indices; keep UVs/normals only if every part has them
    positions, faces, uvs, normals, offset = [], [], [], [], 0
    for part, part_normals in parts:
        positions.append(np.asarray(part.vertices, np.float64))
        faces.append(np.asarray(part.faces, np.int64) + offset)
        offset += len(part.vertices)
        uv = getattr(part.visual, "uv", None)
        uvs.append(None if uv is None or len(uv) != len(part.vertices) else np.asarray(uv, np.float64))
        normals.append(part_normals)
    mesh = Mesh(
        positions=np.concatenate(positions),
        faces=np.concatenate(faces),
        uv=np.concatenate(uvs) if all(u is not None for u in uvs) else None,
        normals=_unit(np.concatenate(normals)) if all(n is not None for n in normals) else None,
        source=str(path),
        counts={"file_vertices": offset, "file_faces": int(sum(len(p.faces) for p, _ in parts)), "parts": len(parts)},
    )
    return validate_and_clean(mesh)


def _flatten(loaded, trimesh):
    """[(Trimesh part, file normals (V, 3) or None)] with scene-graph transforms applied."""
    if isinstance(loaded, trimesh.Trimesh):
        return [(loaded, _file_normals(loaded))]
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
                                   visual=geometry.visual, process=False)
            parts.append((part, normals))
        return parts
    return []  # point clouds, paths: no triangles


def _file_normals(part):
    """The vertex normals stored in the file (trimesh caches them on load), or None if it had none."""
    cached = part._cache.cache.get("vertex_normals")
    return None if cached is None else np.asarray(cached, np.float64)


def _unit(normals):
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    return np.where(length > 1e-12, normals / np.maximum(length, 1e-300), 0.0)
