"""GLB (binary glTF 2.0) writers: the baked low-poly (POSITION, NORMAL, TEXCOORD_0, TANGENT, indices,
and one PBR material whose textures (normal, occlusion, metallic-roughness...) are PNGs embedded in the
GLB, one image for a PNG several slots share), and a
light-mapped scene (one node and mesh per object, unlit materials reading one atlas PNG by TEXCOORD_1).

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
# material slots (glTF's texture reference names); metallicRoughnessTexture lives in pbrMetallicRoughness
TEXTURE_SLOTS = ("normalTexture", "occlusionTexture", "emissiveTexture", "metallicRoughnessTexture")
PBR_SLOTS = ("metallicRoughnessTexture",)
UNLIT = "KHR_materials_unlit"
LINEAR, LINEAR_MIPMAP_LINEAR, CLAMP_TO_EDGE = 9729, 9987, 33071


class _Binary:
    """The GLB's one binary buffer, built view by view (every view 4-byte aligned), and its accessors."""

    def __init__(self):
        self.chunks, self.views, self.accessors = [], [], []

    @property
    def length(self):
        return sum(len(c) for c in self.chunks)

    def add_view(self, data: bytes, target=None):
        offset = self.length
        self.chunks.append(data + b"\0" * (-len(data) % 4))  # 4-byte alignment for every view
        view = {"buffer": 0, "byteOffset": offset, "byteLength": len(data)}
        if target:
            view["target"] = target
        self.views.append(view)
        return len(self.views) - 1

    def add_accessor(self, array, kind, component, target, bounds=False):
        view = self.add_view(np.ascontiguousarray(array).tobytes(), target)
        accessor = {"bufferView": view, "componentType": component, "count": int(len(array)), "type": kind}
        if bounds:  # required for POSITION
            accessor["min"] = array.min(axis=0).tolist()
            accessor["max"] = array.max(axis=0).tolist()
        self.accessors.append(accessor)
        return len(self.accessors) - 1

    def add_png(self, png):
        """Embed a PNG: a file path, or (name, PNG bytes); returns the glTF image dict that references it."""
        name, data = (png[0], png[1]) if isinstance(png, tuple) else (Path(png).stem, Path(png).read_bytes())
        return {"bufferView": self.add_view(data), "mimeType": "image/png", "name": name}


def _glb_bytes(document, binary: _Binary) -> bytes:
    """GLB container: header, JSON chunk (space padded), BIN chunk (zero padded)."""
    json_bytes = json.dumps(document, separators=(",", ":")).encode()
    json_bytes += b" " * (-len(json_bytes) % 4)
    data = b"".join(binary.chunks)
    total = 12 + 8 + len(json_bytes) + 8 + len(data)
    return (struct.pack("<4sII", b"glTF", 2, total) + struct.pack("<I4s", len(json_bytes), b"JSON") + json_bytes
            + struct.pack("<I4s", len(data), b"BIN\0") + data)


