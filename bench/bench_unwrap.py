"""Benchmark: xatlas on face clusters (uv.clusters): unwrap time and UV quality against the cluster
count N, and the size targets.

    python bench/bench_unwrap.py                         # sweep + targets, chart to docs/unwrap_clusters_chart.png
    python bench/bench_unwrap.py --meshes spot --counts 1,4,16
    python bench/bench_unwrap.py --no-sweep              # the size targets only
    python bench/bench_unwrap.py --no-sweep --targets bunny   # the baseline and the bunny only
    python bench/bench_unwrap.py --no-targets --json docs/unwrap_bench.json
    python bench/bench_unwrap.py --replot docs/unwrap_bench.json   # the chart again from those rows

Sweep: for each mesh (the bunny, 69,451 faces; Spot's remesh, 23,062 faces) and each N (and
``auto``), one whole ``baker run --verify`` process on a bake job: the mesh as the low-poly
(low_normals: smooth, uv: {method: xatlas, clusters: N}, 1024^2, tangent-space normal map) and its
Loop subdivision as the high-poly (a smooth surface the flat facets differ from, so the normal map
has content and its seams can show). Per row: the whole process's wall time (what the user waits)
and the xatlas stage's (report timings, spawn included), charts, xatlas's utilization, the UV
metrics (L2 stretch, angle distortion, seam length ratio, UV overlap) and verify's normal-map seam
p95 (degrees). Ratios are against N = 1 measured in the same run.
Targets: ``unwrap_xatlas`` with clusters: auto at 2048^2 on the bunny, icosphere(6) (81,920 faces,
segfaults as one mesh), a torus of 100,000 faces, one of 200,000 and the bunny Loop-subdivided
(277,804 faces); first, the baseline: the bunny unwrapped as before clusters (one xatlas mesh, its
positions as loaded, in metres).
The machine is shared with other jobs: the load average is printed with the figures.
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
MESHES = {"bunny": ROOT / "sample_meshes" / "bunny" / "stanford-bunny_full.obj",
          "spot": ROOT / "sample_meshes" / "spot" / "spot_highres_remesh.obj"}


def load_average():
    return "load average %.2f %.2f %.2f" % os.getloadavg()


def write_pair(name, folder):
    """The mesh as the low-poly and its Loop subdivision as the high-poly, as OBJ files in ``folder``."""
    import trimesh

    from baker.io.mesh import load_mesh

    mesh = load_mesh(MESHES[name])
    low = trimesh.Trimesh(mesh.positions, mesh.faces)  # welded: a Loop subdivision of split vertices opens gaps
    high = low.subdivide_loop(iterations=1)
    low_path, high_path = folder / f"{name}_low.obj", folder / f"{name}_high.obj"
    low.export(low_path, include_normals=False, include_texture=False)
    high.export(high_path, include_normals=False, include_texture=False)
    return low_path, high_path, len(mesh.faces)


def bake_row(name, low, high, clusters, folder):
    """One `baker run --verify` of the pair with uv.clusters = ``clusters``: the row's figures."""
    config = folder / f"{name}_{clusters}.yaml"
    config.write_text(f"""output: out_{name}_{clusters}
jobs:
  - name: {name}
    type: bake
    low: {low.name}
    high: {high.name}
    low_normals: smooth
    uv: {{method: xatlas, clusters: {clusters}, timeout_s: 900}}
    size: 1024
    ray: {{front: 1%, back: 1%}}
    maps:
      normal: {{high_normals: smooth}}
""")
    start = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "baker", "run", str(config), "--verify", "--quiet"],
                          capture_output=True, text=True, cwd=folder)
    wall = time.perf_counter() - start
    report_path = folder / f"out_{name}_{clusters}" / name / "report.json"
    if not report_path.is_file():
        return {"mesh": name, "clusters": clusters, "error": (done.stdout + done.stderr)[-400:]}
    report = json.loads(report_path.read_text())
    if report.get("status") == "failed":
        return {"mesh": name, "clusters": clusters, "error": str(report.get("error"))[:400]}
    counts, metrics = report["counts"], report["metrics"]
    verified = report.get("verify", {})
    checks = verified.get("checks", [])
    return {"mesh": name, "clusters": clusters, "N": counts.get("xatlas_clusters"), "run_s": round(wall, 1),
            "xatlas_s": report["timings_s"].get("xatlas"), "xatlas_cpu_s": report["timings_s"].get("xatlas_cpu"),
            "charts": counts.get("xatlas_charts"),
            "utilization": counts.get("xatlas_utilization"), "covered": round(metrics["uv_covered_fraction"], 4),
            "stretch_l2": round(metrics["uv_stretch_l2"], 4),
            "angle_deg": round(metrics["uv_angle_distortion_deg"], 3),
            "seam_ratio": round(metrics["uv_seam_length_ratio"], 4),
            "overlap": metrics["uv_overlap_fraction"], "degenerate_uv_faces": metrics["degenerate_uv_faces"],
            "normal_seam_p95_deg": next((c["value"] for c in checks if c["metric"] == "seam_p95_deg"), None),
            "verify_passed": verified.get("passed"),
            "verify_failed": [f"{c['map']}.{c['metric']}={c['value']:.4g}" for c in checks if not c["passed"]],
            "exit": done.returncode, "load": load_average()}


