"""AO speed vs accuracy on the bunny pair (issue 4). Prints figures and writes a chart; not a test.

    python bench/bench_ao.py [--res 1024] [--samples 8,16,32,64,128,256,512,1024]
        [--methods sobol,r2,jittered,random] [--reference-samples 4096] [--cache /tmp/baker_ao_bench]
        [--bpy PYTHON [--blender-samples 16,64,256,1024]] [--chart docs/ao_speed_vs_accuracy.png]
        [--repeat 1] [--reuse]

What it bakes: AO of `stanford-bunny_full.obj` (69k faces, welded, angle-weighted smooth normals)
onto the authored UVs of `bunny_low_1k_uv.obj` (1,040 faces), ray distance 10% of the high-poly's
bbox diagonal (Blender's recorded setting), one point per texel (supersample 1), padding 16, the
way the bake job (baker.bakes.ao) bakes it: each texel's low-poly point is projected onto the high-poly along the
low-poly normal by the 'nearest' rule (within 1% of the diagonal outward and inward, the nearer hit
wins; `baker.projection.project(..., supersample=1, padding=0, hits=True)`), and AO is taken at
the hit with the high-poly's interpolated normal (`baker.occlusion.bake_ao_at_hits`).

What is timed: the BVH build, `project` (rasterisation, projection) and `bake_ao_at_hits` (AO rays,
miss fill, padding); wall seconds and process CPU seconds. RMSE is over the covered texels, against a
`--reference-samples` bake of the same estimator ('sobol', another seed), computed once and cached
under --cache (not in the repository). The reference's own error adds in quadrature (small: at
4096 Owen-scrambled Sobol' samples it is below a third of the 1024-sample figure).

Baselines: Blender 5.2.4's recorded 16.2 s (1024^2, 64 samples, 2-core machine), and, with --bpy, Cycles
itself in the same run (`../shared/anchors/blender/bake.py`, same meshes, UVs, AO distance and
margin; its cage rule: first hit inward from 1.75% of the diagonal). Cycles' noise is measured
against its own highest --blender-samples bake (its systematic differences from baker, the cage
rule and Cycles' sub-texel jitter, do not count as noise); its difference from baker's reference
is printed too. "Equal RMSE" times are log-log interpolated along each baker curve.
"""

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from baker.occlusion import bake_ao_at_hits
from baker.projection import project
from baker.io.images import read_image
from baker.io.mesh import load_mesh
from baker.mesh import smooth_normals, weld
from baker.raycast import EmbreeCaster

ROOT = Path(__file__).resolve().parents[1]
HIGH = ROOT / "sample_meshes/bunny/stanford-bunny_full.obj"
LOW = ROOT / "sample_meshes/bunny/bunny_low_1k_uv.obj"
BLENDER_SCRIPT = ROOT.parent / "shared/anchors/blender/bake.py"
BLENDER_RECORDED_S = 16.2  # Blender 5.2.4 Cycles, 1024^2 AO, 64 samples, 2-core machine (issue 4)
TARGET_64 = 0.7            # baker at 64 samples: <= 0.7 x Blender's time
TARGET_EQUAL_RMSE = 0.4    # baker at Blender's RMSE: <= 0.4 x Blender's time
TARGET_RMSE_64 = 0.02      # baker at 64 samples: RMSE <= 0.02
DISTANCE = 0.10            # AO ray length, fraction of the high-poly's bbox diagonal
PROJECT = 0.01             # projection front/back, fraction of the diagonal
SEED, REFERENCE_SEED = 1, 977
CACHE_TAG = "hits"         # in baker's cache names: bakes at project()'s hits, not the removed
                           # bake_ao_map(project=...) path (its cached maps and times are not reused)


def load_pair():
    """The bunny pair as project() dicts, and the high-poly's bbox diagonal."""
    high = weld(load_mesh(HIGH))
    low = load_mesh(LOW)
    high_d = dict(positions=high.positions, faces=high.faces,
                  normals=smooth_normals(high.positions, high.faces))
    low_d = dict(positions=low.positions, faces=low.faces, normals=low.normals, uv=low.uv)
    return low_d, high_d, high.diagonal


def bake(low, high, diagonal, res, samples, method, seed):
    """One timed map bake: the BVH, the projection's hits (one a texel), AO at them.
    Returns ao (H, W), covered (H, W), record dict (rays and embree_time_s: projection and AO)."""
    reach = PROJECT * diagonal
    cpu0, wall0 = time.process_time(), time.perf_counter()
    caster = EmbreeCaster(high["positions"], high["faces"])
    hits = project(low, high, height=res, width=res, supersample=1, front=reach, back=reach, padding=0,
                   hits=True, caster=caster)
    ao, metrics = bake_ao_at_hits(hits, caster, samples=samples, distance=DISTANCE * diagonal, seed=seed,
                                  method=method, padding=16)
    wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    keep = ("ao_rays", "covered_texels", "missed_texels", "occluded_fraction")
    return ao, hits.covered, dict(wall_s=wall, cpu_s=cpu, rays=caster.rays_cast,
                                     embree_time_s=caster.embree_seconds, **{k: metrics[k] for k in keep})


