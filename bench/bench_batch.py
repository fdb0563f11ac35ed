"""Batch throughput: the same 10-job batch (Spot, 512², normal + AO 16 samples) run sequentially by
a baseline checkout (default: the commit before baker/batch.py was added: one job at a time, a fresh
child process per job, and the same bake code as far as nothing else changed since) and by this tree
with ``--jobs 2`` (long-lived workers), in the same run; per-job overhead; the rerun of 20 unchanged
jobs.

    python bench/bench_batch.py [--baseline-ref REF] [--jobs 2] [--keep DIR]

Every figure is the wall time of a whole ``baker run`` process (what the user waits for):
- ratio = wall(--jobs N) / wall(baseline, sequential)                 target <= 0.35 for N = 2
- overhead per job = (wall x workers - sum of the jobs' stage times) / jobs   target <= 0.3 s
  (stage times from each report.json's timings_s; workers = 1 for the sequential baseline); split
  into the start-up (process start to each worker's first job, from the bake.log headers) and the
  steady part (each worker's first job start to its last report, less the stage times)
- rerun of 20 jobs with nothing changed (the size + mtime fast path), and with every input
  touched (same bytes, new mtime: each input's sha256 is recomputed, as after a fresh CI checkout)
                                                                          target <= 2 s
The outputs of both runs are compared byte for byte (maps, mesh.glb, thumbnails).
"""

import argparse
import hashlib
import json
import os
import subprocess
import sys
import tempfile
import time
from datetime import datetime
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SPOT = ROOT / "sample_meshes" / "spot"


def write_config(path, jobs, *, size=512):
    """A config of ``jobs`` Spot bakes (seeds 0, 1, ...) on copies of the meshes in meshes/ beside it."""
    meshes = path.parent / "meshes"
    meshes.mkdir(exist_ok=True)
    for name in ("spot_triangulated.obj", "spot_highres_remesh.obj"):
        if not (meshes / name).is_file():
            (meshes / name).write_bytes((SPOT / name).read_bytes())
    lines = ["output: out", "jobs:"]
    for k in range(jobs):
        lines += [f"  - name: spot{k:02d}", "    type: bake", "    low: meshes/spot_triangulated.obj",
                  "    high: meshes/spot_highres_remesh.obj", f"    size: {size}", f"    seed: {k}",
                  "    ray: {front: 4%, back: 4%}",
                  "    maps: {normal: {high_normals: smooth}, ao: {samples: 16}}"]
    path.write_text("\n".join(lines) + "\n")
    return path


