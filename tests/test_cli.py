"""The command line end to end: exit codes, batch isolation, reports, reproducibility, inputs untouched."""

import hashlib
import json
import os
import subprocess
import sys

import numpy as np
import trimesh

from fixtures import ROOT, SAMPLES, arrays, grid, write_obj


def baker(*args, env=None, cwd=None):
    return subprocess.run([sys.executable, "-m", "baker.cli", *map(str, args)], capture_output=True, text=True,
                          env={**os.environ, **(env or {})}, cwd=cwd)


def digest(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


def config(tmp_path, jobs, output="out"):
    lines = [f"output: {output}", "jobs:"]
    for name, low, extra in jobs:
        lines += [f"  - name: {name}", "    type: bake", f"    low: {low}", *(f"    {line}" for line in extra)]
    path = tmp_path / "bake.yaml"
    path.write_text("\n".join(lines) + "\n")
    return path


def test_batch_with_a_failing_job_runs_the_others_and_exits_1(tmp_path):
    positions, faces, uv = arrays(grid(4))
    write_obj(tmp_path / "good.obj", positions, faces, uv)
    bad = positions.copy()
    bad[2, 0] = np.nan
    write_obj(tmp_path / "bad.obj", bad, faces, uv)
    path = config(tmp_path, [("first", "good.obj", []), ("broken", "bad.obj", []), ("last", "good.obj", ["size: 64"])])
    before = {name: digest(tmp_path / name) for name in ("good.obj", "bad.obj", "bake.yaml")}

    result = baker("run", path)
    assert result.returncode == 1, result.stderr
    assert "2 of 3 jobs succeeded" in result.stderr
    assert "failed broken:" in result.stderr and "bad.obj: 1 vertices have NaN/inf coordinates" in result.stderr
    for name in ("first", "last"):
        assert (tmp_path / "out" / name / "mesh.glb").is_file()
        assert json.loads((tmp_path / "out" / name / "report.json").read_text())["status"] == "ok"
    failed = json.loads((tmp_path / "out" / "broken" / "report.json").read_text())
    assert failed["status"] == "failed" and failed["stage"] == "load" and not (tmp_path / "out" / "broken" / "mesh.glb").exists()
    # nothing half-written, inputs untouched
    assert not [p for p in (tmp_path / "out").rglob("*") if ".tmp-" in p.name]
    assert before == {name: digest(tmp_path / name) for name in before}


def test_report_contents(tmp_path):
    low = SAMPLES / "spot" / "spot_triangulated.obj"
    path = config(tmp_path, [("spot", low, ["size: 256"])])
    result = baker("run", path, "--quiet")
    assert result.returncode == 0, result.stderr
    report = json.loads((tmp_path / "out" / "spot" / "report.json").read_text())
    assert report["inputs"]["low"]["sha256"] == digest(low)
    assert report["config"]["uv"] == {"method": "keep"} and report["config"]["size"] == 256
    assert {"trimesh", "xatlas", "embreex", "OpenImageIO", "numpy", "baker"} <= report["versions"].keys()
    assert {"load", "normals", "uv", "tangents", "uv_metrics", "write_mesh"} <= report["timings_s"].keys()
    counts, metrics = report["counts"], report["metrics"]
    assert counts["low_faces"] == counts["faces"] == 5856 and counts["removed_degenerate_faces"] == 0
    assert counts["vertices"] == 3225 + counts["split_vertices"] and counts["uv_charts"] >= 1
    assert metrics["fallback_frames"] == 0 and metrics["degenerate_uv_faces"] == 0
    assert 0 < metrics["uv_out_of_unit_fraction"] < 0.01  # Spot's authored UVs poke out by a hair (0.17% of faces)
    assert metrics["uv_overlap_fraction"] == 0.0
    assert any("outside [0, 1]" in warning for warning in report["warnings"])


def test_the_readme_main_job_passes_its_verify(tmp_path):
    """configs/spot.yaml (the README's main job) bakes and passes every verify budget."""
    result = baker("run", ROOT / "configs" / "spot.yaml", "--verify", "--quiet", "--out", tmp_path / "out")
    assert result.returncode == 0, result.stdout + result.stderr
    report = json.loads((tmp_path / "out" / "spot" / "report.json").read_text())
    assert report["status"] == "ok" and report["verify"]["passed"] is True


def test_reruns_are_bit_identical(tmp_path):
    high = SAMPLES / "spot" / "spot_highres_remesh.obj"
    path = config(tmp_path, [("spot", SAMPLES / "spot" / "spot_triangulated.obj",
                              ["uv: {method: spherical}", "size: 128", f"high: {high}", "maps: {normal: {}}"])])
    assert baker("run", path, "--quiet").returncode == 0
    first = {name: digest(tmp_path / "out" / "spot" / name) for name in ("mesh.glb", "normal.png")}
    assert baker("run", path, "--quiet", "--out", tmp_path / "again").returncode == 0
    assert {name: digest(tmp_path / "again" / "spot" / name) for name in first} == first


def test_native_crash_in_a_job_is_a_failed_job_not_a_dead_batch(tmp_path):
    positions, faces, uv = arrays(grid(2))
    write_obj(tmp_path / "good.obj", positions, faces, uv)
    path = config(tmp_path, [("one", "good.obj", []), ("two", "good.obj", [])])
    result = baker("run", path, env={"BAKER_TEST_SEGFAULT_IN_STAGE": "tangents"})
    assert result.returncode == 1
    assert "crashed with SIGSEGV during stage 'tangents'" in result.stderr
    assert "0 of 2 jobs succeeded" in result.stderr  # both crashed, and the batch still finished
    report = json.loads((tmp_path / "out" / "one" / "report.json").read_text())
    assert report["status"] == "failed" and "Segmentation fault" in report["crash_trace"]
    assert not (tmp_path / "out" / "one" / ".crash-trace.txt").exists()


def test_xatlas_crash_retries_and_a_time_out_fails_only_its_job(tmp_path):
    """icosphere(6) as one xatlas mesh (clusters: 1) segfaults; the job retries with 2 clusters,
    whose charts xatlas folds, so again with auto's 21, and says both. A time-out fails its own job only."""
    trimesh.creation.icosphere(subdivisions=6).export(tmp_path / "ico6.ply")
    trimesh.creation.icosphere(subdivisions=5).export(tmp_path / "ico5.ply")
    positions, faces, uv = arrays(grid(2))
    write_obj(tmp_path / "good.obj", positions, faces, uv)
    path = config(tmp_path, [("ico", "ico6.ply", ["uv: {method: xatlas, clusters: 1}"]),
                             ("slow", "ico5.ply", ["uv: {method: xatlas, clusters: 1, timeout_s: 0.2}"]),
                             ("ok", "good.obj", [])])
    result = baker("run", path)
    assert result.returncode == 1
    assert "xatlas timed out after 0.2 s (uv.timeout_s) while unwrapping 20480 faces in 1 cluster" in result.stderr
    report = json.loads((tmp_path / "out" / "ico" / "report.json").read_text())
    assert report["status"] != "failed"
    assert report["counts"]["xatlas_crashed_clusters"] == 1 and report["counts"]["xatlas_folded_clusters"] == 2
    assert report["counts"]["xatlas_clusters"] == 21 and "uv_folded_faces" not in report["counts"]
    assert any("xatlas crashed with uv.clusters 1; unwrapped with 21 clusters" in w for w in report["warnings"])
    assert any("xatlas folded charts over themselves with 2 clusters; unwrapped with 21" in w for w in report["warnings"])
    assert (tmp_path / "out" / "ok" / "mesh.glb").is_file()


def test_config_errors_exit_2_and_run_nothing(tmp_path):
    path = config(tmp_path, [("a", "missing.obj", [])])
    result = baker("run", path)
    assert result.returncode == 2 and "missing.obj: file not found" in result.stderr
    assert not (tmp_path / "out").exists()
    path.write_text("jobs:\n  - name: a\n    type: bake\n    low: x.obj\n    uv: {method: xatals}\n")
    result = baker("run", path)
    assert result.returncode == 2 and "jobs[0].uv.method: 'xatals' is not one of keep, xatlas, spherical" in result.stderr
    assert baker("run").returncode == 2  # usage error from argparse


def test_validate_only_and_out(tmp_path):
    positions, faces, uv = arrays(grid(2))
    write_obj(tmp_path / "good.obj", positions, faces, uv)
    (tmp_path / "empty.obj").write_text("v 0 0 0\n")
    path = config(tmp_path, [("a", "good.obj", []), ("b", "good.obj", [])])
    assert baker("validate", path).returncode == 0
    result = baker("run", path, "--only", "b", "--out", tmp_path / "elsewhere", "--quiet")
    assert result.returncode == 0
    assert (tmp_path / "elsewhere" / "b" / "mesh.glb").is_file() and not (tmp_path / "elsewhere" / "a").exists()
    assert baker("run", path, "--only", "zzz").returncode == 2
    broken = config(tmp_path, [("a", "empty.obj", [])])
    result = baker("validate", broken)
    assert result.returncode == 2 and "jobs[0].low" in result.stderr and "no triangles" in result.stderr


def test_version_and_help():
    assert baker("--version").stdout.startswith("baker ")
    assert "run" in baker("--help").stdout


def test_all_maps_job_writes_consistent_outputs(tmp_path):
    """normal + height + displacement + ao in one job: files, metadata, the GLB's textures agree."""
    import pygltflib

    from baker.io.images import read_image, read_metadata

    high = SAMPLES / "bunny" / "stanford-bunny_full.obj"
    path = config(tmp_path, [("bunny", SAMPLES / "bunny" / "bunny_low_1k_uv.obj",
                              ["size: 128", f"high: {high}", "maps: {normal: {}, height: {}, displacement: {}, ao: {samples: 16}}"])])
    result = baker("run", path, "--quiet")
    assert result.returncode == 0, result.stderr
    out = tmp_path / "out" / "bunny"
    report = json.loads((out / "report.json").read_text())
    assert report["outputs"] == {"normal": "normal.png", "height": "height.png", "displacement": "displacement.exr",
                                 "ao": "ao.png", "mesh": "mesh.glb"}
    # the height map decodes, through the range in its metadata, to the displacement map (16-bit steps)
    meta = read_metadata(out / "height.png")
    lo, hi = float(meta["baker:height_min"]), float(meta["baker:height_max"])
    assert (lo, hi) == (report["metrics"]["height"]["min"], report["metrics"]["height"]["max"]) and lo < 0 < hi
    projection = report["metrics"]["projection"]  # the default adaptive supersampling, reported
    assert projection["adaptive"] == 0.25 and projection["supersample"] == 2
    assert 0 < projection["refined_texels"] <= projection["covered_texels"]
    decoded = lo + read_image(out / "height.png")[..., 0] * (hi - lo)
    displacement = read_image(out / "displacement.exr")[..., 0]
    inside = (displacement >= lo) & (displacement <= hi)
    assert np.abs(decoded - displacement)[inside].max() <= (hi - lo) / 65535 + 1e-6
    ao = read_image(out / "ao.png")
    assert 0.0 <= ao.min() and ao.max() <= 1.0 and 0.5 < ao.mean() < 1.0  # a convex-ish bunny is mostly open
    material = pygltflib.GLTF2().load(str(out / "mesh.glb")).materials[0]
    assert material.normalTexture is not None and material.occlusionTexture is not None


def test_chart_sweep_measures_error_falling_with_samples(tmp_path):
    """baker chart: AO error against the highest sample count falls as samples grow; the chart lands in the report."""
    from baker.io.images import read_image

    high = SAMPLES / "bunny" / "stanford-bunny_full.obj"
    path = config(tmp_path, [("bunny", SAMPLES / "bunny" / "bunny_low_1k_uv.obj",
                              ["size: 64", f"high: {high}", "maps: {ao: {samples: 8}}"])])
    assert baker("run", path, "--quiet").returncode == 0
    result = baker("chart", path, "--job", "bunny", "--sweep", "maps.ao.samples=4,16,256", "--quiet")
    assert result.returncode == 0, result.stderr
    report = json.loads((tmp_path / "out" / "bunny" / "report.json").read_text())
    chart = report["charts"][0]
    errors = chart["errors"]["ao"]
    assert chart["key"] == "maps.ao.samples" and chart["values"] == [4, 16, 256]
    assert errors[0] > errors[1] > errors[2] == 0.0
    assert read_image(tmp_path / "out" / "bunny" / chart["png"]).shape[2] >= 3
    assert baker("chart", path, "--job", "bunny", "--sweep", "maps.ao.samples").returncode == 2  # no values


def test_the_baker_command_starts_its_worker_early_with_the_same_outputs(tmp_path):
    """`baker` (baker.__main__, as the console script runs it) starts the first worker before the
    command line's imports; the outputs are those of `python -m baker.cli`, and a run that needs no
    worker (a usage error, `validate`) does not wait for the one it started."""
    positions, faces, uv = arrays(grid(6))
    write_obj(tmp_path / "grid.obj", positions, faces, uv)
    path = config(tmp_path, [("grid", "grid.obj", ["size: 64", "maps: {normal: }"])])
    command = [sys.executable, "-m", "baker"]
    early = subprocess.run([*command, "run", path, "--out", tmp_path / "early"], capture_output=True, text=True)
    late = baker("run", path, "--out", tmp_path / "late")
    assert early.returncode == late.returncode == 0, early.stderr + late.stderr
    for name in ("normal.png", "mesh.glb"):
        assert digest(tmp_path / "early" / "grid" / name) == digest(tmp_path / "late" / "grid" / name)
    usage = subprocess.run([*command, "run", path, "--only", "nothing"], capture_output=True, text=True)
    assert usage.returncode == 2 and "no job named nothing" in usage.stderr
    valid = subprocess.run([*command, "validate", path], capture_output=True, text=True)
    assert valid.returncode == 0 and "valid" in valid.stdout  # (rich wraps the line to the terminal width)
