"""Benchmark: the process overhead around the bake, this tree against a baseline checkout, in the
same run, repeated and alternated (baseline, this tree, baseline, ...), medians.

    python bench/bench_startup.py                      # baseline: main; 5 repeats
    python bench/bench_startup.py --baseline-ref HEAD~3 --repeats 3 --cases whole,unwrap
    python bench/bench_startup.py --repeats 5 --cases first      # the time to the first job alone

Cases (each figure is a whole process, timed from outside):
- whole: `baker run` of bench_scale's 70k row (the bunny's 69,451 faces as binary PLY onto
  bunny_low_1k_uv.obj, 2048², normal map, defaults): wall; the time before the job starts (process
  start to the worker's call, from bake.log's header); the stages' sum. Against this tree's bare
  Embree rays plus the mesh load (bench_scale's baseline: the bake's rays at the rate of bare
  EmbreeCaster calls, measured once per repeat between the runs, median; plus the load stage):
  target <= 2x (issue 14).
- batch: bench_batch's 10-job batch (Spot, 512², normal + AO 16) with --jobs 2: wall and the
  overhead per job, (wall x 2 - sum of stage times) / 10: target <= 0.3 s (issue 15).
- first: the time to the first job alone: `baker run` of one tiny job (bench_batch's Spot job at
  64², normal + AO 16), 2 x --repeats pairs (about 2 s each): when its worker's call starts (the
  fork server's start and warm-up, the handoff), the wall and the CPU of the process tree.
- unwrap: the bunny through ``unwrap_xatlas(clusters="auto")`` at a 2048² pack in a process of its
  own (as bench_unwrap's targets: clustering, the xatlas child's start, xatlas): wall, and with
  --single the one-mesh unwrap before clusters once, for the ratio (target <= 0.25x, issue 20).

Both trees are byte-compiled first (``compileall``; an installed baker is, and this machine sets
PYTHONDONTWRITEBYTECODE, which otherwise recompiles baker's sources in every process) and their
numba caches warmed by one small run each. The machine is shared: the load average is printed
with every row.
"""

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from datetime import datetime
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BUNNY = ROOT / "sample_meshes" / "bunny" / "stanford-bunny_full.obj"
LOW = ROOT / "sample_meshes" / "bunny" / "bunny_low_1k_uv.obj"
sys.path.insert(0, str(ROOT / "bench"))


def load():
    return os.getloadavg()[0]


def children_cpu():
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def run_baker(tree, config, *args):
    """(wall s, seconds from the process start to the first job's call in its worker, CPU s of the
    whole process tree) of one `baker run` (``python -m baker``: the `baker` command's entry point,
    which starts the first worker before the command line's own imports)."""
    out = config.parent / "out"
    cpu = children_cpu()
    began_epoch, began = time.time(), time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "baker", "run", str(config), "--quiet", "--force", *args],
                          env={**os.environ, "PYTHONPATH": str(tree)}, capture_output=True, text=True,
                          cwd=config.parent, check=False)
    wall, cpu = time.perf_counter() - began, children_cpu() - cpu
    if done.returncode:
        sys.exit(f"baker run failed ({tree}):\n{done.stderr[-3000:]}")
    starts = []
    for log in out.glob("*/bake.log"):
        header = log.read_text().splitlines()[0]
        starts.append(datetime.fromisoformat(header.split("call started ")[1]).timestamp() - began_epoch)
    return wall, min(starts), cpu


def reports(config):
    return [json.loads(p.read_text()) for p in sorted((config.parent / "out").glob("*/report.json"))]


def trees(ref, work):
    """{"baseline": git archive of ref, "this": ROOT}, both byte-compiled."""
    base = work / "baseline"
    base.mkdir()
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", ref, "baker"], capture_output=True, check=True).stdout
    subprocess.run(["tar", "-x", "-C", str(base)], input=archive, check=True)
    for tree in (base, ROOT):
        subprocess.run([sys.executable, "-m", "compileall", "-q", str(tree / "baker")], check=True)
    return {"baseline": base, "this": ROOT}


