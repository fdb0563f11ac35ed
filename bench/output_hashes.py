"""Hashes of every output of the shipped configs and of the bench cases: proof that a refactor
changes no map, GLB or metric. Prints one line per file; not a test.

    python bench/output_hashes.py --write /tmp/before.json     # hash, save
    python bench/output_hashes.py --compare /tmp/before.json   # hash, compare; exit 1 on any difference

What is hashed, per job: the sha256 of every output file (maps, mesh.glb, verify views), and of
report.json's counts, metrics, warnings and outputs with the time-dependent fields removed
(timings_s, and the metrics ending in _s or rays_per_s). report.html and thumbnails are not
hashed (they embed no map data that the maps themselves do not). `baker verify` runs on every job
too, so its metrics are part of the comparison.

The cases: every config in configs/, and configs written here that reproduce the bench cases
(bench_normal: the bunny pair at 1024^2 with the bench's ray distances, 1 and 4 samples, adaptive
0 and 0.25, rules nearest and first; bench_ao: the bunny pair's AO with sobol and r2) and a matrix
of the options the benches and configs do not reach (object space, directx, cage, height exr and
range, displacement, face normals, sharp_angle, AO without a high-poly).
"""

import argparse
import hashlib
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = ROOT / "sample_meshes"
BUNNY = {"low": str(SAMPLES / "bunny/bunny_low_1k_uv.obj"), "high": str(SAMPLES / "bunny/stanford-bunny_full.obj")}
SPOT = {"low": str(SAMPLES / "spot/spot_triangulated.obj"), "high": str(SAMPLES / "spot/spot_highres_remesh.obj")}
BENCH_RAY = {"front": 0.00438, "back": 0.00438}  # bench_normal's (Blender's) distances


def bench_jobs():
    jobs = []
    for samples, supersample in ((1, 1), (4, 2)):
        for adaptive in (0, 0.25):
            for rule in ("nearest", "first"):
                jobs.append({"name": f"bunny_n{samples}_a{adaptive}_{rule}", "type": "bake", **BUNNY, "size": 1024,
                             "supersample": supersample, "adaptive": adaptive, "ray": {**BENCH_RAY, "rule": rule},
                             "maps": {"normal": None}})
    for method in ("sobol", "r2"):
        jobs.append({"name": f"bunny_ao_{method}", "type": "bake", **BUNNY, "size": 512, "supersample": 1,
                     "ray": {"front": "1%", "back": "1%"}, "maps": {"ao": {"samples": 16, "method": method}}})
    return jobs


def matrix_jobs():
    spot = {"type": "bake", **SPOT, "size": 256, "ray": {"front": "4%", "back": "4%"}}
    return [
        {"name": "spot_all", **spot, "maps": {"normal": {"format": "png8"}, "height": None, "displacement": None,
                                              "ao": {"samples": 8, "format": "png16"}}},
        {"name": "spot_object", **spot, "maps": {"normal": {"space": "object", "format": "exr"}, "height": {"format": "exr"}}},
        {"name": "spot_directx_face", **spot, "supersample": 3,
         "maps": {"normal": {"convention": "directx", "high_normals": "face"}, "height": {"range": [-0.05, 0.05]}}},
        {"name": "spot_sharp_first", **spot, "ray": {"front": 0.05, "back": 0.05, "rule": "first"}, "padding": 0,
         "maps": {"normal": {"sharp_angle": 180}, "ao": {"samples": 4, "method": "jittered", "distance": 0.2}}},
        {"name": "spot_cage", **spot, "cage": SPOT["low"], "maps": {"normal": None, "displacement": None,
                                                                     "ao": {"samples": 4, "method": "random"}}},
        {"name": "spot_self_ao", "type": "bake", "low": SPOT["low"], "size": [192, 128], "seed": 3,
         "maps": {"ao": {"samples": 8}}},
        {"name": "bunny_uvonly", "type": "bake", "low": BUNNY["low"], "size": 128},
    ]


def canonical_report(path):
    report = json.loads(path.read_text())

    def strip(value):
        if isinstance(value, dict):
            return {k: strip(v) for k, v in value.items()
                    if k not in ("timings_s", "wall_s", "embree_time_s", "embree_cpu_s", "rays_per_s", "xatlas_s",
                                 "inputs", "versions", "config") and not k.endswith("_s")}
        if isinstance(value, list):
            return [strip(v) for v in value]
        return value

    return strip({k: report.get(k) for k in ("status", "counts", "metrics", "warnings", "outputs", "verify")})


def hash_tree(out, dump=None):
    digests = {}
    for path in sorted(out.rglob("*")):
        relative = str(path.relative_to(out))
        if not path.is_file() or path.name == "report.html" or "/thumbs/" in f"/{relative}":
            continue
        if path.name == "report.json":
            text = json.dumps(canonical_report(path), sort_keys=True)
            if dump is not None:
                target = dump / relative.replace("/", "_")
                target.parent.mkdir(parents=True, exist_ok=True)
                target.write_text(json.dumps(canonical_report(path), sort_keys=True, indent=1))
            digests[relative] = hashlib.sha256(text.encode()).hexdigest()
        else:
            digests[relative] = hashlib.sha256(path.read_bytes()).hexdigest()
    return digests


def run(config, out):
    command = [sys.executable, "-m", "baker", "run", str(config), "--out", str(out), "--quiet", "--verify"]
    done = subprocess.run(command, capture_output=True, text=True)
    print(f"{config.name}: exit {done.returncode}", file=sys.stderr)
    return done.returncode


def main(argv=None):
    parser = argparse.ArgumentParser()
    parser.add_argument("--write", type=Path)
    parser.add_argument("--compare", type=Path)
    parser.add_argument("--only", help="substring of the case names to run")
    parser.add_argument("--dump", type=Path, help="also write each canonical report.json here, to diff")
    args = parser.parse_args(argv)
    digests, codes = {}, {}
    with tempfile.TemporaryDirectory() as folder:
        folder = Path(folder)
        cases = [(path.stem, path) for path in sorted((ROOT / "configs").glob("*.yaml"))]
        for name, jobs in (("bench", bench_jobs()), ("matrix", matrix_jobs())):
            path = folder / f"{name}.yaml"
            path.write_text(yaml.safe_dump({"output": "out", "jobs": jobs}, sort_keys=False))
            cases.append((name, path))
        for name, config in cases:
            if args.only and args.only not in name:
                continue
            out = folder / "out" / name
            codes[name] = run(config, out)
            digests.update({f"{name}/{k}": v for k, v in hash_tree(out, args.dump and args.dump / name).items()})
    digests["exit codes"] = hashlib.sha256(json.dumps(codes, sort_keys=True).encode()).hexdigest()
    for key, value in digests.items():
        print(f"{value[:16]}  {key}")
    if args.write:
        args.write.write_text(json.dumps(digests, indent=1, sort_keys=True) + "\n")
    if args.compare:
        before = json.loads(args.compare.read_text())
        if args.only:
            before = {k: v for k, v in before.items() if k.split("/")[0] in {key.split("/")[0] for key in digests}}
        changed = sorted(k for k in set(before) | set(digests) if before.get(k) != digests.get(k))
        for key in changed:
            print(f"DIFFERS: {key}: {before.get(key, 'absent')[:16]} -> {digests.get(key, 'absent')[:16]}")
        print(f"{len(digests)} hashes, {len(changed)} differ")
        return 1 if changed else 0
    return 0


if __name__ == "__main__":
    sys.exit(main())