def reference(low, high, diagonal, res, samples, cache):
    """The reference map (cached): ao (H, W) float32, covered (H, W) bool."""
    path = cache / f"reference_{res}_{samples}_sobol_seed{REFERENCE_SEED}_{CACHE_TAG}.npz"
    if path.is_file():
        data = np.load(path)
        return data["ao"], data["covered"]
    print(f"reference: {res}^2 at {samples} samples (once; cached in {path}) ...", flush=True)
    ao, covered, record = bake(low, high, diagonal, res, samples, "sobol", REFERENCE_SEED)
    np.savez_compressed(path, ao=ao, covered=covered)
    print(f"reference: {record['wall_s']:.1f} s wall, {record['cpu_s']:.1f} s CPU", flush=True)
    return ao, covered


def rmse(a, b, mask):
    return float(np.sqrt(np.mean((a[mask].astype(np.float64) - b[mask]) ** 2)))


def run_blender(bpy, res, samples, cache, reuse, repeat=1):
    """Cycles' AO bake in a subprocess. Returns ao (H, W) and dict(wall_s, cpu_s) of the bake call."""
    out = cache / f"blender_{res}_{samples}"
    summary = out / "bake_summary.json"
    if not (reuse and summary.is_file()):
        command = [bpy, str(BLENDER_SCRIPT), "--high", str(HIGH), "--low", str(LOW), "--out", str(out),
                   "--res", str(res), "--maps", "ao", "--ao-samples", str(samples), "--margin", "16",
                   "--repeat", str(repeat)]
        print(f"blender: {res}^2 at {samples} samples ...", flush=True)
        log = subprocess.run(command, capture_output=True, text=True)
        if log.returncode != 0:
            raise SystemExit(f"blender bake failed ({' '.join(command)}):\n{log.stdout[-2000:]}\n{log.stderr[-2000:]}")
    info = json.loads(summary.read_text())["bakes"]["ao"]
    ao = read_image(out / "ao.exr")[..., 0]
    return ao, dict(wall_s=float(info["median_s"]), cpu_s=float(np.median(info["cpu_s"])))


def time_at_rmse(records, target, key="wall_s"):
    """Time (``key``: wall_s or cpu_s) at which a curve (sorted by samples) reaches RMSE `target`,
    log-log interpolated.
    Returns (seconds, how): how is 'interpolated', '<=' (the cheapest point is already below) or
    None when the curve never gets there."""
    times = np.array([r[key] for r in records])
    errors = np.array([r["rmse"] for r in records])
    if errors[0] <= target:
        return float(times[0]), "<="
    for k in range(len(errors) - 1):
        if errors[k] >= target >= errors[k + 1]:
            w = np.log(errors[k] / target) / np.log(errors[k] / errors[k + 1])
            return float(np.exp((1 - w) * np.log(times[k]) + w * np.log(times[k + 1]))), "interpolated"
    return None, None


def probe(high):
    """Machine state: single-thread occlusion rays/s on a frozen ray set (the cores are shared)."""
    caster = EmbreeCaster(high["positions"], high["faces"], threads=1)
    rng = np.random.default_rng(0)
    f = rng.integers(0, len(high["faces"]), 20000)
    origins = high["positions"][high["faces"][f]].mean(axis=1) + 1e-4 * high["normals"][high["faces"][f, 0]]
    origins = np.repeat(origins, 50, axis=0)
    directions = rng.normal(size=origins.shape)
    began = time.perf_counter()
    caster.occluded(origins, directions, 0.0, 0.025)
    return len(origins) / (time.perf_counter() - began)