def write_glb(path, *, positions, faces, normals, uv, tangents, textures=None, name="baked"):
    """Write a GLB file atomically.

    positions (V, 3), normals (V, 3) unit, uv (V, 2) bottom-left origin, tangents (V, 4),
    faces (F, 3). textures: {slot: PNG} with slot in TEXTURE_SLOTS, a PNG a file path or (name, bytes);
    each PNG is embedded once (slots given the same one share its image and texture). With a
    metallicRoughnessTexture the metallic and roughness factors are 1 (glTF multiplies the texture's
    B and G channels by them); without, the material is non-metallic, roughness 0.5.
    """
    binary = _Binary()
    attributes = {
        "POSITION": binary.add_accessor(np.asarray(positions, np.float32), "VEC3", FLOAT, ARRAY_BUFFER, bounds=True),
        "NORMAL": binary.add_accessor(np.asarray(normals, np.float32), "VEC3", FLOAT, ARRAY_BUFFER),
        "TEXCOORD_0": binary.add_accessor(flip_v(uv).astype(np.float32), "VEC2", FLOAT, ARRAY_BUFFER),
        "TANGENT": binary.add_accessor(np.asarray(tangents, np.float32), "VEC4", FLOAT, ARRAY_BUFFER),
    }
    indices = binary.add_accessor(np.asarray(faces, np.uint32).reshape(-1), "SCALAR", UINT32, ELEMENT_ARRAY_BUFFER)

    material = {"name": name, "pbrMetallicRoughness": {"baseColorFactor": [1, 1, 1, 1], "metallicFactor": 0.0,
                                                       "roughnessFactor": 0.5}}
    images, gltf_textures, texture_of = [], [], {}
    for slot, png in sorted((textures or {}).items()):
        if slot not in TEXTURE_SLOTS:
            raise ValueError(f"unknown texture slot {slot!r}")
        key = png if isinstance(png, tuple) else str(png)
        if key not in texture_of:
            images.append(binary.add_png(png))
            gltf_textures.append({"source": len(images) - 1, "sampler": 0})
            texture_of[key] = len(gltf_textures) - 1
        if slot in PBR_SLOTS:
            material["pbrMetallicRoughness"].update({slot: {"index": texture_of[key]}, "metallicFactor": 1.0,
                                                     "roughnessFactor": 1.0})
        else:
            material[slot] = {"index": texture_of[key]}

    document = {
        "asset": {"version": "2.0", "generator": f"baker {baker.__version__}"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0, "name": name}],
        "meshes": [{"name": name, "primitives": [{"attributes": attributes, "indices": indices, "material": 0}]}],
        "materials": [material],
        "accessors": binary.accessors,
        "bufferViews": binary.views,
        "buffers": [{"byteLength": binary.length}],
    }
    if images:
        document.update(images=images, textures=gltf_textures,
                        samplers=[{"magFilter": 9729, "minFilter": 9987, "wrapS": 10497, "wrapT": 10497}])
    write_bytes_atomic(path, _glb_bytes(document, binary))


def write_scene_glb(path, objects, *, texture, name="scene"):
    """Write a light-mapped scene as a GLB file atomically.

    objects: list of dicts with name (str), matrix (4, 4) float64 row-major object-to-world transform,
    positions (V, 3) in object space, faces (F, 3), normals (V, 3) object space unit,
    uv0 (V, 2) or None (the object's own UVs), uv1 (V, 2) (the light-map atlas UVs);
    both UV sets bottom-left origin (baker's convention; stored flipped v -> 1 - v as glTF wants).
    texture: a PNG path, embedded once; every object gets its own material whose baseColorTexture is
    that PNG read with texCoord 1, with KHR_materials_unlit (extensionsUsed lists it), so any glTF
    viewer shows the baked lighting. An object without uv0 gets TEXCOORD_0 = its uv1 (the same accessor):
    glTF requires TEXCOORD_n to start at 0, and texCoord 1 then still reads the atlas.
    """
    if not objects:
        raise ValueError("write_scene_glb: no objects")
    binary = _Binary()
    images = [binary.add_png(texture)]  # once, whatever the object count: every material reads texture 0
    nodes, meshes, materials = [], [], []
    for obj in objects:
        matrix = np.asarray(obj["matrix"], np.float64)
        if matrix.shape != (4, 4) or not np.array_equal(matrix[3], [0.0, 0.0, 0.0, 1.0]):
            raise ValueError(f"object {obj['name']!r}: matrix must be a (4, 4) affine transform, bottom row 0 0 0 1")
        uv1 = binary.add_accessor(flip_v(obj["uv1"]).astype(np.float32), "VEC2", FLOAT, ARRAY_BUFFER)
        uv0 = obj.get("uv0")
        attributes = {
            "POSITION": binary.add_accessor(np.asarray(obj["positions"], np.float32), "VEC3", FLOAT, ARRAY_BUFFER,
                                            bounds=True),
            "NORMAL": binary.add_accessor(np.asarray(obj["normals"], np.float32), "VEC3", FLOAT, ARRAY_BUFFER),
            "TEXCOORD_0": (uv1 if uv0 is None else
                           binary.add_accessor(flip_v(uv0).astype(np.float32), "VEC2", FLOAT, ARRAY_BUFFER)),
            "TEXCOORD_1": uv1,
        }
        indices = binary.add_accessor(np.asarray(obj["faces"], np.uint32).reshape(-1), "SCALAR", UINT32,
                                      ELEMENT_ARRAY_BUFFER)
        # unlit: the texture already holds the lighting; the PBR block is the fallback for viewers without
        # the extension (white, non-metallic, rough: the baked colour, barely relit). The PNG is taken as
        # sRGB-encoded, as glTF reads every baseColorTexture.
        materials.append({"name": obj["name"],
                          "pbrMetallicRoughness": {"baseColorTexture": {"index": 0, "texCoord": 1},
                                                   "metallicFactor": 0.0, "roughnessFactor": 1.0},
                          "extensions": {UNLIT: {}}})
        meshes.append({"name": obj["name"], "primitives": [{"attributes": attributes, "indices": indices,
                                                            "material": len(materials) - 1}]})
        node = {"mesh": len(meshes) - 1, "name": obj["name"]}
        if not np.array_equal(matrix, np.eye(4)):  # the validator flags a written identity (NODE_MATRIX_DEFAULT)
            node["matrix"] = matrix.T.ravel().tolist()  # glTF matrices are column-major
        nodes.append(node)

    document = {
        "asset": {"version": "2.0", "generator": f"baker {baker.__version__}"},
        "extensionsUsed": [UNLIT],
        "scene": 0,
        "scenes": [{"name": name, "nodes": list(range(len(nodes)))}],
        "nodes": nodes,
        "meshes": meshes,
        "materials": materials,
        "images": images,
        "textures": [{"source": 0, "sampler": 0}],
        # clamped: atlas UVs lie in [0, 1], and repeating would filter the opposite edge's charts in
        "samplers": [{"magFilter": LINEAR, "minFilter": LINEAR_MIPMAP_LINEAR, "wrapS": CLAMP_TO_EDGE,
                      "wrapT": CLAMP_TO_EDGE}],
        "accessors": binary.accessors,
        "bufferViews": binary.views,
        "buffers": [{"byteLength": binary.length}],
    }
    write_bytes_atomic(path, _glb_bytes(document, binary))