def whole_case(paths, repeats, work):
    from bench_scale import high_poly

    high = high_poly("70k")
    rows = {}
    for name in paths:  # each tree's numba cache warmed (64^2)
        config = work / f"whole-{name}" / "bake.yaml"
        config.parent.mkdir()
        config.write_text(f"output: out\njobs:\n  - name: scale\n    type: bake\n    low: {LOW}\n    high: {high}\n"
                          "    size: 64\n    maps:\n      normal:\n")
        run_baker(paths[name], config)
        config.write_text(config.read_text().replace("size: 64", "size: 2048"))
        rows[name] = []
    rates = []
    for _ in range(repeats):
        for name, tree in paths.items():
            config = work / f"whole-{name}" / "bake.yaml"
            wall, before, cpu = run_baker(tree, config)
            report = reports(config)[0]
            rows[name].append({"wall": wall, "before_job": before, "cpu": cpu, "stages": sum(report["timings_s"].values()),
                               "rays": report["metrics"]["projection"]["rays"], "load_stage": report["timings_s"]["load"],
                               "loadavg": load()})
            print(f"whole {name:8s}: {wall:5.2f} s ({cpu:5.2f} s CPU), job started at {before:4.2f} s, stages "
                  f"{rows[name][-1]['stages']:5.2f} s  (load avg {load():.1f})", flush=True)
        # the bare-Embree rate once per repeat, between the runs it is compared with (the load moves)
        rates.append(float(subprocess.run([sys.executable, str(ROOT / "bench" / "bench_scale.py"), "--bare-rate", str(high)],
                                          capture_output=True, text=True, check=True).stdout))
        print(f"bare Embree: {rates[-1] / 1e6:.2f} M rays/s  (load avg {load():.1f})", flush=True)
    return rows, statistics.median(rates)


def batch_case(paths, repeats, work):
    from bench_batch import write_config

    rows = {}
    for name in paths:
        folder = work / f"batch-{name}"
        folder.mkdir()
        run_baker(paths[name], write_config(folder / "warm.yaml", 1, size=64))
        rows[name] = []
    for _ in range(repeats):
        for name, tree in paths.items():
            config = write_config(work / f"batch-{name}" / "bake.yaml", 10)
            wall, before, cpu = run_baker(tree, config, "--jobs", "2")
            stages = sum(sum(r["timings_s"].values()) for r in reports(config))
            rows[name].append({"wall": wall, "before_job": before, "stages": stages, "cpu": cpu,
                               "overhead": (wall * 2 - stages) / 10, "loadavg": load()})
            print(f"batch {name:8s}: {wall:5.2f} s ({cpu:5.2f} s CPU), stages {stages:5.2f} s, overhead "
                  f"{rows[name][-1]['overhead']:.2f} s/job  (load avg {load():.1f})", flush=True)
    return rows


def first_case(paths, repeats, work):
    from bench_batch import write_config

    rows = {}
    for name in paths:
        folder = work / f"first-{name}"
        folder.mkdir()
        run_baker(paths[name], write_config(folder / "bake.yaml", 1, size=64))  # numba cache warmed
        rows[name] = []
    for _ in range(2 * repeats):
        for name, tree in paths.items():
            wall, before, cpu = run_baker(tree, work / f"first-{name}" / "bake.yaml")
            rows[name].append({"wall": wall, "before_job": before, "cpu": cpu, "loadavg": load()})
            print(f"first {name:8s}: job started at {before:4.2f} s, wall {wall:5.2f} s ({cpu:5.2f} s CPU)  "
                  f"(load avg {load():.1f})", flush=True)
    return rows


def unwrap_child():
    """In a process of its own: the bunny through unwrap_xatlas(clusters='auto'); prints JSON."""
    import numpy as np

    from baker.io.mesh import load_mesh
    from baker.unwrap import unwrap_xatlas

    mesh = load_mesh(BUNNY)
    began, cpu = time.perf_counter(), os.times()
    result = unwrap_xatlas(mesh.positions, mesh.faces, chart={}, pack={"resolution": 2048, "padding": 4},
                           timeout_s=900, clusters="auto")
    wall, end = time.perf_counter() - began, os.times()
    total_cpu = sum(end[:4]) - sum(cpu[:4])  # this process and the xatlas child, user + system
    print(json.dumps({"wall": wall, "cpu": result.counts["xatlas_cpu_s"], "total_cpu": total_cpu, "clusters": result.counts["xatlas_clusters"],
                      "charts": result.counts["xatlas_charts"], "utilization": result.counts["xatlas_utilization"],
                      "uv_sha": __import__("hashlib").sha256(np.ascontiguousarray(result.uv).tobytes()).hexdigest()[:16]}))


def single_child():
    """The bunny as one unscaled xatlas mesh (the unwrap before clusters, bench_unwrap's baseline)."""
    import numpy as np

    from baker.io.mesh import load_mesh
    from baker.isolate import run_isolated
    from baker.xatlas_child import generate

    mesh = load_mesh(BUNNY)
    began = time.perf_counter()
    run_isolated(generate, [(mesh.positions.astype(np.float32), mesh.faces.astype(np.uint32))], {},
                 {"resolution": 2048, "padding": 4}, timeout_s=900)
    print(json.dumps({"wall": time.perf_counter() - began}))