def chart(path, results, blender, res, reference_samples):
    """RMSE against wall time, against CPU time, and against samples, log-log."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(18, 5.8))
    measured = [b for b in blender if b.get("noise_rmse") is not None]
    for ax, key in zip(axes, ("wall_s", "cpu_s", "samples")):
        for method, records in results.items():
            x = [r[key] for r in records]
            e = [r["rmse"] for r in records]
            (line,) = ax.loglog(x, e, "o-", label=f"baker '{method}'")
            if key != "samples":
                for xi, ei, r in zip(x, e, records):
                    ax.annotate(str(r["samples"]), (xi, ei), textcoords="offset points", xytext=(4, 3),
                                fontsize=7, color=line.get_color())
        if measured:
            x = [b[key] for b in measured]
            ax.loglog(x, [b["noise_rmse"] for b in measured], "ks--",
                      label="Blender Cycles, same run (noise vs its own top bake)")
            if key != "samples":
                for xi, b in zip(x, measured):
                    ax.annotate(str(b["samples"]), (xi, b["noise_rmse"]), textcoords="offset points",
                                xytext=(4, 3), fontsize=7)
        ax.axhline(TARGET_RMSE_64, color="tab:gray", lw=1, ls="--", label=f"RMSE {TARGET_RMSE_64} (target at 64)")
        ax.grid(True, which="both", alpha=0.3)
        ax.set_ylabel(f"RMSE vs {reference_samples}-sample reference (covered texels)")
    left, middle, right = axes
    left.axvline(BLENDER_RECORDED_S, color="k", lw=1, ls=":", label=f"Blender recorded, 64 samples ({BLENDER_RECORDED_S} s)")
    left.axvline(TARGET_64 * BLENDER_RECORDED_S, color="tab:red", lw=1, ls=":",
                 label=f"target at 64 samples: {TARGET_64}x recorded")
    left.axvline(TARGET_EQUAL_RMSE * BLENDER_RECORDED_S, color="tab:purple", lw=1, ls=":",
                 label=f"target at equal RMSE: {TARGET_EQUAL_RMSE}x recorded")
    left.set_xlabel("wall time of the whole map bake (s); 2 cores shared with other jobs")
    left.set_title(f"bunny 69k -> 1k faces, AO {res}x{res}, distance 10% of diagonal")
    middle.set_xlabel("process CPU time of the bake (s): steadier under shared load")
    middle.set_title("same bakes against CPU time")
    n = np.array([8, 1024])
    top = max(r["rmse"] for records in results.values() for r in records)
    right.loglog(n, top * (n / 8.0) ** -0.5, color="gray", lw=0.8, ls=":", label="N^-1/2")
    right.loglog(n, top * (n / 8.0) ** -0.75, color="gray", lw=0.8, ls="-.", label="N^-3/4")
    right.set_xlabel("samples per texel (N)")
    right.set_title("error against samples")
    for ax in axes:
        ax.legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    print(f"chart: {path}")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--res", type=int, default=1024)
    parser.add_argument("--samples", default="8,16,32,64,128,256,512,1024")
    parser.add_argument("--methods", default="sobol,r2,jittered,random")
    parser.add_argument("--reference-samples", type=int, default=4096)
    parser.add_argument("--cache", type=Path, default=Path("/tmp/baker_ao_bench"))
    parser.add_argument("--bpy", default=os.environ.get("BPY_PYTHON"), help="Blender's Python (bpy 5.2.4)")
    parser.add_argument("--blender-samples", default="16,64,256,1024")
    parser.add_argument("--chart", type=Path, default=ROOT / "docs/ao_speed_vs_accuracy.png")
    parser.add_argument("--repeat", type=int, default=1,
                        help="bakes per point, the median counts (Cycles above 256 samples: once)")
    parser.add_argument("--reuse", action="store_true", help="reuse cached results (re-plot, add methods)")
    args = parser.parse_args()
    args.cache.mkdir(parents=True, exist_ok=True)
    counts = [int(s) for s in args.samples.split(",")]
    methods = args.methods.split(",")
    results_path = args.cache / f"results_{args.res}_{CACHE_TAG}.json"
    cached = json.loads(results_path.read_text()) if args.reuse and results_path.is_file() else {}

    low, high, diagonal = load_pair()
    print(f"machine probe before: {probe(high) / 1e6:.2f} M occlusion rays/s (1 thread)", flush=True)
    ref, covered = reference(low, high, diagonal, args.res, args.reference_samples, args.cache)

    # 1. baker at every count, every method, and Cycles at the same count next to it (load drifts)
    blender_counts = [int(s) for s in args.blender_samples.split(",")] if args.bpy else []
    blender_runs = {}
    results = {m: [] for m in methods}
    for n in sorted(set(counts) | set(blender_counts)):
        if n in blender_counts:
            blender_runs[n] = run_blender(args.bpy, args.res, n, args.cache, args.reuse,
                                          args.repeat if n <= 256 else 1)
            print(f"  {'Cycles':>8} {n:5d}: {blender_runs[n][1]['wall_s']:7.2f} s wall "
                  f"{blender_runs[n][1]['cpu_s']:7.2f} s CPU", flush=True)
        for method in methods if n in counts else []:
            key = f"{method}/{n}"
            if key in cached:
                results[method].append(cached[key])
                continue
            runs = []
            for _ in range(args.repeat):
                ao, _, record = bake(low, high, diagonal, args.res, n, method, SEED)
                runs.append(record)
            best = sorted(runs, key=lambda r: r["wall_s"])[len(runs) // 2]  # the median bake
            best.update(samples=n, method=method, rmse=rmse(ao, ref, covered),
                        wall_runs_s=[r["wall_s"] for r in runs], cpu_runs_s=[r["cpu_s"] for r in runs])
            results[method].append(best)
            cached[key] = best
            results_path.write_text(json.dumps(cached, indent=1))
            print(f"  {method:>8} {n:5d}: {best['wall_s']:7.2f} s wall {best['cpu_s']:7.2f} s CPU "
                  f"RMSE {best['rmse']:.5f}", flush=True)
    blender = []
    if blender_runs:
        top = max(blender_runs)
        for n, (ao, record) in sorted(blender_runs.items()):
            record.update(samples=n, rmse_vs_baker_reference=rmse(ao, ref, covered),
                          noise_rmse=rmse(ao, blender_runs[top][0], covered) if n != top else None)
            blender.append(record)
    print(f"machine probe after: {probe(high) / 1e6:.2f} M occlusion rays/s (1 thread)")

    # 3. the table
    b64 = next((b for b in blender if b["samples"] == 64), None)
    print(f"\nAO {args.res}^2, bunny 69k -> 1k, distance 10% diag, RMSE vs {args.reference_samples}-sample "
          f"sobol reference over {int(covered.sum())} covered texels")
    header = f"| method | samples | wall s | CPU s | Mrays/s | RMSE | wall / {BLENDER_RECORDED_S} s |"
    if b64:
        header += " wall / Cycles 64 same run | CPU / Cycles 64 CPU |"
    print(header)
    print("|" + "---|" * (header.count("|") - 1))
    for method, records in results.items():
        for r in records:
            line = (f"| {method} | {r['samples']} | {r['wall_s']:.2f} | {r['cpu_s']:.2f} | "
                    f"{r['rays'] / r['wall_s'] / 1e6:.2f} | {r['rmse']:.4f} | {r['wall_s'] / BLENDER_RECORDED_S:.2f} |")
            if b64:
                line += f" {r['wall_s'] / b64['wall_s']:.2f} | {r['cpu_s'] / b64['cpu_s']:.2f} |"
            print(line)
    for b in blender:
        noise = f"{b['noise_rmse']:.4f}" if b["noise_rmse"] is not None else "(its reference)"
        print(f"| Cycles | {b['samples']} | {b['wall_s']:.2f} | {b['cpu_s']:.2f} | | noise {noise}, "
              f"vs baker ref {b['rmse_vs_baker_reference']:.4f} | {b['wall_s'] / BLENDER_RECORDED_S:.2f} | |")

    # 4. the targets
    print("\ntargets")
    for method, records in results.items():
        r64 = next((r for r in records if r["samples"] == 64), None)
        if r64:
            print(f"  {method}: 64 samples {r64['wall_s']:.2f} s = {r64['wall_s'] / BLENDER_RECORDED_S:.2f}x "
                  f"recorded Blender (target <= {TARGET_64}); RMSE {r64['rmse']:.4f} (target <= {TARGET_RMSE_64})"
                  + (f"; {r64['wall_s'] / b64['wall_s']:.2f}x Cycles same run (CPU {r64['cpu_s'] / b64['cpu_s']:.2f}x)"
                     if b64 else ""))
        goals = [("RMSE 0.02", TARGET_RMSE_64)]
        if b64 and b64["noise_rmse"] is not None:
            goals.insert(0, ("Cycles 64-sample noise", b64["noise_rmse"]))
        for name, goal in goals:
            for key, what in (("wall_s", "wall"), ("cpu_s", "CPU")):
                seconds, how = time_at_rmse(records, goal, key)
                if seconds is None:
                    print(f"  {method}: never reaches {name} ({goal:.4f}) in the sweep")
                    break
                bound = "" if how == "interpolated" else "<= "
                line = f"  {method}: reaches {name} ({goal:.4f}) in {bound}{seconds:.2f} s {what}"
                if key == "wall_s":
                    line += f" = {bound}{seconds / BLENDER_RECORDED_S:.2f}x recorded Blender"
                if b64:
                    line += f", {bound}{seconds / b64[key]:.2f}x Cycles 64 {what} same run"
                print(line + f" (target <= {TARGET_EQUAL_RMSE} at equal RMSE)")
    chart(args.chart, results, blender, args.res, args.reference_samples)


if __name__ == "__main__":
    sys.exit(main())