def sweep(names, counts):
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        for name in names:
            low, high, faces = write_pair(name, folder)
            print(f"\n{name}: {faces} faces (high-poly: Loop subdivision)", flush=True)
            for clusters in [*counts, "auto"]:
                row = bake_row(name, low, high, clusters, folder)
                rows.append(row)
                base = next((r for r in rows if r["mesh"] == name and r["clusters"] == 1 and "error" not in r), None)
                if base is not None and "error" not in row:
                    row["xatlas_vs_N1"] = round(row["xatlas_s"] / base["xatlas_s"], 3)
                    row["xatlas_cpu_vs_N1"] = round(row["xatlas_cpu_s"] / base["xatlas_cpu_s"], 3)
                    row["run_vs_N1"] = round(row["run_s"] / base["run_s"], 3)
                print(json.dumps(row), flush=True)
    return rows


def targets(only=None):
    """clusters: auto on the size targets, in isolated children as the bake runs it (only: the names
    of the cases to run, the baseline always)."""
    import trimesh

    from baker.io.mesh import load_mesh
    from baker.texels import uv_overlap_stats
    from baker.unwrap import unwrap_xatlas

    loaded = load_mesh(MESHES["bunny"])
    bunny = trimesh.Trimesh(loaded.positions, loaded.faces, process=False)
    cases = {"icosphere(6)": trimesh.creation.icosphere(subdivisions=6),
             "torus 100k": trimesh.creation.torus(1.0, 0.3, major_sections=250, minor_sections=200),
             "torus 200k": trimesh.creation.torus(1.0, 0.3, major_sections=400, minor_sections=250),
             "bunny Loop-subdivided": trimesh.Trimesh(loaded.positions, loaded.faces).subdivide_loop(1)}
    rows = []
    # the baseline: the bunny as the unwrap was before clusters: one xatlas mesh, positions unscaled
    from baker.isolate import run_isolated
    from baker.xatlas_child import generate

    start = time.perf_counter()
    meshes = [(bunny.vertices.astype(np.float32), bunny.faces.astype(np.uint32))]
    result = run_isolated(generate, meshes, {}, {"resolution": 2048, "padding": 4}, timeout_s=900)
    before = {"target": "bunny, one unscaled mesh (before)", "faces": len(bunny.faces),
              "unwrap_s": round(time.perf_counter() - start, 1),
              **({"error": result} if isinstance(result, str) else {"xatlas_cpu_s": round(result[1][5], 3),
                                                                      "xatlas_charts": result[1][3],
                                                                      "xatlas_utilization": round(result[1][4], 4)}),
              "load": load_average()}
    rows.append(before)
    print(json.dumps(before), flush=True)
    cases = {label: mesh for label, mesh in {"bunny": bunny, **cases}.items() if only is None or label in only}
    for label, mesh in cases.items():
        start = time.perf_counter()
        try:
            result = unwrap_xatlas(mesh.vertices, mesh.faces, chart={}, pack={"resolution": 2048, "padding": 4},
                                   timeout_s=900, clusters="auto")
        except Exception as exc:  # noqa: BLE001 - a failure is a figure here
            row = {"target": label, "faces": len(mesh.faces), "error": str(exc)[:300]}
        else:
            stats = uv_overlap_stats(result.uv, result.faces, 2048, 2048)
            row = {"target": label, "faces": len(mesh.faces), "unwrap_s": round(time.perf_counter() - start, 1),
                   **{k: result.counts[k] for k in ("xatlas_cpu_s", "xatlas_clusters", "xatlas_charts", "xatlas_utilization")},
                   "crashed_clusters": result.counts.get("xatlas_crashed_clusters"),
                   "folded_clusters": result.counts.get("xatlas_folded_clusters"),
                   "folded_faces": result.counts.get("uv_folded_faces", 0),
                   "overlap_fraction": stats["overlap_fraction"],
                   "uv_in_unit": bool(result.uv.min() >= 0 and result.uv.max() <= 1),
                   "faces_map_back": bool(np.array_equal(result.vertex_map[result.faces], mesh.faces))}
        row["load"] = load_average()
        rows.append(row)
        print(json.dumps(row), flush=True)
    return rows


