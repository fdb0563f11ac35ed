"""Bake-and-verify: a correct bake passes its budgets; each deliberately broken bake fails them."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from baker.config import Config
from baker.io.gltf import read_glb, write_glb
from baker.io.images import read_image, read_metadata, write_image
from baker.pipeline import run_job, verify_job
from baker.shading import sample_bilinear
from fixtures import SAMPLES

SPOT = {"name": "spot", "type": "bake", "low": str(SAMPLES / "spot" / "spot_triangulated.obj"),
        "high": str(SAMPLES / "spot" / "spot_highres_remesh.obj"), "size": 256,
        "ray": {"front": "4%", "back": "4%"}, "maps": {"normal": {"high_normals": "smooth"}}}  # as configs/spot.yaml


def bake(out_dir, **changes):
    job = Config.model_validate({"jobs": [{**SPOT, **changes}]}).jobs[0]
    run_job(job, base_dir=Path("/"), out_dir=out_dir)
    return job


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    out = tmp_path_factory.mktemp("good") / "spot"
    return bake(out), out


def copy_of(good, tmp_path):
    job, out = good
    shutil.copytree(out, tmp_path / "spot")
    return job, tmp_path / "spot"


def failed_metrics(result):
    return {check["metric"] for check in result["checks"] if not check["passed"]}


def test_correct_bake_passes(good, tmp_path):
    job, out = copy_of(good, tmp_path)
    result = verify_job(job, base_dir=Path("/"), out_dir=out)
    assert result["passed"], result["checks"]
    assert json.loads((out / "report.json").read_text())["verify"]["passed"] is True
    assert (out / result["images"]["normal"]["pz"]["error"]).is_file()


def test_flipped_green_channel_fails(good, tmp_path):
    job, out = copy_of(good, tmp_path)
    pixels = read_image(out / "normal.png")
    pixels[..., 1] = 1.0 - pixels[..., 1]
    write_image(out / "normal.png", pixels, fmt="png16", metadata=read_metadata(out / "normal.png"))
    result = verify_job(job, base_dir=Path("/"), out_dir=out)
    assert not result["passed"] and {"rerender_mean_deg", "rerender_p95_deg"} <= failed_metrics(result)


def test_randomised_tangents_fail(good, tmp_path):
    job, out = copy_of(good, tmp_path)
    mesh = read_glb(out / "mesh.glb")
    rng = np.random.default_rng(7)
    tangents = rng.normal(size=mesh["tangents"].shape)
    tangents[:, :3] -= (tangents[:, :3] * mesh["normals"]).sum(1, keepdims=True) * mesh["normals"]
    tangents[:, :3] /= np.linalg.norm(tangents[:, :3], axis=1, keepdims=True)
    tangents[:, 3] = np.where(tangents[:, 3] < 0, -1.0, 1.0)  # still valid glTF, just not the baked frames
    write_glb(out / "mesh.glb", positions=mesh["positions"], faces=mesh["faces"], normals=mesh["normals"],
              uv=mesh["uv"], tangents=tangents)
    result = verify_job(job, base_dir=Path("/"), out_dir=out)
    assert not result["passed"] and {"rerender_mean_deg", "seam_p95_deg"} <= failed_metrics(result)


def test_too_short_rays_fail_on_misses(tmp_path):
    job = bake(tmp_path / "spot", ray={"front": 0.002, "back": 0.002})
    result = verify_job(job, base_dir=Path("/"), out_dir=tmp_path / "spot")
    assert not result["passed"] and "miss_fraction" in failed_metrics(result)


def test_overlapping_uvs_fail(tmp_path):
    job = bake(tmp_path / "spot", uv={"method": "spherical", "projection": "asin"})
    result = verify_job(job, base_dir=Path("/"), out_dir=tmp_path / "spot")
    assert not result["passed"] and "overlap_fraction" in failed_metrics(result)


def test_truncated_file_fails_with_a_clear_error(good, tmp_path):
    job, out = copy_of(good, tmp_path)
    data = (out / "normal.png").read_bytes()
    (out / "normal.png").write_bytes(data[: len(data) // 3])
    result = verify_job(job, base_dir=Path("/"), out_dir=out)
    assert not result["passed"] and any("normal.png" in error for error in result["errors"])


def test_bilinear_sampling_hits_texel_centres_exactly():
    image = np.arange(4 * 6 * 1, dtype=float).reshape(4, 6, 1)
    rows, cols = np.meshgrid(np.arange(4), np.arange(6), indexing="ij")
    uv = np.column_stack([(cols.ravel() + 0.5) / 6, 1 - (rows.ravel() + 0.5) / 4])
    np.testing.assert_allclose(sample_bilinear(image, uv)[:, 0], image.ravel())
    # halfway between two texel centres: their mean
    np.testing.assert_allclose(sample_bilinear(image, np.array([[2.0 / 6, 1 - 0.5 / 4]]))[0, 0], 1.5)


def test_cli_verify_exit_codes_and_html_in_chromium(good, tmp_path):
    job, out = good
    output = tmp_path / "out"
    shutil.copytree(out, output / "spot")
    config = tmp_path / "bake.yaml"
    config.write_text(json.dumps({"output": "out", "jobs": [SPOT]}))  # JSON is YAML
    result = subprocess.run([sys.executable, "-m", "baker.cli", "verify", str(config)], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    assert "rerender_mean_deg" in result.stderr and (output / "report.html").is_file()

    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        pytest.skip("Debian's chromium is not installed (.ci/run installs it)")
    flags = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
             "--disable-background-networking", "--disable-component-update", "--disable-sync",
             f"--user-data-dir={tmp_path / 'profile'}"]
    url = (output / "report.html").as_uri()
    dom = subprocess.run([chromium, *flags, "--dump-dom", url], capture_output=True, text=True, timeout=120).stdout
    assert "rerender_mean_deg" in dom and "spot" in dom
    assert "<td>high_normals</td><td>smooth</td>" in dom  # the report says how the high-poly was shaded
    shot = tmp_path / "report.png"
    subprocess.run([chromium, *flags, "--window-size=1000,1400", f"--screenshot={shot}", url],
                   capture_output=True, timeout=120)
    pixels = read_image(shot)
    assert pixels.shape[:2] == (1400, 1000) and pixels[..., :3].std() > 0.05  # rendered, not a blank page

    # a budget breach makes `baker verify` exit 1
    broken = dict(SPOT, verify={"normal": {"rerender_mean_deg": 0.001}})
    config.write_text(json.dumps({"output": "out", "jobs": [broken]}))
    result = subprocess.run([sys.executable, "-m", "baker.cli", "verify", str(config)], capture_output=True, text=True)
    assert result.returncode == 1 and "normal.rerender_mean_deg" in result.stderr


@pytest.fixture(scope="module")
def all_maps(tmp_path_factory):
    out = tmp_path_factory.mktemp("all") / "spot"
    job = bake(out, size=256, maps={"normal": {}, "height": {}, "displacement": {}, "ao": {"samples": 64}})
    return job, out


def test_height_and_ao_pass_when_correct(all_maps, tmp_path):
    job, out = copy_of(all_maps, tmp_path)
    result = verify_job(job, base_dir=Path("/"), out_dir=out)
    assert result["passed"], [c for c in result["checks"] if not c["passed"]]
    assert {"height", "ao"} <= {c["map"] for c in result["checks"]}


def test_inverted_height_fails_against_the_normal_map(all_maps, tmp_path):
    job, out = copy_of(all_maps, tmp_path)
    displacement = read_image(out / "displacement.exr")
    write_image(out / "displacement.exr", -displacement, fmt="exr32")
    result = verify_job(job, base_dir=Path("/"), out_dir=out)
    assert not result["passed"] and "height_normal_median_deg" in failed_metrics(result)


def test_noisy_ao_fails_its_noise_budget(tmp_path):
    job = bake(tmp_path / "spot", size=128, maps={"ao": {"samples": 2}})
    result = verify_job(job, base_dir=Path("/"), out_dir=tmp_path / "spot")
    assert not result["passed"] and failed_metrics(result) == {"noise_rmse"}


def test_height_and_displacement_are_each_checked_on_their_own_file(all_maps, tmp_path):
    """An inverted height.png fails the height map's check while displacement.exr still passes its own."""
    job, out = copy_of(all_maps, tmp_path)
    metadata = {k: v for k, v in read_metadata(out / "height.png").items() if k.startswith("baker:")}
    write_image(out / "height.png", 1.0 - read_image(out / "height.png"), fmt="png16", metadata=metadata)
    result = verify_job(job, base_dir=Path("/"), out_dir=out)
    failed = {(c["map"], c["metric"]) for c in result["checks"] if not c["passed"]}
    assert ("height", "height_normal_median_deg") in failed
    assert not any(name == "displacement" for name, _ in failed)