def stored_uv(uv):
    """``uv`` (V, 2) bottom-left as ``write_scene_glb`` stores it and ``read_scene_atlas`` reads it
    back: float32 u and float32 1 - v. The round trip is exact for v in [0, 1 - 1e-9] (1 - y is exact
    in float64 for a float32 y >= 2^-30), so a bake on these UVs rasterises what the file delivers."""
    stored = flip_v(uv).astype(np.float32)
    return flip_v(stored)


def _read(path):
    """(document, view_bytes(index), accessor(index)) of a GLB; raises ValueError, KeyError, ... on a bad one."""
    data = Path(path).read_bytes()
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

    return document, view_bytes, accessor


def read_glb(path) -> dict:
    """Read back a GLB written by ``write_glb`` (one primitive, float32 attributes, uint32 indices).

    Returns positions, normals, uv (bottom-left origin), tangents, faces as float64/int64 arrays, and
    ``textures`` {slot: PNG bytes}. Raises MeshError naming the file if it is not such a GLB.
    """
    from baker.errors import MeshError

    path = Path(path)
    try:
        document, view_bytes, accessor = _read(path)
        primitive = document["meshes"][0]["primitives"][0]
        attributes = primitive["attributes"]
        material = document.get("materials", [{}])[primitive.get("material", 0)] if document.get("materials") else {}
        slots = {**material, **material.get("pbrMetallicRoughness", {})}
        textures = {slot: view_bytes(document["images"][document["textures"][slots[slot]["index"]]["source"]]["bufferView"])
                    for slot in TEXTURE_SLOTS if slot in slots}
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


def read_scene_atlas(path):
    """The light-map atlas of a GLB written by ``write_scene_glb``: (uv1 (V', 2) bottom-left, faces
    (F, 3) int64 into it), the objects' primitives in node order, each object's vertices after the
    ones before. Raises MeshError naming the file if it is not such a GLB."""
    from baker.errors import MeshError

    path = Path(path)
    try:
        document, _, accessor = _read(path)
        uv, faces, offset = [], [], 0
        for node in document["nodes"]:
            primitive = document["meshes"][node["mesh"]]["primitives"][0]
            uv.append(flip_v(accessor(primitive["attributes"]["TEXCOORD_1"])))
            faces.append(accessor(primitive["indices"]).reshape(-1, 3).astype(np.int64) + offset)
            offset += len(uv[-1])
        return np.concatenate(uv), np.concatenate(faces)
    except (OSError, ValueError, KeyError, IndexError, struct.error) as exc:
        raise MeshError(f"{path}: cannot read the light-mapped scene GLB ({type(exc).__name__}: {exc})") from exc
