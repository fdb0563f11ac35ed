"""report.html's 3D viewer (baker.io.viewer) in a real browser: headless Chromium (Debian's, as
.ci/run installs it), WebGL through ANGLE on SwiftShader, driven over the DevTools protocol.

One `baker run --verify` bakes Spot (normal, height, AO, cone maps), an environment-map job and a
tiny light map; the tests open its report.html as a file (no server) and check that the viewers
load without a console error and draw, that three.js's rendering of the normal map (MeshNormalMaterial
through GLTFLoader's tangents) from baker's re-render camera matches baker's own re-render, and that
a green-flipped normal map does not.
"""

import base64
import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.ndimage import binary_erosion

from baker.bakes.normal import rerender_frame
from baker.envmap.projections import equirect_dir_to_uv
from baker.io.gltf import read_glb, write_glb
from baker.io.images import read_image, write_image
from baker.io.mesh import load_meshes
from baker.io.viewer import three_equirect, write_viewer_data
from fixtures import HDRI, ROOT, SAMPLES, Chromium

SPOT = {"name": "spot", "type": "bake", "low": str(SAMPLES / "spot" / "spot_triangulated.obj"),
        "high": str(SAMPLES / "spot" / "spot_highres_remesh.obj"), "size": 256,
        "ray": {"front": "4%", "back": "4%"},
        "maps": {"normal": {"high_normals": "smooth"}, "height": {}, "ao": {"samples": 8}, "cone": {}}}
SKY = {"name": "sky", "type": "envmap", "source": str(HDRI / "rooitou_park_1k.hdr"), "equirect": {"width": 128}}
COURT = {"name": "court", "type": "lightmap", "size": 32, "samples": 4, "light_samples": 1, "bounces": 0,
         "objects": [{"mesh": str(SAMPLES / "ground" / "ground_plane.obj")}],
         "lights": [{"type": "sun", "direction": [-0.4, -0.8, -0.45], "irradiance": 3.0}]}
VIEW = "pz"  # the re-render camera compared: looks along -Z, the way Spot faces
# Budgets of the comparison, in degrees between the decoded normals, over the pixels inside both
# silhouettes (3 x 3 erosion): measured 0.63 mean / 2.6 p95 at 192 px with this 256² map, where the
# difference is the browser's 8-bit decode of the 16-bit PNG and the GPU's mip level (baker's
# re-render reads level 0 bilinearly); with the green channel flipped: 11.8 mean / 55 p95.
MATCH_MEAN_DEG, MATCH_P95_DEG = 2.0, 8.0
SILHOUETTE_FRACTION = 0.01  # pixels on the mesh in one image and not in the other, of those on it in either


def _chromium():
    executable = shutil.which("chromium") or shutil.which("chromium-browser")
    if executable is None:
        pytest.skip("Debian's chromium is not installed (.ci/run installs it)")
    return executable


@pytest.fixture(scope="module")
def baked(tmp_path_factory):
    """The output folder of one `baker run --verify` of Spot, the sky and the light map."""
    folder = tmp_path_factory.mktemp("viewer")
    config = folder / "viewer.yaml"
    config.write_text(json.dumps({"output": "out", "jobs": [SPOT, SKY, COURT]}))  # JSON is YAML
    result = subprocess.run([sys.executable, "-m", "baker.cli", "run", str(config), "--verify", "--quiet"],
                            capture_output=True, text=True, timeout=900)
    out = folder / "out"
    for job in ("spot", "sky", "court"):  # a budget may fail at these small sizes; the bakes must not
        assert json.loads((out / job / "report.json").read_text())["status"] == "ok", result.stderr
    return out


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    chromium = Chromium(_chromium(), tmp_path_factory.mktemp("profile"))
    yield chromium
    chromium.close()


def _open(browser, url, width=1000, height=900):
    browser.events.clear()
    return browser.page(url, width, height)