def unwrap_case(paths, repeats, single):
    rows = {name: [] for name in paths}
    for _ in range(repeats):
        for name, tree in paths.items():
            done = subprocess.run([sys.executable, __file__, "--child", "unwrap"], capture_output=True, text=True,
                                  env={**os.environ, "PYTHONPATH": str(tree)}, check=True)
            rows[name].append({**json.loads(done.stdout.splitlines()[-1]), "loadavg": load()})
            r = rows[name][-1]
            print(f"unwrap {name:8s}: {r['wall']:5.2f} s wall, CPU {r['total_cpu']:5.2f} s (xatlas {r['cpu']:5.2f} s), "
                  f"{r['clusters']} clusters, "
                  f"uv {r['uv_sha']}  (load avg {load():.1f})", flush=True)
    before = None
    if single:
        done = subprocess.run([sys.executable, __file__, "--child", "single"], capture_output=True, text=True,
                              env={**os.environ, "PYTHONPATH": str(paths["this"])}, check=True)
        before = json.loads(done.stdout.splitlines()[-1])["wall"]
        print(f"unwrap before clusters (one unscaled mesh): {before:.1f} s  (load avg {load():.1f})", flush=True)
    return rows, before


def median(rows, key):
    return statistics.median(r[key] for r in rows)


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--baseline-ref", default="main")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--cases", default="whole,batch,unwrap")
    parser.add_argument("--single", action="store_true", help="also the one-mesh unwrap before clusters, once")
    parser.add_argument("--child", choices=("unwrap", "single"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        (unwrap_child if args.child == "unwrap" else single_child)()
        return
    cases = args.cases.split(",")
    print(f"load average before: {os.getloadavg()} on {os.cpu_count()} cores (the machine is shared)")
    with tempfile.TemporaryDirectory() as folder:
        work = Path(folder)
        paths = trees(args.baseline_ref, work)
        summary = []
        if "whole" in cases:
            rows, rate = whole_case(paths, args.repeats, work)
            bare = median(rows["this"], "rays") / rate + median(rows["this"], "load_stage")
            for name in paths:
                summary.append(f"whole run, 70k -> 1k at 2048²: {name:8s} {median(rows[name], 'wall'):5.2f} s, "
                               f"{median(rows[name], 'cpu'):5.2f} s CPU "
                               f"(job starts at {median(rows[name], 'before_job'):.2f} s, stages "
                               f"{median(rows[name], 'stages'):.2f} s) = {median(rows[name], 'wall') / bare:.2f}x bare rays "
                               f"+ load ({bare:.2f} s)")
            summary.append(f"  this / baseline: wall {median(rows['this'], 'wall') / median(rows['baseline'], 'wall'):.3f}, "
                           f"CPU {median(rows['this'], 'cpu') / median(rows['baseline'], 'cpu'):.3f}")
        if "batch" in cases:
            rows = batch_case(paths, max(1, args.repeats // 2), work)
            for name in paths:
                summary.append(f"batch of 10, --jobs 2: {name:8s} {median(rows[name], 'wall'):5.2f} s, "
                               f"{median(rows[name], 'cpu'):5.2f} s CPU, overhead "
                               f"{median(rows[name], 'overhead'):.2f} s/job (first job starts at "
                               f"{median(rows[name], 'before_job'):.2f} s)")
            summary.append(f"  this / baseline: wall {median(rows['this'], 'wall') / median(rows['baseline'], 'wall'):.3f}, "
                           f"CPU {median(rows['this'], 'cpu') / median(rows['baseline'], 'cpu'):.3f}")
        if "first" in cases:
            rows = first_case(paths, args.repeats, work)
            for name in paths:
                summary.append(f"one 64² job: {name:8s} job starts at {median(rows[name], 'before_job'):.3f} s, wall "
                               f"{median(rows[name], 'wall'):.3f} s, {median(rows[name], 'cpu'):.3f} s CPU")
            summary.append(f"  this / baseline: job start {median(rows['this'], 'before_job') / median(rows['baseline'], 'before_job'):.3f}, "
                           f"wall {median(rows['this'], 'wall') / median(rows['baseline'], 'wall'):.3f}, "
                           f"CPU {median(rows['this'], 'cpu') / median(rows['baseline'], 'cpu'):.3f}")
        if "unwrap" in cases:
            rows, before = unwrap_case(paths, max(1, args.repeats // 2), args.single)
            for name in paths:
                summary.append(f"bunny unwrap, clusters auto: {name:8s} {median(rows[name], 'wall'):5.2f} s wall, "
                               f"CPU {median(rows[name], 'total_cpu'):.2f} s (xatlas {median(rows[name], 'cpu'):.2f} s)"
                               + (f" = {median(rows[name], 'wall') / before:.3f}x the one-mesh unwrap's wall" if before else ""))
            same = {r["uv_sha"] for name in paths for r in rows[name]}
            summary.append(f"  this / baseline: wall {median(rows['this'], 'wall') / median(rows['baseline'], 'wall'):.3f}, "
                           f"CPU {median(rows['this'], 'total_cpu') / median(rows['baseline'], 'total_cpu'):.3f}; "
                           f"UVs identical in every run: {len(same) == 1}")
    print("\nmedians:")
    print("\n".join(summary))
    print(f"load average after: {os.getloadavg()}")


if __name__ == "__main__":
    main()