def chart(rows, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figures = [("xatlas_cpu_s", "xatlas CPU time (s; dotted: wall)"), ("utilization", "xatlas utilization"),
               ("seam_ratio", "seam length / edge length"), ("stretch_l2", "L2 stretch (1 = none)"),
               ("angle_deg", "angle distortion (deg)"), ("normal_seam_p95_deg", "normal-map seam p95 (deg)")]
    fig, axes = plt.subplots(2, 3, figsize=(13, 7))
    for ax, (key, title) in zip(axes.ravel(), figures):
        for name in dict.fromkeys(r["mesh"] for r in rows):
            fixed = [r for r in rows if r["mesh"] == name and r["clusters"] != "auto" and "error" not in r]
            auto = [r for r in rows if r["mesh"] == name and r["clusters"] == "auto" and "error" not in r]
            line, = ax.plot([r["N"] for r in fixed], [r[key] for r in fixed], "o-", label=name)
            if key == "xatlas_cpu_s":  # and the wall time, child start included, dotted
                ax.plot([r["N"] for r in fixed], [r["xatlas_s"] for r in fixed], ":", color=line.get_color(),
                        label=f"{name} wall")
            for r in auto:
                ax.plot([r["N"]], [r[key]], "*", ms=14, color=line.get_color(), label=f"{name} auto (N={r['N']})")
        ax.set_xscale("log", base=2)
        ax.set_xlabel("clusters N")
        ax.set_title(title)
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(f"xatlas 0.0.11 on N face clusters, 1024^2 atlas, 2-core shared machine ({load_average()} at the end)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    print(f"chart: {path}")


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--meshes", default="bunny,spot")
    parser.add_argument("--counts", default="1,2,4,8,16,32")
    parser.add_argument("--no-sweep", action="store_true")
    parser.add_argument("--no-targets", action="store_true")
    parser.add_argument("--chart", default=str(ROOT / "docs" / "unwrap_clusters_chart.png"))
    parser.add_argument("--json", default=None, help="write every row to this file")
    parser.add_argument("--targets", default=None, help="only these target cases, comma-separated (e.g. bunny)")
    parser.add_argument("--replot", default=None, help="only draw the chart from the rows a --json run wrote")
    args = parser.parse_args()
    if args.replot:
        chart(json.loads(Path(args.replot).read_text())["sweep"], args.chart)
        return
    print(load_average())
    rows = {}
    if not args.no_sweep:
        rows["sweep"] = sweep(args.meshes.split(","), [int(c) for c in args.counts.split(",")])
        chart(rows["sweep"], args.chart)
    if not args.no_targets:
        rows["targets"] = targets(args.targets.split(",") if args.targets else None)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1) + "\n")


if __name__ == "__main__":
    main()