def test_report_inlines_three_once_and_embeds_each_glb_unchanged(baked):
    page = (baked / "report.html").read_text()
    assert page.count("three.js 0.187.0 (npm three@0.187.0") == 1  # the bundle once, not per job
    assert page.count("window.bakerViewer = {") == 1
    assert "<script type=\"module\"" not in page and "import(" not in page  # no ES modules from file://
    assert set(re.findall(r"class='baker-viewer' data-job='(\w+)'", page)) == {"spot", "court"}
    for job, glb in (("spot", "mesh.glb"), ("court", "scene.glb")):
        data = _viewer_data(baked / job / "viewer.js")
        assert base64.b64decode(data["models"][0]["glb"]) == (baked / job / glb).read_bytes()
    spot = _viewer_data(baked / "spot" / "viewer.js")
    assert spot["relief"]["kind"] == "cone" and spot["relief"]["depth"] > 0  # the cone map serves both methods
    environment = _viewer_data(baked / "sky" / "viewer.js")["environment"]
    assert (environment["width"], environment["height"]) == (256, 128)
    assert len(base64.b64decode(environment["rgba16f"])) == 256 * 128 * 4 * 2


def _viewer_data(path):
    """The data a job's viewer.js registers (its second line: bakerViewer.register(name, data);)."""
    line = path.read_text().splitlines()[1]
    return json.loads(line[line.index(", ") + 2:line.rindex(");")])


def test_viewer_data_is_kept_while_up_to_date_and_remade_after_a_bake(baked, tmp_path):
    out = tmp_path / "out"
    shutil.copytree(baked / "spot", out / "spot")
    report = json.loads((out / "spot" / "report.json").read_text())
    first = write_viewer_data(out / "spot", "spot", report)
    stamp = (out / "spot" / "viewer.js").stat().st_mtime_ns
    assert write_viewer_data(out / "spot", "spot", report) == first  # read back from its first line
    assert (out / "spot" / "viewer.js").stat().st_mtime_ns == stamp
    os.utime(out / "spot" / "mesh.glb", ns=(stamp + 10**9, stamp + 10**9))  # a newer GLB: remade
    assert write_viewer_data(out / "spot", "spot", report) == first
    assert (out / "spot" / "viewer.js").stat().st_mtime_ns > stamp


def test_environment_reaches_three_in_its_equirect_layout():
    """three.js reads an equirect DataTexture at u = atan2(z, x) / 2 pi + 1/2, v = asin(y) / pi + 1/2
    with data row 0 at v = 0 (three's common.glsl equirectUv, flipY false): at each of its texel
    centres the converted image holds baker's texel for that direction (baker.envmap.projections)."""
    height, width = 16, 32
    pixels = np.random.default_rng(3).random((height, width, 3)).astype(np.float32)
    converted = three_equirect(pixels)
    rgba = np.frombuffer(base64.b64decode(converted["rgba16f"]), "<f2").reshape(height, width, 4)
    i, j = np.meshgrid(np.arange(height), np.arange(width), indexing="ij")
    phi, latitude = ((j + 0.5) / width - 0.5) * 2 * np.pi, ((i + 0.5) / height - 0.5) * np.pi
    directions = np.stack([np.cos(phi) * np.cos(latitude), np.sin(latitude), np.sin(phi) * np.cos(latitude)], -1)
    u, v = equirect_dir_to_uv(directions)
    expected = pixels[np.floor(v * height).astype(int), np.floor(u * width).astype(int) % width]
    np.testing.assert_allclose(rgba[..., :3], expected, rtol=1e-3)  # half floats
    assert (rgba[..., 3] == 1).all()


def test_vendored_three_matches_its_recorded_hashes():
    sums = dict(reversed(line.split()) for line in (ROOT / "tools" / "three" / "SHA256SUMS").read_text().splitlines())
    for name, digest in sums.items():
        assert hashlib.sha256((ROOT / "baker" / "io" / "viewer_assets" / name).read_bytes()).hexdigest() == digest
    lock = json.loads((ROOT / "tools" / "three" / "package-lock.json").read_text())
    assert lock["packages"]["node_modules/three"]["version"] == "0.187.0"
    assert lock["packages"]["node_modules/three"]["integrity"].startswith("sha512-")


