"""GLB (binary glTF 2.0) writer for the baked low-poly: POSITION, NORMAL, TEXCOORD_0, TANGENT, indices,
and one PBR material whose textures (normal, occlusion...) are PNG files embedded in the GLB.

glTF conventions applied here: UVs are stored with a top-left origin (v -> 1 - v), TANGENT is a vec4
with w = +-1 and bitangent = w * cross(normal, tangent) (same as baker's).
"""

import json
import struct
from pathlib import Path

import numpy as np

import baker
from baker.conventions import flip_v
from baker.io.files import write_bytes_atomic

FLOAT, UINT32 = 5126, 5125
ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER = 34962, 34963
# material slot -> how glTF names the texture reference
TEXTURE_SLOTS = ("normalTexture", "occlusionTexture", "emissiveTexture")


def write_glb(path, *, positions, faces, normals, uv, tangents, textures=None, name="baked"):
    """Write a GLB file atomically.

    positions (V, 3), normals (V, 3) unit, uv (V, 2) bottom-left origin, tangents (V, 4),
    faces (F, 3). textures: {slot: png path} with slot in TEXTURE_SLOTS; each PNG is embedded.
    """
    chunks, views, accessors = [], [], []

    def add_view(data: bytes, target=None):
        offset = sum(len(c) for c in chunks)
        chunks.append(data + b"\0" * (-len(data) % 4))  # 4-byte alignment for every view
        view = {"buffer": 0, "byteOffset": offset, "byteLength": len(data)}
        if target:
            view["target"] = target
        views.append(view)
        return len(views) - 1

    def add_accessor(array, kind, component, target, bounds=False):
        view = add_view(np.ascontiguousarray(array).tobytes(), target)
        accessor = {"bufferView": view, "componentType": component, "count": int(len(array)), "type": kind}
        if bounds:  # required for POSITION
            accessor["min"] = array.min(axis=0).tolist()
            accessor["max"] = array.max(axis=0).tolist()
        accessors.append(accessor)
        return len(accessors) - 1

    attributes = {
        "POSITION": add_accessor(np.asarray(positions, np.float32), "VEC3", FLOAT, ARRAY_BUFFER, bounds=True),
        "NORMAL": add_accessor(np.asarray(normals, np.float32), "VEC3", FLOAT, ARRAY_BUFFER),
        "TEXCOORD_0": add_accessor(flip_v(uv).astype(np.float32), "VEC2", FLOAT, ARRAY_BUFFER),
        "TANGENT": add_accessor(np.asarray(tangents, np.float32), "VEC4", FLOAT, ARRAY_BUFFER),
    }
    indices = add_accessor(np.asarray(faces, np.uint32).reshape(-1), "SCALAR", UINT32, ELEMENT_ARRAY_BUFFER)

    material = {"name": name, "pbrMetallicRoughness": {"baseColorFactor": [1, 1, 1, 1], "metallicFactor": 0.0,
                                                       "roughnessFactor": 0.5}}
    images, gltf_textures = [], []
    for slot, png in sorted((textures or {}).items()):
        if slot not in TEXTURE_SLOTS:
            raise ValueError(f"unknown texture slot {slot!r}")
        images.append({"bufferView": add_view(Path(png).read_bytes()), "mimeType": "image/png", "name": Path(png).stem})
        gltf_textures.append({"source": len(images) - 1, "sampler": 0})
        material[slot] = {"index": len(gltf_textures) - 1}

    document = {
        "asset": {"version": "2.0", "generator": f"baker {baker.__version__}"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0, "name": name}],
        "meshes": [{"name": name, "primitives": [{"attributes": attributes, "indices": indices, "material": 0}]}],
        "materials": [material],
        "accessors": accessors,
        "bufferViews": views,
        "buffers": [{"byteLength": sum(len(c) for c in chunks)}],
    }
    if images:
        document.update(images=images, textures=gltf_textures,
                        samplers=[{"magFilter": 9729, "minFilter": 9987, "wrapS": 10497, "wrapT": 10497}])

    # GLB container: header, JSON chunk (space padded), BIN chunk (zero padded)
    json_bytes = json.dumps(document, separators=(",", ":")).encode()
    json_bytes += b" " * (-len(json_bytes) % 4)
    binary = b"".join(chunks)
    total = 12 + 8 + len(json_bytes) + 8 + len(binary)
    glb = (struct.pack("<4sII", b"glTF", 2, total) + struct.pack("<I4s", len(json_bytes), b"JSON") + json_bytes
           + struct.pack("<I4s", len(binary), b"BIN\0") + binary)
    write_bytes_atomic(path, glb)


def read_glb(path) -> dict:
    """Read back a GLB written by ``write_glb`` (one primitive, float32 attributes, uint32 indices).

    Returns positions, normals, uv (bottom-left origin), tangents, faces as float64/int64 arrays, and
    ``textures`` {slot: PNG bytes}. Raises MeshError naming the file if it is not such a GLB.
    """
    from baker.errors import MeshError

    path = Path(path)
    try:
        data = path.read_bytes()
        magic, version, length = struct.unpack_from("<4sII", data)
        if magic != b"glTF" or version != 2 or length != len(data):
            raise ValueError("not a complete glTF 2.0 binary (bad header or truncated)")
        json_length, _ = struct.unpack_from("<I4s", data, 12)
        document = json.loads(data[20:20 + json_length])
        binary_length, _ = struct.unpack_from("<I4s", data, 20 + json_length)
        binary = data[28 + json_length:28 + json_length + binary_length]
        views = document["bufferViews"]

        def view_bytes(index):
            view = views[index]
            return binary[view.get("byteOffset", 0):view.get("byteOffset", 0) + view["byteLength"]]

        def accessor(index):
            acc = document["accessors"][index]
            dtype = np.float32 if acc["componentType"] == FLOAT else np.uint32
            width = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}[acc["type"]]
            return np.frombuffer(view_bytes(acc["bufferView"]), dtype, count=acc["count"] * width).reshape(acc["count"], width)

        primitive = document["meshes"][0]["primitives"][0]
        attributes = primitive["attributes"]
        material = document.get("materials", [{}])[primitive.get("material", 0)] if document.get("materials") else {}
        textures = {slot: view_bytes(document["images"][document["textures"][material[slot]["index"]]["source"]]["bufferView"])
                    for slot in TEXTURE_SLOTS if slot in material}
        return {
            "positions": accessor(attributes["POSITION"]).astype(np.float64),
            "normals": accessor(attributes["NORMAL"]).astype(np.float64),
            "uv": flip_v(accessor(attributes["TEXCOORD_0"])),
            "tangents": accessor(attributes["TANGENT"]).astype(np.float64),
            "faces": accessor(primitive["indices"]).reshape(-1, 3).astype(np.int64),
            "textures": textures,
        }
    except (OSError, ValueError, KeyError, IndexError, struct.error) as exc:
        raise MeshError(f"{path}: cannot read baked GLB ({type(exc).__name__}: {exc})") from exc
