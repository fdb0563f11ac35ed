"""Shared test helpers: the project's paths, the one grid builder, analytic height fields, an OBJ
writer, an angle metric and an independent glTF reader. Test modules import these from here only
(never from one another or from conftest, which keeps only pytest hooks and fixtures)."""

from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data"
SAMPLES = ROOT / "sample_meshes"
HDRI = DATA / "hdri"


# ----------------------------------------------------------------------------------------------
# meshes

def grid(n=8, height_field=None, x0=0.0, x1=1.0, *, diagonals="parallel", face_order="halves", up_normals=False):
    """An n x n quad grid over [x0, x1] x [0, 1] in z = height_field(x, y), split into triangles.

    Vertex k = row * (n + 1) + col lies at x = x0 + (x1 - x0) col / n, y = row / n. Cell (row, col)
    has corners a = k(row, col), b = a + 1, d = a + n + 1, e = a + n + 2.

    height_field : None (flat, z = 0) or f(x, y) -> (h, dh/dx, dh/dy).
    diagonals : 'parallel': every cell is (a, b, e), (a, e, d); 'alternating': cells with an even
        row + col are (a, b, d), (b, e, d) instead, the others as 'parallel'.
    face_order : 'halves': every cell's first triangle (cells row by row), then every cell's second;
        'cells': each cell's two triangles together, cells row by row.
    up_normals : normals exactly (0, 0, 1) (flat grids only); otherwise the analytic unit normals
        normalize(-dh/dx, -dh/dy, 1), which for a flat grid are (-0.0, -0.0, 1).

    Returns dict positions (V, 3), faces (F, 3), normals (V, 3), uv (V, 2) = ((x - x0) / (x1 - x0), y),
    tangents (V, 4) along +x (w = +1).
    """
    i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
    x = x0 + (x1 - x0) * j.ravel() / n
    y = i.ravel() / n
    if height_field is None:
        z, zx, zy = np.zeros_like(x), np.zeros_like(x), np.zeros_like(x)
    else:
        z, zx, zy = height_field(x, y)
    a = (i[:-1, :-1] * (n + 1) + j[:-1, :-1]).ravel()
    b, d, e = a + 1, a + n + 1, a + n + 2
    first, second = np.stack([a, b, e], -1), np.stack([a, e, d], -1)
    if diagonals == "alternating":
        even = ((i[:-1, :-1] + j[:-1, :-1]) % 2 == 0).ravel()
        first[even], second[even] = np.stack([a, b, d], -1)[even], np.stack([b, e, d], -1)[even]
    elif diagonals != "parallel":
        raise ValueError(f"grid: diagonals {diagonals!r}")
    if face_order == "halves":
        faces = np.concatenate([first, second])
    elif face_order == "cells":
        faces = np.stack([first, second], 1).reshape(-1, 3)
    else:
        raise ValueError(f"grid: face_order {face_order!r}")
    if up_normals:
        if height_field is not None:
            raise ValueError("grid: up_normals is for flat grids")
        normals = np.tile([0.0, 0.0, 1.0], (len(x), 1))
    else:
        normals = np.stack([-zx, -zy, np.ones_like(x)], -1)
        normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    tangent = np.stack([np.ones_like(x), np.zeros_like(x), zx], -1)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    return dict(positions=np.stack([x, y, z], -1), faces=faces, normals=normals,
                uv=np.stack([(x - x0) / (x1 - x0), y], -1), tangents=np.concatenate([tangent, np.ones((len(x), 1))], 1))


def arrays(mesh, names="positions faces uv"):
    """Some of a mesh dict's arrays as a tuple: ``positions, faces, uv = arrays(grid(2))``."""
    return tuple(mesh[name] for name in names.split())


def write_obj(path, positions, faces, uv=None):
    """A minimal OBJ writer for test inputs (1-based indices; ``uv`` shares the vertex indices)."""
    lines = [f"v {x:.17g} {y:.17g} {z:.17g}" for x, y, z in np.asarray(positions, float)]
    if uv is not None:
        lines += [f"vt {u:.17g} {v:.17g}" for u, v in np.asarray(uv, float)]
        lines += [f"f {a + 1}/{a + 1} {b + 1}/{b + 1} {c + 1}/{c + 1}" for a, b, c in faces]
    else:
        lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    Path(path).write_text("\n".join(lines) + "\n")
    return Path(path)


# ----------------------------------------------------------------------------------------------
# height fields (f(x, y) -> h, dh/dx, dh/dy) and metrics

def sines(x, y, amplitude=0.02):
    """A smooth height field and its derivatives: h, dh/dx, dh/dy."""
    k1, k2 = 2 * np.pi * 2, 2 * np.pi * 3
    h = amplitude * (np.sin(k1 * x) * np.cos(k2 * y) + 0.5 * np.sin(k2 * x + 1.0))
    hx = amplitude * (k1 * np.cos(k1 * x) * np.cos(k2 * y) + 0.5 * k2 * np.cos(k2 * x + 1.0))
    hy = amplitude * (-k2 * np.sin(k1 * x) * np.sin(k2 * y))
    return h, hx, hy


def angles_deg(a, b):
    """Angles in degrees between the vectors of ``a`` and ``b`` (last axis; any lengths)."""
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    return np.degrees(np.arccos(np.clip(np.sum(a * b, axis=-1), -1.0, 1.0)))


# ----------------------------------------------------------------------------------------------
# an independent glTF reader (pygltflib + numpy), so baker's own writer is not checked by itself

COMPONENTS = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}


def read_accessor(gltf, index):
    """Accessor ``index`` of a loaded GLB as an (count, width) array (no sparse support)."""
    accessor = gltf.accessors[index]
    view = gltf.bufferViews[accessor.bufferView]
    blob = gltf.binary_blob()
    dtype = np.dtype(COMPONENTS[accessor.componentType])
    width = WIDTH[accessor.type]
    start = (view.byteOffset or 0) + (accessor.byteOffset or 0)
    stride = view.byteStride or dtype.itemsize * width
    raw = np.frombuffer(blob, np.uint8, count=stride * (accessor.count - 1) + dtype.itemsize * width, offset=start)
    rows = np.lib.stride_tricks.as_strided(raw, (accessor.count, dtype.itemsize * width), (stride, 1))
    return np.ascontiguousarray(rows).view(dtype).reshape(accessor.count, width)


def read_primitive(path, mesh=0, primitive=0):
    """{attribute: array} plus 'indices' (F, 3) of one primitive of a GLB file, in the file's conventions."""
    import pygltflib

    gltf = pygltflib.GLTF2().load(str(path))
    prim = gltf.meshes[mesh].primitives[primitive]
    out = {name: read_accessor(gltf, index).astype(np.float64)
           for name, index in prim.attributes.__dict__.items() if index is not None}
    out["indices"] = read_accessor(gltf, prim.indices).reshape(-1, 3).astype(np.int64)
    return gltf, out
