"""The report's interactive 3D viewer: per job, its GLB (a bake job's mesh.glb, a light-map job's
scene.glb) loaded by three.js's GLTFLoader, with orbit controls, a directional light, the run's
environment map as image-based lighting, and debug views (normal map and AO on/off, T/B/N, UV
checker, wireframe, parallax occlusion and cone stepping from a height or cone map).

report.html must work as a file (file://, no server), where Chromium refuses ES-module imports,
fetch() and XHR. So:
- the page script (``viewer_script``: three.js bundled as one classic script, then viewer.js) is
  inlined once into report.html, whatever the number of jobs;
- each job's data is a classic script beside its outputs, ``<job>/viewer.js``, which the page adds
  with a <script> element when the job's viewer is opened; it calls ``bakerViewer.register(name,
  data)`` with the GLB bytes (base64, exactly the file's), the relief map and the environment.

The three.js bundle is vendored (baker/io/viewer_assets/three.min.js, three.LICENSE), rebuilt byte for
byte from the npm version pinned in tools/three/ by tools/three/vendor.sh.
"""

import base64
import json
from pathlib import Path

import numpy as np

from baker.errors import BakerError
from baker.io.files import write_bytes_atomic
from baker.io.images import read_metadata

ASSETS = Path(__file__).with_name("viewer_assets")
DATA_FILE = "viewer.js"  # in each job folder
GLB_OUTPUT = "mesh"      # the output key of a job's GLB (bake: mesh.glb, lightmap: scene.glb)


def viewer_script() -> str:
    """The page's script: three.js (global THREE) and the viewer (global bakerViewer), for an inline
    <script> element (which the text must not close early)."""
    script = "\n".join((ASSETS / name).read_text() for name in ("three.min.js", "viewer.js"))
    if "</script" in script.lower():
        raise BakerError(f"{ASSETS}: the viewer's script contains '</script' and cannot be inlined")
    return script


def write_viewer_data(job_dir, name, report) -> dict | None:
    """Write ``<job_dir>/viewer.js`` for a successful job with a GLB or an environment (kept when it
    is newer than every file it is made of), and return what the page needs to know of it: {data
    (its path relative to the report), models (GLB files), relief (kind or None), environment
    (bool)}; None when the job has nothing to show."""
    job_dir = Path(job_dir)
    path = job_dir / DATA_FILE
    sources = [job_dir / file for file in _sources(report)] + [job_dir / "report.json"]
    existing = [source for source in sources if source.is_file()]
    summary = None
    if path.is_file() and existing and path.stat().st_mtime_ns >= max(s.stat().st_mtime_ns for s in existing):
        with path.open() as file:  # up to date: its first line is the description
            try:
                summary = json.loads(file.readline().removeprefix("// "))
            except ValueError:  # not one this baker wrote: made again
                summary = None
    if summary is None:
        data = _viewer_data(job_dir, report)
        if not data:
            path.unlink(missing_ok=True)
            return None
        summary = {"models": [m["file"] for m in data.get("models", [])],
                   "relief": data.get("relief", {}).get("kind"), "environment": "environment" in data}
        script = (f"// {json.dumps(summary)}\n"
                  f"bakerViewer.register({json.dumps(name)}, {json.dumps(data, separators=(',', ':'))});\n")
        write_bytes_atomic(path, script.encode())
    return {"data": f"{name}/{DATA_FILE}", **summary}


def _sources(report):
    """The output files a job's viewer data is made of: every output file (the GLB, the relief maps,
    the environment's images)."""
    found, stack = [], [report.get("outputs", {})]
    while stack:
        value = stack.pop()
        if isinstance(value, dict):
            stack += value.values()
        elif isinstance(value, list):
            stack += value
        elif isinstance(value, str):
            found.append(value)
    return found


def _viewer_data(job_dir, report):
    """{models: [{file, glb (base64)}], relief: {...}, environment: {...}}, the keys the job has."""
    from baker.bakes import MAP_TYPES  # the tables: imported here, off `baker --help`'s path
    from baker.jobs import JOB_TYPES

    outputs, data = report.get("outputs", {}), {}
    glb = outputs.get(GLB_OUTPUT)
    if isinstance(glb, str) and glb.endswith(".glb") and (job_dir / glb).is_file():
        data["models"] = [{"file": glb, "glb": _base64((job_dir / glb).read_bytes())}]
        reliefs = {MAP_TYPES[key].relief: file for key, file in outputs.items()
                   if key in MAP_TYPES and MAP_TYPES[key].relief and isinstance(file, str) and file.endswith(".png")}
        for kind in ("cone", "height"):  # a cone map holds the depth too, so it serves both methods
            if kind in reliefs and (job_dir / reliefs[kind]).is_file():
                data["relief"] = _relief(job_dir, reliefs[kind], kind, glb)
                break
    job_type = JOB_TYPES.get(report.get("type"))
    if job_type is not None and job_type.environment is not None:
        pixels = job_type.environment(job_dir, report)
        if pixels is not None:
            data["environment"] = three_equirect(pixels)
    return data


def _relief(job_dir, file, kind, glb):
    """The relief map for parallax occlusion / cone stepping: the PNG, which channel is depth, its
    depth in mesh units, and the mesh's scale (mesh units per uv unit) to turn it into uv units."""
    from baker.io.gltf import read_glb

    metadata = read_metadata(job_dir / file)
    try:
        depth = float(metadata["baker:height_max"]) - float(metadata["baker:height_min"])
    except (KeyError, ValueError) as exc:
        raise BakerError(f"{job_dir / file}: no baker:height_min / baker:height_max metadata: "
                         "the viewer cannot scale its relief") from exc
    return {"kind": kind, "file": file, "png": _base64((job_dir / file).read_bytes()),
            "cone": metadata.get("baker:kind") if kind == "cone" else None,
            "depth": depth, "mesh_per_uv": mesh_per_uv(read_glb(job_dir / glb))}


def mesh_per_uv(mesh) -> float:
    """sqrt(surface area / UV area): mesh units per uv unit, the scale that turns a relief depth in
    mesh units into the uv units a parallax shader steps in. mesh : baker.io.gltf.read_glb dict."""
    corners = mesh["positions"][mesh["faces"]]
    area = 0.5 * np.linalg.norm(np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]), axis=1).sum()
    uv = mesh["uv"][mesh["faces"]]
    e1, e2 = uv[:, 1] - uv[:, 0], uv[:, 2] - uv[:, 0]
    uv_area = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]).sum()
    return float(np.sqrt(area / max(uv_area, 1e-300)))


def three_equirect(pixels):
    """baker's equirect (H, W, 3) (row 0 the zenith, u = (pi + atan2(x, z)) / 2 pi) as three.js reads
    a DataTexture with EquirectangularReflectionMapping (data row 0 the nadir, u = atan2(z, x) / 2 pi
    + 1/2): rows reversed; column j of three's reads baker's u_b = 5/4 - u_t, i.e. column
    (5W/4 - 1 - j) mod W (exact for W a multiple of 4). Returned as RGBA half floats, base64."""
    height, width = pixels.shape[:2]
    if width % 4:
        raise BakerError(f"viewer environment: width {width} is not a multiple of 4")
    columns = (5 * width // 4 - 1 - np.arange(width)) % width
    rgba = np.concatenate([pixels[::-1][:, columns, :3], np.ones((height, width, 1), np.float32)], axis=2)
    return {"width": width, "height": height, "rgba16f": _base64(rgba.astype("<f2").tobytes())}


def _base64(data: bytes) -> str:
    return base64.b64encode(data).decode("ascii")
