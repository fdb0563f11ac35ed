"""Every GLB baker writes passes the Khronos glTF validator (npm gltf-validator, run by node), and the
light-mapped scene reads back through pygltflib as written (transforms, both UV sets, unlit materials).

The validator is looked for under the npm prefix BAKER_GLTF_VALIDATOR_DIR (its
node_modules/gltf-validator), then under ~/.cache/baker-gltf-validator, where it is installed from npm
when missing (.ci/run installs it there too). Without node/npm, or when the install fails, the
validator tests skip, which BAKER_REQUIRE_ALL=1 (CI) turns into failures.
"""

import json
import os
import shutil
import struct
import subprocess
from pathlib import Path

import numpy as np
import pygltflib
import pytest

from baker.conventions import flip_v
from baker.io.gltf import write_glb, write_scene_glb
from baker.io.images import write_image
from fixtures import grid, read_primitive, sines

PACKAGE = "gltf-validator"
CACHE = Path.home() / ".cache" / "baker-gltf-validator"
SEVERITY = {0: "error", 1: "warning", 2: "info", 3: "hint"}

# one node process for every file: validates argv[3:] in order, one JSON report per line
SCRIPT = """
const fs = require("fs");
const validator = require(process.argv[2]);
(async () => {
  for (const path of process.argv.slice(3)) {
    const report = await validator.validateBytes(new Uint8Array(fs.readFileSync(path)),
                                                 {uri: path, maxIssues: 0, writeTimestamp: false});
    console.log(JSON.stringify(report));
  }
})().catch((error) => { console.error(String(error)); process.exit(1); });
"""


def _installed(prefix):
    package = Path(prefix) / "node_modules" / PACKAGE
    return package if (package / "package.json").is_file() else None


def _validator_package():
    """The gltf-validator package folder; skips the test when it cannot be found nor installed."""
    if shutil.which("node") is None:
        pytest.skip("node is not installed (the glTF validator runs on node)")
    override = os.environ.get("BAKER_GLTF_VALIDATOR_DIR")
    for prefix in ([Path(override)] if override else []) + [CACHE]:
        if package := _installed(prefix):
            return package
    npm = shutil.which("npm")
    if npm is None:
        pytest.skip(f"npm is not installed, so {PACKAGE} cannot be installed into {CACHE}")
    CACHE.mkdir(parents=True, exist_ok=True)
    try:
        run = subprocess.run([npm, "install", "--no-audit", "--no-fund", "--prefix", str(CACHE), PACKAGE],
                             capture_output=True, text=True, timeout=300)
    except subprocess.TimeoutExpired:
        pytest.skip(f"npm install {PACKAGE} into {CACHE} timed out after 300 s")
    if run.returncode != 0 or not _installed(CACHE):
        pytest.skip(f"npm install {PACKAGE} into {CACHE} failed (exit {run.returncode}): {run.stderr.strip()[:400]}")
    return _installed(CACHE)


def _errors(report):
    return [m for m in report["issues"]["messages"] if m["severity"] == 0]


def _print_issues(name, report):
    """Print the report's warnings, infos and hints (pytest shows them with -s or on failure)."""
    for message in report["issues"]["messages"]:
        if message["severity"] > 0:
            print(f"{name}: {SEVERITY[message['severity']]} {message['code']} at {message.get('pointer', '')}: "
                  f"{message['message']}")


def _repack(src, dst, edit):
    """Copy a GLB with edit(document) applied to its JSON chunk (the BIN chunk is kept as is)."""
    data = Path(src).read_bytes()
    json_length, = struct.unpack_from("<I", data, 12)
    document = json.loads(data[20:20 + json_length])
    edit(document)
    json_bytes = json.dumps(document).encode()
    json_bytes += b" " * (-len(json_bytes) % 4)
    rest = data[20 + json_length:]
    Path(dst).write_bytes(struct.pack("<4sII", b"glTF", 2, 20 + len(json_bytes) + len(rest))
                          + struct.pack("<I4s", len(json_bytes), b"JSON") + json_bytes + rest)
    return Path(dst)


# ----------------------------------------------------------------------------------------------
# the GLBs

def _rotation(axis, degrees):
    """Rotation matrix (3, 3) about a unit axis (Rodrigues)."""
    x, y, z = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -z, y], [z, 0, -x], [-y, x, 0]])
    a = np.radians(degrees)
    return np.eye(3) + np.sin(a) * k + (1 - np.cos(a)) * k @ k