def test_vendored_three_rebuilds_byte_for_byte_from_npm():
    """tools/three/vendor.sh --check: npm ci of the pinned three and esbuild, the bundle rebuilt and
    compared with the committed one (needs npm and the npm registry, as the glTF validator test)."""
    if shutil.which("npm") is None:
        pytest.skip("npm is not installed (.ci/run installs it)")
    result = subprocess.run(["bash", str(ROOT / "tools" / "three" / "vendor.sh"), "--check"],
                            capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "rebuild byte for byte" in result.stdout


def test_viewers_load_without_console_errors_and_draw(baked, browser):
    session = _open(browser, (baked / "report.html").as_uri())
    assert browser.evaluate(session, "typeof THREE.GLTFLoader + ' ' + THREE.REVISION") == "function 187"
    for job in ("spot", "court"):
        rect = browser.evaluate(session, f"""bakerViewer.open({json.dumps(job)}).then((v) => {{
            const r = v.renderer.domElement.getBoundingClientRect();
            return {{x: r.left + scrollX, y: r.top + scrollY, width: r.width, height: r.height, meshes: v.meshes.length}}; }})""")
        assert rect["meshes"] >= 1 and rect["width"] > 300
        # every toggle and relief method, each drawn once
        for state in ({"normalMap": False}, {"ao": False}, {"tbn": True}, {"checker": True}, {"wireframe": True},
                      {"shading": "normals"}, {"relief": 1, "steps": 16}, {"relief": 2, "steps": 64},
                      {"shading": "lit", "relief": 0, "tbn": False, "checker": False, "wireframe": False,
                       "normalMap": True, "ao": True, "azimuth": 200, "elevation": 10}):
            browser.evaluate(session, f"bakerViewer.open({json.dumps(job)}).then((v) => {{ Object.assign(v.state, "
                                      f"{json.dumps(state)}); v.apply(); return true; }})")
        assert _model_share(browser, session, job) > 0.02, f"{job}: the canvas is blank"
    assert browser.problems() == []


def test_viewer_without_an_environment_job_lights_with_a_neutral_sky(baked, browser, tmp_path):
    from baker.io.html import write_html_report

    shutil.copytree(baked / "spot", tmp_path / "spot")
    write_html_report(tmp_path, [{"job": "spot", "report": json.loads((tmp_path / "spot" / "report.json").read_text()),
                                  "verify": None}])
    assert "neutral lighting" in (tmp_path / "report.html").read_text()
    session = _open(browser, f"{(tmp_path / 'report.html').as_uri()}#view=spot")
    assert browser.evaluate(session, "bakerViewer.ready") is True
    assert _model_share(browser, session, "spot") > 0.02
    assert browser.problems() == []


def _model_share(browser, session, job):
    """The share of the job's canvas the model covers: pixels not black with the background off
    (Spot from the default camera: 13%)."""
    rect = browser.evaluate(session, f"""bakerViewer.open({json.dumps(job)}).then((v) => {{
        v.state.background = false; v.apply();
        const r = v.renderer.domElement.getBoundingClientRect();
        return {{x: r.left + scrollX, y: r.top + scrollY, width: r.width, height: r.height}}; }})""")
    pixels = browser.screenshot(session, round(rect["x"]), round(rect["y"]), int(rect["width"]), int(rect["height"]))
    return float((pixels.max(axis=-1) > 0.05).mean())


def _fixed_view(browser, report, center, radius, size, extra=""):
    hash_ = (f"view=spot&camera={VIEW}&center={','.join(repr(float(c)) for c in center)}&radius={float(radius)!r}"
             f"&size={size}&shading=normals{extra}")
    session = _open(browser, f"{report.as_uri()}#{hash_}")
    assert browser.evaluate(session, "bakerViewer.ready") is True
    return browser.screenshot(session, 0, 0, size, size)


def _angles(reference, shot):
    """Degrees between the normals two (R, R, 3) images encode as (n + 1) / 2, over the pixels inside
    both silhouettes; and the share of on-mesh pixels that only one of them covers."""
    on_reference, on_shot = reference.sum(-1) > 0.02, shot.sum(-1) > 0.02
    inside = binary_erosion(on_reference, np.ones((3, 3))) & binary_erosion(on_shot, np.ones((3, 3)))

    def decode(image):
        n = image[inside].astype(np.float64) * 2.0 - 1.0
        return n / np.linalg.norm(n, axis=1, keepdims=True)

    angles = np.degrees(np.arccos(np.clip((decode(reference) * decode(shot)).sum(1), -1.0, 1.0)))
    return angles, (on_reference ^ on_shot).sum() / max((on_reference | on_shot).sum(), 1)


def test_fixed_camera_matches_bakers_rerender_and_flipped_green_does_not(baked, browser, tmp_path):
    # baker's own re-render of the view (verify's normal check), and the frame of its cameras
    reference = read_image(baked / "spot" / "verify" / f"normal_{VIEW}_low.png")[..., :3]
    size = reference.shape[0]
    low = read_glb(baked / "spot" / "mesh.glb")
    center, radius = rerender_frame(low["positions"], load_meshes([SPOT["high"]]).positions)

    shot = _fixed_view(browser, baked / "report.html", center, radius, size)
    angles, silhouette = _angles(reference, shot)
    assert len(angles) > 0.1 * size * size and silhouette < SILHOUETTE_FRACTION
    assert angles.mean() < MATCH_MEAN_DEG and np.percentile(angles, 95) < MATCH_P95_DEG, (angles.mean(), np.percentile(angles, 95))

    # the same report with the GLB's normal map green-flipped (a DirectX map in a glTF file)
    flipped = tmp_path / "out"
    shutil.copytree(baked, flipped)
    normal = read_image(baked / "spot" / "normal.png")
    normal[..., 1] = 1.0 - normal[..., 1]
    write_image(tmp_path / "flipped.png", normal, fmt="png16")
    write_glb(flipped / "spot" / "mesh.glb", positions=low["positions"], faces=low["faces"], normals=low["normals"],
              uv=low["uv"], tangents=low["tangents"],
              textures={"normalTexture": tmp_path / "flipped.png",
                        "occlusionTexture": baked / "spot" / "ao.png"})
    from baker.io.html import write_html_report
    entries = [{"job": job, "report": json.loads((flipped / job / "report.json").read_text()), "verify": None}
               for job in ("spot", "sky", "court")]
    write_html_report(flipped, entries)
    wrong, _ = _angles(reference, _fixed_view(browser, flipped / "report.html", center, radius, size))
    assert wrong.mean() > 2 * MATCH_MEAN_DEG and np.percentile(wrong, 95) > MATCH_P95_DEG, (wrong.mean(), np.percentile(wrong, 95))
    assert browser.problems() == []


def test_relief_methods_find_the_same_surface(baked, browser):
    """Parallax occlusion and cone stepping march the same depth field by different rules; with
    enough steps both find the same first hit, so the UV checker they shift agrees, and differs
    from the unshifted one."""
    session = _open(browser, (baked / "report.html").as_uri())
    rect = browser.evaluate(session, """bakerViewer.open('spot').then((v) => {
        const r = v.renderer.domElement.getBoundingClientRect(); return {x: r.left + scrollX, y: r.top + scrollY}; })""")
    images = {}
    for name, state in (("off", {"relief": 0}), ("pom", {"relief": 1, "steps": 128}),
                        ("cone", {"relief": 2, "steps": 128})):
        state.update(checker=True, background=False, normalMap=False)
        browser.evaluate(session, f"bakerViewer.open('spot').then((v) => {{ Object.assign(v.state, {json.dumps(state)}); "
                                  "v.apply(); return true; })")
        images[name] = browser.screenshot(session, round(rect["x"]), round(rect["y"]), 600, 500)
    shifted = np.abs(images["pom"] - images["off"]).mean()
    agree = np.abs(images["pom"] - images["cone"]).mean()
    assert shifted > 0.005 and agree < 0.05 * shifted, (shifted, agree)  # measured 0.020 and 3e-5
    assert browser.problems() == []


def test_baker_view_prints_the_report_url(baked, tmp_path):
    view = [sys.executable, "-m", "baker.cli", "view"]
    result = subprocess.run([*view, str(baked), "--job", "spot", "--print"], capture_output=True, text=True)
    assert result.returncode == 0 and result.stdout.strip() == (baked / "report.html").resolve().as_uri() + "#view=spot"
    result = subprocess.run([*view, str(tmp_path), "--print"], capture_output=True, text=True)
    assert result.returncode == 2 and "no report.html" in result.stderr
    result = subprocess.run([*view, str(baked), "--job", "nothing", "--print"], capture_output=True, text=True)
    assert result.returncode == 2 and "no 3D viewer data" in result.stderr
