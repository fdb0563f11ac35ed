"""What bake groups cost on a normal bake: the whole `baker run` process (where the user waits) of
Spot's normal map, without groups (the baseline, the same run) and with ``groups: {match: name}``,
the low- and high-poly each one part of group ``spot`` (suffixes ``_triangulated`` and
``_highres_remesh`` strip the files' stems to it), so every ray traces through the grouped path
(baker.raycast.GroupedCaster) and finds what the plain bake finds. Prints medians (wall, the load,
bvh and project stages, the projection's Embree CPU seconds: the least noisy figure on a shared
machine) and the wall ratio; not a test.

    python bench/bench_groups.py [--size 1024] [--repeat 3]
"""

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SPOT = ROOT / "sample_meshes" / "spot"


def config(folder, size, groups):
    lines = ["output: out", "jobs:", "  - name: spot", "    type: bake",
             f"    low: {SPOT / 'spot_triangulated.obj'}", f"    high: {SPOT / 'spot_highres_remesh.obj'}",
             f"    size: {size}", "    ray: {front: 0.1, back: 0.1}", "    maps: {normal: }"]
    if groups:
        lines.append("    groups: {match: name, low_suffix: _triangulated, high_suffix: _highres_remesh}")
    path = Path(folder) / ("groups.yaml" if groups else "plain.yaml")
    path.write_text("\n".join(lines) + "\n")
    return path


def run(path):
    began = time.perf_counter()
    result = subprocess.run([sys.executable, "-m", "baker", "run", str(path), "--quiet", "--force"], capture_output=True, text=True)
    wall = time.perf_counter() - began
    if result.returncode:
        raise SystemExit(result.stderr)
    report = json.loads((path.parent / "out" / "spot" / "report.json").read_text())
    return wall, report


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=1024)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    rows = {"plain": [], "groups": []}
    with tempfile.TemporaryDirectory() as folder:
        for _ in range(args.repeat):  # interleaved, so drifting load on the machine hits both alike
            for name in rows:
                (Path(folder) / name).mkdir(exist_ok=True)
                rows[name].append(run(config(Path(folder) / name, args.size, name == "groups")))
        digests = {name: (Path(folder) / name / "out" / "spot" / "normal.png").read_bytes() for name in rows}
    print(f"Spot normal map {args.size}^2, whole `baker run` process, median of {args.repeat} (noisy shared machine):")
    medians = {}
    for name, results in rows.items():
        wall = statistics.median(w for w, _ in results)
        bvh = statistics.median(r["timings_s"]["bvh"] for _, r in results)
        project = statistics.median(r["timings_s"]["project"] for _, r in results)
        load = statistics.median(r["timings_s"]["load"] for _, r in results)
        embree_cpu = statistics.median(r["metrics"]["projection"]["embree_cpu_s"] for _, r in results)
        medians[name] = wall
        print(f"  {name:7s} wall {wall:6.2f} s   load {load:5.2f} s   bvh {bvh:5.3f} s   project {project:6.2f} s   "
              f"Embree CPU {embree_cpu:5.2f} s   rays {results[-1][1]['metrics']['projection']['rays']}")
    print(f"  ratio groups / plain (wall): {medians['groups'] / medians['plain']:.3f}")
    print(f"  normal.png identical: {digests['plain'] == digests['groups']}")


if __name__ == "__main__":
    main()