def scene_inputs(folder):
    """Two objects and an atlas PNG: 'rock' (rotated, translated, scaled (1, 2, 0.5), with its own UVs)
    in the atlas's left half, 'floor' (identity, no uv0) in its right half."""
    rock, floor = grid(4, sines), grid(3, x0=1.0, x1=2.0, up_normals=True)
    matrix = np.eye(4)
    matrix[:3, :3] = _rotation([1.0, 2.0, 3.0], 40.0) @ np.diag([1.0, 2.0, 0.5])
    matrix[:3, 3] = [0.5, -1.25, 3.0]
    texture = folder / "lightmap.png"
    rows, cols = np.mgrid[0:8, 0:16] / 15.0
    write_image(texture, np.stack([cols, rows, np.full_like(rows, 0.5)], -1), fmt="png8")
    objects = [
        dict(name="rock", matrix=matrix, positions=rock["positions"], faces=rock["faces"], normals=rock["normals"],
             uv0=rock["uv"], uv1=rock["uv"] * [0.5, 1.0]),
        dict(name="floor", matrix=np.eye(4), positions=floor["positions"], faces=floor["faces"],
             normals=floor["normals"], uv0=None, uv1=floor["uv"] * [0.5, 1.0] + [0.5, 0.0]),
    ]
    return objects, texture


@pytest.fixture(scope="module")
def glbs(tmp_path_factory):
    """{name: path}: write_glb's mesh with a normal map, the two-object scene, and the scene with
    TEXCOORD_0 removed from 'floor' (invalid: TEXCOORD_n must start at 0), to show errors are seen."""
    folder = tmp_path_factory.mktemp("glb")
    mesh = grid(6, sines)
    normal_png = folder / "normal.png"
    write_image(normal_png, np.full((8, 8, 3), [0.5, 0.5, 1.0]), fmt="png8")
    write_glb(folder / "mesh.glb", **mesh, textures={"normalTexture": normal_png}, name="grid")
    objects, texture = scene_inputs(folder)
    write_scene_glb(folder / "scene.glb", objects, texture=texture)

    def drop_floor_texcoord_0(document):
        del document["meshes"][1]["primitives"][0]["attributes"]["TEXCOORD_0"]

    broken = _repack(folder / "scene.glb", folder / "broken.glb", drop_floor_texcoord_0)
    return {"mesh": folder / "mesh.glb", "scene": folder / "scene.glb", "broken": broken,
            "lightmap": _lightmap_scene(folder), "baked": _packed_bake(folder), "objects": objects, "texture": texture}


def _packed_bake(folder):
    """mesh.glb of a small bake job: its 16-bit normal map embedded as an 8-bit dithered PNG, and an
    ORM pack (r = AO, g, b constants) as both occlusion and metallicRoughness texture."""
    from baker.config import Config
    from baker.pipeline import run_job
    from fixtures import write_obj

    low, high = grid(4), grid(16, sines)
    write_obj(folder / "low.obj", low["positions"], low["faces"], low["uv"])
    write_obj(folder / "high.obj", high["positions"], high["faces"], high["uv"])
    job = Config.model_validate({"jobs": [{
        "name": "baked", "type": "bake", "low": "low.obj", "high": "high.obj", "size": 32, "supersample": 1,
        "maps": {"normal": {}, "ao": {"samples": 4}}, "pack": {"orm": {"r": "ao", "g": 0.6, "b": 0.0}}}]}).jobs[0]
    run_job(job, base_dir=folder, out_dir=folder / "baked")
    return folder / "baked" / "mesh.glb"


def _lightmap_scene(folder):
    """scene.glb of a small light-map job: a grid and a rotated, scaled copy of it, one textured."""
    from baker.config import Config
    from baker.pipeline import run_job
    from fixtures import write_obj

    mesh = grid(4)
    write_obj(folder / "grid.obj", mesh["positions"], mesh["faces"], mesh["uv"])
    write_image(folder / "albedo.png", np.full((4, 4, 3), 0.5), fmt="png8")
    job = Config.model_validate({"jobs": [{
        "name": "lm", "type": "lightmap", "size": 32, "samples": 4, "light_samples": 2,
        "objects": [{"mesh": "grid.obj", "albedo": "albedo.png"},
                    {"mesh": "grid.obj", "translate": [0, 0, 0.5], "rotate": [90, 0, 30], "scale": [1, 2, 1]}],
        "lights": [{"type": "sun", "direction": [0, 0, -1]}], "sky": {"color": [0.1, 0.1, 0.1]}}]}).jobs[0]
    run_job(job, base_dir=folder, out_dir=folder / "lm")
    return folder / "lm" / "scene.glb"


