"""The envmap job: config validation, every output written with its metadata, sources, errors."""

import json
from pathlib import Path

import numpy as np
import pytest
from pydantic import ValidationError

from baker.envmap import ktx2
from baker.envmap import projections as proj
from baker.jobs.envmap import EnvmapJob, run_envmap_job
from baker.envmap.resample import EquirectMap
from baker.errors import ImageError
from baker.io.images import read_image, read_metadata, write_image
from fixtures import HDRI

SMALL = {
    "cube": {"size": 16}, "sphere": {"size": 32}, "paraboloid": {"size": 32}, "equirect": {"width": 64},
    "irradiance": {"size": 8, "sphere_size": 16}, "specular": {"size": 16, "verify_samples": 8},
    "brdf_lut": {"size": 16, "samples": 64}, "ktx2": True,
}


@pytest.fixture(scope="module")
def small_hdri(tmp_path_factory):
    """rooitou_park reduced to 128 x 64 (its box pyramid level 3; the sun stays, averaged), written as .hdr."""
    folder = tmp_path_factory.mktemp("src")
    write_image(folder / "sky.hdr", EquirectMap(read_image(HDRI / "rooitou_park_1k.hdr")).levels[3], fmt="hdr")
    return folder


def job(**fields):
    return EnvmapJob.model_validate({"name": "sky", "type": "envmap", "source": "sky.hdr", **fields})


def test_config_validation():
    with pytest.raises(ValidationError, match="extra"):
        job(cube={"size": 16, "sise": 3})
    with pytest.raises(ValidationError, match="'sh9', 'direct' or 'auto'"):
        job(irradiance={"method": "sh25"})
    with pytest.raises(ValidationError, match="only read by method: importance"):
        job(specular={"samples": 4096})
    with pytest.raises(ValidationError, match="power of two"):
        job(specular={"size": 100})
    with pytest.raises(ValidationError, match="6 paths"):
        job(source=["a.exr"] * 5)
    with pytest.raises(ValidationError, match="extra"):
        job(colour="red")
    assert job(specular={"method": "importance", "samples": 4096}).specular.samples == 4096
    # a key with no value means "produce it with its defaults"; an absent key means "not produced"
    parsed = job(cube=None)
    assert parsed.cube is not None and parsed.cube.size == 0 and parsed.sphere is None


def test_every_output_is_written(small_hdri, tmp_path):
    calls = []
    report = run_envmap_job(job(**SMALL), base_dir=small_hdri, out_dir=tmp_path, progress=lambda *a: calls.append(a))
    json.dumps(report)  # report.json must serialise
    files = [p for paths in report["outputs"].values() for p in paths]
    assert all(not Path(p).is_absolute() and (tmp_path / p).is_file() for p in files)
    assert not list(tmp_path.rglob(".*tmp-*"))  # atomic writes leave no temporaries
    assert set(report["outputs"]) == {"cube", "sphere", "paraboloid", "equirect", "irradiance", "specular", "brdf_lut", "ktx2"}
    assert len(report["outputs"]["cube"]) == 7 and len(report["outputs"]["specular"]) == 5 * 7
    assert calls[0][0] == "read" and calls[-1][0] == "done"
    # specular: roughness per mip in the report and in every file's metadata
    assert report["specular"]["roughness_per_mip"] == [0.0, 0.25, 0.5, 0.75, 1.0]
    for m, r in enumerate(report["specular"]["roughness_per_mip"]):
        meta = read_metadata(tmp_path / f"specular/m{m}_px.exr")
        assert meta["baker:roughness"] == pytest.approx(r) and meta["baker:mip"] == m
        assert read_image(tmp_path / f"specular/m{m}_px.exr").shape == (16 >> m, 16 >> m, 3)
    assert all(e < 0.02 for e in report["specular"]["verify"]["mean_relative_error_per_mip"][1:])
    # irradiance is E, and says so
    assert "not divided by pi" in read_metadata(tmp_path / "irradiance/px.exr")["baker:content"]
    assert report["irradiance"]["stored"] == "E (not E/pi)" and len(report["irradiance"]["sh9"]) == 9
    assert report["irradiance"]["method"] in ("sh9", "sun+sh9", "direct")
    # shapes of the projections
    assert read_image(tmp_path / "cube_cross.exr").shape == (48, 64, 3)
    assert read_image(tmp_path / "equirect.exr").shape == (32, 64, 3)
    assert read_image(tmp_path / "paraboloid_back.exr").shape == (32, 32, 3)
    lut = read_image(tmp_path / "brdf_lut.png")
    assert lut.shape == (16, 16, 3) and (lut[..., 0] + lut[..., 1] <= 1 + 2 / 65535).all()
    # KTX2: the specular chain with its mips
    parsed = ktx2.read_ktx2((tmp_path / "specular.ktx2").read_bytes())
    assert parsed["header"]["levelCount"] == 5 and parsed["header"]["faceCount"] == 6
    assert parsed["kvd"]["baker:roughness"] == b"0 0.25 0.5 0.75 1\0"
    assert np.allclose(parsed["images"][2][..., :3], np.stack([read_image(tmp_path / f"specular/m2_{f}.exr") for f in proj.FACE_NAMES]), rtol=2e-3)
    assert {"read", "cube", "specular", "irradiance", "ktx2"} <= set(report["timings_s"])


