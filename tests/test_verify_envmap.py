"""Verify on envmap jobs: a correct job passes; a seam, a firefly, lost energy or negative irradiance fail."""

import json
import shutil
from pathlib import Path

import pytest

from baker.config import Config
from baker.io.images import read_image, write_image
from baker.pipeline import run_job, verify_job
from fixtures import DATA

JOB = {"name": "sky", "type": "envmap", "source": str(DATA / "hdri" / "potsdamer_platz_1k.hdr"),
       "specular": {"size": 32, "layout": "faces"}, "irradiance": {"size": 8, "layout": "faces", "sphere_size": 0}}


@pytest.fixture(scope="module")
def baked(tmp_path_factory):
    job = Config.model_validate({"jobs": [JOB]}).jobs[0]
    out = tmp_path_factory.mktemp("env") / "sky"
    run_job(job, base_dir=Path("/"), out_dir=out)
    return job, out


def broken(baked, tmp_path, path, change):
    job, out = baked
    shutil.copytree(out, tmp_path / "sky")
    pixels = read_image(tmp_path / "sky" / path)
    write_image(tmp_path / "sky" / path, change(pixels), fmt="exr32")
    result = verify_job(job, base_dir=Path("/"), out_dir=tmp_path / "sky")
    return {c["metric"] for c in result["checks"] if not c["passed"]}


def test_correct_envmap_passes(baked, tmp_path):
    job, out = baked
    shutil.copytree(out, tmp_path / "sky")
    result = verify_job(job, base_dir=Path("/"), out_dir=tmp_path / "sky")
    assert result["passed"], [(c["metric"], c["value"]) for c in result["checks"] if not c["passed"]]
    metrics = result["metrics"]["envmap"]
    assert metrics["white_furnace"] <= 0.005 and metrics["edge_ratio"] < 2.0


def test_a_seam_fails(baked, tmp_path):
    """Mip 1's +X face mirrored left-right: its edges no longer meet their neighbours."""
    assert "edge_ratio" in broken(baked, tmp_path, "specular/m1_px.exr", lambda p: p[:, ::-1] * 1.0)


def test_a_firefly_fails(baked, tmp_path):
    def spike(pixels):
        pixels = pixels.copy()
        pixels[4, 5] *= 50.0
        return pixels
    assert "fireflies" in broken(baked, tmp_path, "specular/m2_pz.exr", spike)


def test_lost_energy_fails(baked, tmp_path):
    assert "energy_error" in broken(baked, tmp_path, "specular/m3_py.exr", lambda p: p * 0.7)


def test_negative_irradiance_fails(baked, tmp_path):
    assert "irradiance_negative_fraction" in broken(baked, tmp_path, "irradiance/ny.exr", lambda p: p - 2.0 * p.max())


def test_a_cube_missing_from_the_outputs_is_a_verify_error_naming_it(baked, tmp_path):
    """report.json lists no irradiance faces: verify fails with an error naming the cube, not a crash."""
    job, out = baked
    shutil.copytree(out, tmp_path / "sky")
    report_path = tmp_path / "sky" / "report.json"
    report = json.loads(report_path.read_text())
    report["outputs"]["irradiance"] = [f for f in report["outputs"]["irradiance"] if not f.endswith("px.exr")]
    report_path.write_text(json.dumps(report))
    result = verify_job(job, base_dir=Path("/"), out_dir=tmp_path / "sky")
    assert not result["passed"]
    assert any("no cube faces or cross for 'irradiance/'" in error for error in result["errors"]), result["errors"]