@pytest.fixture(scope="module")
def reports(glbs):
    """{name: the validator's report} for the three GLBs, from one node run."""
    package = _validator_package()
    names = ["mesh", "scene", "broken", "lightmap", "baked"]
    script = glbs["mesh"].with_name("validate.js")
    script.write_text(SCRIPT)
    run = subprocess.run(["node", str(script), str(package)] + [str(glbs[n]) for n in names],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, f"the glTF validator failed (exit {run.returncode}): {run.stderr}"
    lines = run.stdout.splitlines()
    assert len(lines) == len(names), run.stdout
    return dict(zip(names, map(json.loads, lines)))


# ----------------------------------------------------------------------------------------------
# the tests

@pytest.mark.parametrize("name", ["mesh", "scene", "lightmap", "baked"])
def test_validator_finds_no_errors(reports, name):
    report = reports[name]
    _print_issues(name, report)
    assert report["issues"]["numErrors"] == 0, json.dumps(_errors(report), indent=1)
    # the validator read the whole file: every mesh, and the embedded PNGs decoded
    info = report["info"]
    assert info["drawCallCount"] == {"mesh": 1, "scene": 2, "lightmap": 2, "baked": 1}[name]
    images = [r for r in info["resources"] if r["pointer"].startswith("/images/")]
    assert len(images) == {"baked": 2}.get(name, 1)
    assert all(i["mimeType"] == "image/png" and i["image"]["width"] > 0 for i in images)
    if name == "baked":  # both 8-bit (the dithered normal map, the ORM pack), the ORM texture used twice
        assert [i["image"]["bits"] for i in images] == [8, 8], images
        codes = {m["code"] for m in report["issues"]["messages"]}
        assert "IMAGE_FEATURES_UNSUPPORTED" not in codes, codes  # no PNG colour chunks inside the GLB


def test_validator_reports_errors(reports):
    """The harness sees errors: a primitive with TEXCOORD_1 but no TEXCOORD_0 (why write_scene_glb
    gives an object without uv0 TEXCOORD_0 = its atlas UVs)."""
    codes = {m["code"] for m in _errors(reports["broken"])}
    assert reports["broken"]["issues"]["numErrors"] > 0
    assert "MESH_PRIMITIVE_INDEXED_SEMANTIC_CONTINUITY" in codes, codes


def test_scene_reads_back_as_written(glbs):
    objects, texture = glbs["objects"], glbs["texture"]
    gltf = pygltflib.GLTF2().load(str(glbs["scene"]))
    assert "KHR_materials_unlit" in gltf.extensionsUsed and not gltf.extensionsRequired
    assert gltf.scenes[gltf.scene].nodes == [0, 1]
    # the PNG is embedded once, byte for byte
    assert len(gltf.images) == 1 and len(gltf.textures) == 1
    view = gltf.bufferViews[gltf.images[0].bufferView]
    assert gltf.binary_blob()[view.byteOffset:view.byteOffset + view.byteLength] == texture.read_bytes()

    for index, obj in enumerate(objects):
        node = gltf.nodes[index]
        assert node.name == obj["name"] and node.mesh == index
        if obj["name"] == "rock":  # glTF's column-major matrix is the row-major input transposed
            np.testing.assert_array_equal(node.matrix, obj["matrix"].T.ravel())
            column_major = np.asarray(node.matrix).reshape(4, 4).T
            world = column_major @ np.append(obj["positions"][5], 1.0)
            np.testing.assert_allclose(world, obj["matrix"] @ np.append(obj["positions"][5], 1.0))
        else:  # identity: no matrix written
            assert node.matrix is None and node.translation is None

        _, raw = read_primitive(glbs["scene"], mesh=index)
        np.testing.assert_allclose(raw["POSITION"], obj["positions"], atol=1e-6)
        np.testing.assert_allclose(raw["NORMAL"], obj["normals"], atol=1e-6)
        np.testing.assert_array_equal(raw["indices"], obj["faces"])
        np.testing.assert_allclose(raw["TEXCOORD_1"], flip_v(obj["uv1"]), atol=1e-7)
        primitive = gltf.meshes[index].primitives[0]
        position = gltf.accessors[primitive.attributes.POSITION]
        np.testing.assert_allclose(position.min, raw["POSITION"].min(axis=0))
        np.testing.assert_allclose(position.max, raw["POSITION"].max(axis=0))
        if obj["uv0"] is not None:
            np.testing.assert_allclose(raw["TEXCOORD_0"], flip_v(obj["uv0"]), atol=1e-7)
        else:  # TEXCOORD_0 must exist once TEXCOORD_1 does: the atlas UVs' own accessor
            assert primitive.attributes.TEXCOORD_0 == primitive.attributes.TEXCOORD_1
        assert gltf.accessors[primitive.indices].componentType == pygltflib.UNSIGNED_INT

        material = gltf.materials[primitive.material]
        assert material.name == obj["name"]
        assert material.pbrMetallicRoughness.baseColorTexture.index == 0
        assert material.pbrMetallicRoughness.baseColorTexture.texCoord == 1
        assert material.extensions == {"KHR_materials_unlit": {}}
    assert len({gltf.meshes[i].primitives[0].material for i in range(len(objects))}) == len(objects)