def test_absent_outputs_are_not_produced(small_hdri, tmp_path):
    report = run_envmap_job(job(sphere={"size": 8}), base_dir=small_hdri, out_dir=tmp_path)
    assert list(report["outputs"]) == ["sphere"] and "specular" not in report and "irradiance" not in report
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sphere.exr"]


def test_cube_sources_six_faces_and_cross(tmp_path):
    """A constant cube given as six faces or as a cross resamples to the same constant (white furnace)."""
    value = np.array([0.5, 1.0, 1.5], np.float32)
    faces = np.broadcast_to(value, (6, 8, 8, 3)).copy()
    for index, name in enumerate(proj.FACE_NAMES):
        write_image(tmp_path / f"{name}.exr", faces[index], fmt="exr32")
    write_image(tmp_path / "cross.exr", proj.faces_to_cross(faces), fmt="exr32")  # empty cells are 0
    outputs = {"cube": {"size": 8}, "specular": {"size": 8, "verify_samples": 0}}
    for source in ([f"{n}.exr" for n in proj.FACE_NAMES], {n: f"{n}.exr" for n in proj.FACE_NAMES}, "cross.exr"):
        out = tmp_path / f"out_{type(source).__name__}"
        report = run_envmap_job(job(source=source, **outputs), base_dir=tmp_path, out_dir=out)
        assert report["metrics"]["source"]["layout"] == "cube"
        for m in range(4):
            assert np.allclose(read_image(out / f"specular/m{m}_nz.exr"), value, rtol=1e-3)


def test_missing_or_bad_source_names_the_file(tmp_path):
    with pytest.raises(ImageError, match="nowhere.hdr"):
        run_envmap_job(job(source="nowhere.hdr", cube={}), base_dir=tmp_path, out_dir=tmp_path / "out")
    (tmp_path / "junk.hdr").write_bytes(b"not an image")
    with pytest.raises(ImageError, match="junk.hdr"):
        run_envmap_job(job(source="junk.hdr", cube={}), base_dir=tmp_path, out_dir=tmp_path / "out")
    write_image(tmp_path / "odd.exr", np.ones((10, 30, 3), np.float32), fmt="exr")
    with pytest.raises(ImageError, match="odd.exr.*neither 2:1"):
        run_envmap_job(job(source="odd.exr", cube={}), base_dir=tmp_path, out_dir=tmp_path / "out")


def test_upsampling_is_reported(small_hdri, tmp_path):
    """A 128 x 64 source carries 32^2 faces; asking for 128^2 works but says the texels are interpolated."""
    report = run_envmap_job(job(cube={"size": 128, "layout": "cross"}), base_dir=small_hdri, out_dir=tmp_path)
    assert any("over twice the source" in w for w in report["warnings"])
