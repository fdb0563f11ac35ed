"""An independent glTF reader for tests (pygltflib + numpy), so baker's own writer is not checked by itself."""

import numpy as np
import pygltflib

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
    gltf = pygltflib.GLTF2().load(str(path))
    prim = gltf.meshes[mesh].primitives[primitive]
    out = {name: read_accessor(gltf, index).astype(np.float64)
           for name, index in prim.attributes.__dict__.items() if index is not None}
    out["indices"] = read_accessor(gltf, prim.indices).reshape(-1, 3).astype(np.int64)
    return gltf, out