def baker_run(tree, config, out, *args):
    """Wall seconds of `python -m baker run` (the `baker` command) with baker imported from ``tree``
    (a tree from before the command's own entry point, baker/__main__.py: `python -m baker.cli run`)."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    entry = "baker" if (Path(tree) / "baker" / "__main__.py").is_file() else "baker.cli"
    started = time.perf_counter()
    result = subprocess.run([sys.executable, "-m", entry, "run", str(config), "--out", str(out), "--quiet",
                             *args], env=env, capture_output=True, text=True, cwd=tempfile.gettempdir(), check=False)
    wall = time.perf_counter() - started
    if result.returncode != 0:
        sys.exit(f"baker run failed ({tree}):\n{result.stderr}")
    return wall, result.stderr


def stage_seconds(out):
    return sum(sum(json.loads(p.read_text())["timings_s"].values()) for p in out.glob("*/report.json"))


def startup_and_steady(out, started_at, jobs):
    """(seconds from the run's start to each worker's first job, summed over workers; the steady
    per-job overhead: each worker's span from its first job's start to its last report.json, less
    all stage times, over the jobs). From the bake.log headers ('worker pid N, call started ISO')."""
    spans = {}
    for log in out.glob("*/bake.log"):
        header = log.read_text().splitlines()[0]
        pid = int(header.split("worker pid ")[1].split(",")[0])
        start = datetime.fromisoformat(header.split("call started ")[1]).timestamp()
        end = (log.parent / "report.json").stat().st_mtime
        first, last = spans.get(pid, (start, end))
        spans[pid] = (min(first, start), max(last, end))
    startup = sum(first - started_at for first, _ in spans.values())
    steady = (sum(last - first for first, last in spans.values()) - stage_seconds(out)) / jobs
    return startup, steady


def digests(out):
    return {str(p.relative_to(out)): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(out.rglob("*"))
            if p.is_file() and p.suffix != ".log" and p.name not in ("report.json", "report.html")}


def pre_batch_commit():
    """The parent of the commit that added baker/batch.py (the sequential runner before it)."""
    added = subprocess.run(["git", "-C", str(ROOT), "log", "--diff-filter=A", "--format=%H", "--", "baker/batch.py"],
                           capture_output=True, text=True, check=False).stdout.split()
    if not added:
        sys.exit("cannot find the commit that added baker/batch.py: pass --baseline-ref")
    return added[-1] + "^"


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--baseline-ref", help="git ref of the sequential baseline (default: the commit before "
                        "baker/batch.py was added)")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--keep", type=Path, help="keep the outputs here")
    args = parser.parse_args()
    args.baseline_ref = args.baseline_ref or pre_batch_commit()
    work = args.keep or Path(tempfile.mkdtemp(prefix="bench_batch-"))
    work.mkdir(parents=True, exist_ok=True)

    # the baseline tree: `git archive` of the ref (its numba cache beside it, warmed below)
    base_tree = work / "baseline"
    base_tree.mkdir(exist_ok=True)
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", args.baseline_ref, "baker"], capture_output=True,
                             check=True).stdout
    subprocess.run(["tar", "-x", "-C", str(base_tree)], input=archive, check=True)
    config = write_config(work / "batch10.yaml", 10)
    warm = write_config(work / "warm.yaml", 1, size=64)
    print(f"load average before: {os.getloadavg()} on {os.cpu_count()} cores (the machine is shared)")
    for tree in (base_tree, ROOT):  # compile / load each tree's numba cache outside the timings
        baker_run(tree, warm, work / f"warm-{tree.name}")

    base_wall, _ = baker_run(base_tree, config, work / "base")
    pool_started = time.time()
    pool_wall, _ = baker_run(ROOT, config, work / "pool", "--jobs", str(args.jobs))
    startup, steady = startup_and_steady(work / "pool", pool_started, 10)
    base_stages, pool_stages = stage_seconds(work / "base"), stage_seconds(work / "pool")
    same = digests(work / "base") == digests(work / "pool")

    print(f"\n10 jobs, Spot 512^2, normal + AO 16 samples ({os.cpu_count()} cores)")
    print(f"  baseline {args.baseline_ref} sequential : {base_wall:7.1f} s wall, stages {base_stages:6.1f} s, "
          f"overhead {(base_wall - base_stages) / 10:5.2f} s/job")
    print(f"  this tree --jobs {args.jobs}        : {pool_wall:7.1f} s wall, stages {pool_stages:6.1f} s, "
          f"overhead {(pool_wall * args.jobs - pool_stages) / 10:5.2f} s/job (wall x workers - stages)")
    print(f"     of which start-up (run start to each worker's first job, summed over workers): {startup:.1f} s; "
          f"steady overhead {steady:.2f} s/job")
    print(f"  ratio --jobs {args.jobs} / baseline      : {pool_wall / base_wall:.3f}   (target <= 0.35)")
    print(f"  outputs byte-identical to the baseline's: {same}"
          + ("" if same else " (expected when the bake code changed since the baseline)"))

    # rerun of 20 unchanged jobs: bake 10 more into the same folder first, then time the reruns
    config20 = write_config(work / "batch20.yaml", 20)
    baker_run(ROOT, config20, work / "pool", "--jobs", str(args.jobs))
    rerun_wall, stderr = baker_run(ROOT, config20, work / "pool", "--jobs", str(args.jobs))
    assert "(20 up-to-date)" in stderr, stderr
    for mesh in (work / "meshes").glob("*.obj"):
        os.utime(mesh)  # new mtime, same bytes: the sha256 path
    touched_wall, stderr = baker_run(ROOT, config20, work / "pool", "--jobs", str(args.jobs))
    assert "(20 up-to-date)" in stderr, stderr
    print("\nrerun of 20 unchanged jobs (whole baker run process)")
    print(f"  size + mtime unchanged : {rerun_wall:5.2f} s   (target <= 2 s)")
    print(f"  inputs touched (sha256): {touched_wall:5.2f} s")
    print(f"\nload average after: {os.getloadavg()}; outputs in {work}")


if __name__ == "__main__":
    main()
