"""Benchmark: the whole `baker run` against high-poly size and map size, its peak memory, and
Blender's whole process in the same run.

    python bench/bench_scale.py                            # every row (about 15 min on 2 cores)
    python bench/bench_scale.py --faces 70k,1.1M --sizes 1024,2048 --no-blender
    BPY_PYTHON=/path/to/bpy/python python bench/bench_scale.py --faces 4.4M --sizes 2048

The high-polys: the Stanford bunny (69k faces, sample_meshes/bunny) loop-subdivided 0, 2 and 3
times (69k, 1.1M, 4.4M faces) and "10M": the 4.4M mesh with its first 1.85M faces
midpoint-subdivided once (10.0M faces; T-junctions where the subdivided faces meet the others, so
it is a memory and time test), written once as binary PLY into bench/.cache/. The low-poly is
bunny_low_1k_uv.obj (authored UVs). Each row is one `baker run` process on a config with a normal
map (the defaults: S 2, adaptive 0.25), timed from outside, with its peak RSS (wait4: the largest
process of its tree) and the stage times from its report.json.

Baselines measured in this run:
- bare Embree: the same number of rays as the bake cast (report.json), at the rate baker's
  EmbreeCaster traces 2M projection rays of the same pair from the same thread pool; plus the
  mesh load stage: the "bare rays + load" the whole run is compared with;
- Blender (when $BPY_PYTHON, or /tmp/bpyvenv/bin/python, is bpy 5.2.4): the anchor
  ../shared/anchors/blender/bake.py as a whole process (import, BVH, bake, save), normal map, 16
  samples, the same ray distances and margin, on the rows --blender names.
Printed: one line per row, then the table, log-log slopes of the whole-run time against texels
(at the smallest high-poly) and against faces (at 2048^2), and preparation seconds per million
high-poly faces (load + high_normals + weld + bvh stages). The machine is shared: the load
average is printed with each row.
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CACHE = ROOT / "bench" / ".cache"
BUNNY = ROOT / "sample_meshes" / "bunny" / "stanford-bunny_full.obj"
LOW = ROOT / "sample_meshes" / "bunny" / "bunny_low_1k_uv.obj"
BLENDER_SCRIPT = ROOT.parent / "shared" / "anchors" / "blender" / "bake.py"
FACES = {"70k": 0, "1.1M": 2, "4.4M": 3, "10M": 3}  # loop subdivisions of the bunny
TEN_M_SPLIT = 1_851_712  # faces of the 4.4M mesh midpoint-subdivided once: 4,444,864 + 3 x this = 10.0M


def high_poly(label):
    """Path of the binary PLY for a row label, made (and cached) on first use."""
    import trimesh

    path = CACHE / f"bunny_{label}.ply"
    if path.is_file():
        return path
    CACHE.mkdir(parents=True, exist_ok=True)
    mesh = trimesh.load(BUNNY, process=False)
    vertices, faces = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    if FACES[label]:
        vertices, faces = trimesh.remesh.subdivide_loop(vertices, faces, iterations=FACES[label])
    if label == "10M":
        vertices, faces = trimesh.remesh.subdivide(vertices, faces, face_index=np.arange(TEN_M_SPLIT))
    trimesh.Trimesh(vertices, faces, process=False).export(path)
    print(f"made {path.name}: {len(faces):,} faces", flush=True)
    return path


def run_measured(command, cwd=None):
    """(wall s, peak RSS GiB of the process tree, exit code) of one command. The bench process
    itself stays small (the bare-Embree baseline runs in a child of its own), because a child's
    peak RSS starts from its parent's high-water mark at the fork."""
    began = time.perf_counter()
    child = subprocess.Popen(command, cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(child.pid, 0)
    wall = time.perf_counter() - began
    child.returncode = os.waitstatus_to_exitcode(status)
    if child.returncode:
        print(child.stderr.read().decode(errors="replace")[-2000:], file=sys.stderr)
    child.stderr.close()
    return wall, usage.ru_maxrss / 2**20, child.returncode


def baker_row(high, size, work):
    """One `baker run` of the pair at ``size``: wall, RSS, stage times, rays."""
    config = work / f"scale_{high.stem}_{size}.yaml"
    config.write_text(f"output: out\njobs:\n  - name: scale\n    type: bake\n    low: {LOW}\n    high: {high}\n"
                      f"    size: {size}\n    maps:\n      normal:\n")
    wall, rss, code = run_measured([sys.executable, "-m", "baker", "run", str(config), "--quiet"])
    report = json.loads((work / "out" / "scale" / "report.json").read_text())
    if code or report.get("status") != "ok":
        raise SystemExit(f"baker run failed on {high.name} at {size}: {report.get('error')}")
    return {"wall": wall, "rss": rss, "timings": report["timings_s"], "rays": report["metrics"]["projection"]["rays"],
            "faces": report["counts"]["high_faces"]}


def embreex_build(target):
    """Seconds embreex's own classes take to build a scene over the mesh (TriangleMesh copies the
    buffers element by element; the first run() commits the BVH)."""
    from embreex import mesh_construction, rtcore_scene

    began = time.perf_counter()
    scene = rtcore_scene.EmbreeScene()
    mesh_construction.TriangleMesh(scene=scene, vertices=target.positions.astype(np.float32),
                                   indices=target.faces.astype(np.int32))
    scene.run(np.zeros((1, 3), np.float32), np.array([[0, 0, 1]], np.float32), dists=np.zeros(1, np.float32))
    return time.perf_counter() - began


def bare_rate(high):
    """Rays/s of bare EmbreeCaster calls on 2M projection rays of the pair (from the texel centres
    of a 2048^2 layout along the low-poly's normals, the bake's default distances), and the
    caster's BVH build against embreex's on the same mesh."""
    from baker.io.mesh import load_mesh
    from baker.mesh import smooth_normals, weld
    from baker.raycast import EmbreeCaster
    from baker.texels import interpolate, rasterize_uv

    low, target = load_mesh(LOW), weld(load_mesh(high))
    front = 0.04 * target.diagonal
    caster = EmbreeCaster(target.positions, target.faces)
    normals = smooth_normals(low.positions, low.faces)
    origins, directions = [], []
    for tile in rasterize_uv(low.uv, low.faces, 2048, 2048, supersample=1, tile=512):
        index, face, _, _ = tile.covered_samples()
        bary = tile.bary.reshape(-1, 2)[index]
        n = interpolate(normals, low.faces, face, bary)
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        origins.append(interpolate(low.positions, low.faces, face, bary) + front * n)
        directions.append(-n)
    origins = np.concatenate(origins).astype(np.float32)[:2_000_000]
    directions = np.concatenate(directions).astype(np.float32)[:2_000_000]
    caster.intersect(origins[:100_000], directions[:100_000], 0.0, 2 * front)  # warm up
    began = time.perf_counter()
    caster.intersect(origins, directions, 0.0, 2 * front)
    rate = len(origins) / (time.perf_counter() - began)
    ours = EmbreeCaster(target.positions, target.faces).build_seconds
    theirs = embreex_build(target)
    print(f"{high.name}: BVH build {ours:.2f} s (shared buffers) against {theirs:.2f} s through embreex's "
          f"TriangleMesh (x{ours / theirs:.2f}); bare rays {rate / 1e6:.2f} M/s", file=sys.stderr)
    return rate


def blender_row(bpy_python, high, size, work):
    """Blender's anchor as a whole process: wall, RSS."""
    from baker.io.mesh import load_mesh

    diagonal = load_mesh(high).diagonal
    out = work / f"blender_{high.stem}_{size}"
    wall, rss, code = run_measured([bpy_python, str(BLENDER_SCRIPT), "--high", str(high), "--low", str(LOW),
                                    "--out", str(out), "--res", str(size), "--maps", "normal",
                                    "--normal-samples", "16", "--extrusion", str(0.04 * diagonal),
                                    "--max-ray", str(0.08 * diagonal), "--margin", "16"])
    if code:
        raise SystemExit(f"Blender failed on {high.name} at {size}")
    return {"wall": wall, "rss": rss}


def slope(x, y):
    """Least-squares slope of log y against log x (None for fewer than two points)."""
    if len(x) < 2:
        return None
    return float(np.polyfit(np.log(x), np.log(y), 1)[0])


PREPARATION = ("load", "high_normals", "weld", "bvh")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--faces", default="70k,1.1M,4.4M", help="high-poly rows at 2048^2 (of 70k, 1.1M, 4.4M, 10M)")
    parser.add_argument("--sizes", default="1024,2048,4096,8192", help="map sizes at the smallest high-poly")
    parser.add_argument("--big", default="10M:4096", help="extra FACES:SIZE rows ('' for none)")
    parser.add_argument("--blender", default="4.4M:2048", help="FACES:SIZE rows Blender bakes too")
    parser.add_argument("--no-blender", action="store_true")
    parser.add_argument("--bare-rate", metavar="PLY", help=argparse.SUPPRESS)  # the child that measures the baseline
    args = parser.parse_args(argv)
    if args.bare_rate:
        print(bare_rate(Path(args.bare_rate)))
        return

    labels = args.faces.split(",")
    sizes = [int(s) for s in args.sizes.split(",")]
    plan = [(labels[0], s) for s in sizes] + [(f, 2048) for f in labels[1:]]
    plan += [(spec.split(":")[0], int(spec.split(":")[1])) for spec in args.big.split(",") if spec]
    plan = list(dict.fromkeys(plan))
    bpy_python = None if args.no_blender else os.environ.get("BPY_PYTHON", "/tmp/bpyvenv/bin/python")
    if bpy_python and not Path(bpy_python).is_file():
        print(f"no Blender ({bpy_python} missing): baker rows only")
        bpy_python = None
    blender_rows = {(s.split(":")[0], int(s.split(":")[1])) for s in args.blender.split(",") if s} if bpy_python else set()

    rates = {}
    rows = []
    with tempfile.TemporaryDirectory() as folder:
        work = Path(folder)
        for label, size in plan:
            high = high_poly(label)
            if label not in rates:
                done = subprocess.run([sys.executable, __file__, "--bare-rate", str(high)], capture_output=True,
                                      text=True, check=True)
                print(done.stderr.strip(), flush=True)
                rates[label] = float(done.stdout)
            row = dict(label=label, size=size, **baker_row(high, size, work))
            row["bare"] = row["rays"] / rates[label] + row["timings"]["load"]
            row["prep"] = sum(row["timings"].get(k, 0.0) for k in PREPARATION)
            if (label, size) in blender_rows:
                row["blender"] = blender_row(bpy_python, high, size, work)
            row["loadavg"] = os.getloadavg()[0]
            rows.append(row)
            t = row["timings"]
            vs = f"  Blender {row['blender']['wall']:.1f} s {row['blender']['rss']:.2f} GiB -> x{row['wall'] / row['blender']['wall']:.2f}" if "blender" in row else ""
            print(f"{label:>5} {size:5d}^2: {row['wall']:6.1f} s  peak {row['rss']:.2f} GiB  "
                  f"(load {t['load']:.2f} normals {t.get('high_normals', 0):.2f} weld {t.get('weld', 0):.2f} "
                  f"bvh {t.get('bvh', 0):.2f} project {t.get('project', 0):.2f} encode {t.get('normal', 0):.2f}; "
                  f"{row['rays'] / 1e6:.1f} M rays)  bare rays + load {row['bare']:.2f} s -> x{row['wall'] / row['bare']:.2f}"
                  f"{vs}  load avg {row['loadavg']:.1f}", flush=True)

    print("\n| high faces | size | whole run s | peak RSS GiB | preparation s (s per M faces) | project s | "
          "encode s | bare rays + load s | / bare | Blender whole s | / Blender | Blender RSS GiB |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        b = r.get("blender")
        print(f"| {r['faces']:,} | {r['size']}² | {r['wall']:.1f} | {r['rss']:.2f} | {r['prep']:.2f} "
              f"({r['prep'] / (r['faces'] / 1e6):.2f}) | {r['timings'].get('project', 0):.2f} | "
              f"{r['timings'].get('normal', 0):.2f} | {r['bare']:.2f} | {r['wall'] / r['bare']:.2f} | "
              + (f"{b['wall']:.1f} | {r['wall'] / b['wall']:.2f} | {b['rss']:.2f} |" if b else "— | — | — |"))
    small = [r for r in rows if r["label"] == labels[0]]
    at_2k = [r for r in rows if r["size"] == 2048]
    texel_slope = slope([r["size"] ** 2 for r in small], [r["wall"] for r in small])
    project_slope = slope([r["size"] ** 2 for r in small], [r["timings"]["project"] for r in small])
    face_slope = slope([r["faces"] for r in at_2k], [r["wall"] for r in at_2k])
    prep_slope = slope([r["faces"] for r in at_2k], [r["prep"] for r in at_2k])
    print(f"\nlog-log slopes: whole run vs texels {texel_slope}, project stage vs texels {project_slope} "
          f"(at {labels[0]}); whole run vs faces {face_slope}, preparation vs faces {prep_slope} (at 2048²)")


if __name__ == "__main__":
    main()
