"""Benchmark: tangent-space normal map of the bunny pair, against Blender's recorded times.

    python bench/bench_normal.py                  # 1024^2 and 2048^2, 1/4/16 samples, 64-sample refs
    python bench/bench_normal.py --quick          # 1024^2 only
    python bench/bench_normal.py --sizes 2048 --samples 4,16 --rules first
    python bench/bench_normal.py --adaptive 0,0.1,0.25,0.5 --chart docs/normal_adaptive_chart.png

The pair: stanford-bunny_full.obj (69k faces) onto bunny_low_1k_uv.obj (1,040 faces, UVs kept),
ray distances as Blender's bake (cage extrusion 0.00438 -> front, max ray distance 0.00876 ->
front + back), padding 16. Blender 5.2.4 Cycles on a 2-core machine like ours: 1.03 s at 1024^2,
3.87 s at 2048^2, "16 samples" (Cycles casts one projection ray per texel and shades 16 samples;
for a normal pass the samples agree, so its geometry is 1 ray per texel). Its time covers scene
sync, BVH build and rays; ours covers bake_normal_map with the BVH build inside it.

Printed per row: wall time, process CPU time (all threads; on a machine shared with other jobs
the wall time stretches with the load, the CPU time much less), rays cast (the 'nearest' rule
casts 1.1-1.2 per sample, see baker.projection), rays/s, the share of the wall time the workers spent inside Embree calls
(summed worker time in Embree / (wall x workers)) and the share of the CPU time spent there, the
angular error against a 64-sample bake of the same size (mean and 99th percentile over covered
texels), and ratios: against Blender's recorded time, and against a baseline measured in this run
(the time the same number of rays takes in bare Embree calls from the same thread pool: 1.0 would
mean the rest of the bake costs nothing; this is the Embree ceiling).
--adaptive gives the adaptive-supersampling tolerances (degrees) to bake each row with (0: S x S
rays in every texel; the default 0,0.25 compares the full bake with the config's default), and
the table says which share of the covered texels each refined; --chart draws wall time against
the error for the first rule. --before REV bakes every row a second time with the package as it was at git revision REV (in a
child process, same machine, same run), for a before/after table; --distance adds rows with the
height/hit maps asked for too (project(distance=True, hits=True)).
Peak memory at 4096^2 is measured in a child process (ru_maxrss, so it includes Python and the
meshes) with the memory before the bake for comparison.
The machine is shared with other jobs: the load average is printed with the figures.
"""

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "meshes" / "bunny"
HIGH = DATA / "stanford-bunny_full.obj"
LOW = DATA / "bunny_low_1k_uv.obj"
FRONT, BACK = 0.00438, 0.00876 - 0.00438
BLENDER_S = {1024: 1.03, 2048: 3.87}  # 16 samples, recorded (see the module doc)


def load_pair():
    """(low dict with tangents, high dict) as bake_normal_map takes them."""
    from baker.io.mesh import load_mesh
    from baker.mesh import smooth_normals

    low, high = load_mesh(LOW), load_mesh(HIGH)
    try:
        from baker.lowpoly import prepare_low  # the pipeline's own preparation (authored UVs kept)

        low_arrays = prepare_low(low).arrays()
    except ImportError:  # a --before package older than baker.lowpoly
        normals = low.normals if low.normals is not None else smooth_normals(low.positions, low.faces)
        try:
            from baker.tangents import compute_tangents
        except ImportError:  # the foundation's tangents not there yet: simple per-vertex UV-delta frames
            compute_tangents = simple_tangents
        tangents, faces, vertex_map, _ = compute_tangents(low.positions, low.faces, normals, low.uv)
        low_arrays = dict(positions=low.positions[vertex_map], faces=faces, normals=normals[vertex_map],
                          uv=low.uv[vertex_map], tangents=tangents)
    high_normals = high.normals if high.normals is not None else smooth_normals(high.positions, high.faces)
    return low_arrays, dict(positions=high.positions, faces=high.faces, normals=high_normals)


def simple_tangents(positions, faces, normals, uv):
    """Area-weighted per-vertex tangents from UV deltas, Gram-Schmidt against N; w from the UV
    winding (no vertex splits). Same return layout as baker.tangents.compute_tangents."""
    e1 = positions[faces[:, 1]] - positions[faces[:, 0]]
    e2 = positions[faces[:, 2]] - positions[faces[:, 0]]
    d1 = uv[faces[:, 1]] - uv[faces[:, 0]]
    d2 = uv[faces[:, 2]] - uv[faces[:, 0]]
    det = d1[:, 0] * d2[:, 1] - d2[:, 0] * d1[:, 1]
    t_face = (d2[:, 1:2] * e1 - d1[:, 1:2] * e2) * np.sign(det)[:, None]
    t = np.zeros_like(positions)
    w = np.zeros(len(positions))
    for k in range(3):
        np.add.at(t, faces[:, k], t_face)
        np.add.at(w, faces[:, k], np.sign(det))
    t -= np.sum(t * normals, axis=1, keepdims=True) * normals
    t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-300)
    tangents = np.concatenate([t, np.where(w < 0, -1.0, 1.0)[:, None]], axis=1)
    return tangents, faces, np.arange(len(positions)), {}


def baseline_rays_per_s(low, high, threads):
    """Bare Embree throughput on 2M coherent projection rays of this pair (same pool, same chunks)."""
    from baker.raycast import EmbreeCaster
    from baker.texels import interpolate, rasterize_uv

    caster = EmbreeCaster(high["positions"], high["faces"], threads=threads)
    origins, directions = [], []
    for tile in rasterize_uv(low["uv"], low["faces"], 2048, 2048, supersample=1, tile=512):
        index, face, _, _ = tile.covered_samples()
        bary = tile.bary.reshape(-1, 2)[index]
        n = interpolate(low["normals"], low["faces"], face, bary)
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        origins.append(interpolate(low["positions"], low["faces"], face, bary) + FRONT * n)
        directions.append(-n)
    origins = np.concatenate(origins).astype(np.float32)[:2_000_000]
    directions = np.concatenate(directions).astype(np.float32)[:2_000_000]
    caster.intersect(origins[:100_000], directions[:100_000], 0.0, FRONT + BACK)  # warm up
    began = time.perf_counter()
    caster.intersect(origins, directions, 0.0, FRONT + BACK)
    return len(origins) / (time.perf_counter() - began)


def bake(low, high, size, samples, rule, threads, extra=False, adaptive=0.0):
    """One timed bake: (image, covered, metrics + cpu_s). extra: also distances and hit maps.
    adaptive: the tolerance in degrees (0: S x S rays in every texel; not passed when 0, so the
    --before packages, which predate it, run too)."""
    try:
        from baker.projection import bake_normal_map, project
    except ImportError:  # a --before package older than baker.projection
        from baker.bakes.normal import bake_normal_map, project

    s = int(round(np.sqrt(samples)))
    options = dict(adaptive=adaptive) if adaptive else {}
    began = time.process_time()
    if extra:
        result = project(low, high, height=size, width=size, supersample=s, front=FRONT, back=BACK,
                         padding=16, rule=rule, threads=threads, normal=dict(space="tangent"),
                         distance=True, hits=True, **options)
        result = result if isinstance(result, dict) else vars(result)  # a Projection, or a --before package's dict
        image, covered, metrics = result["normal"], result["covered"], result["metrics"]
    else:
        image, covered, metrics = bake_normal_map(low, high, height=size, width=size, supersample=s,
                                                  space="tangent", front=FRONT, back=BACK, padding=16,
                                                  rule=rule, threads=threads, **options)
    metrics["cpu_s"] = time.process_time() - began
    return image, covered, metrics


def before_tree(rev):
    """The package at git revision rev, extracted into a temporary folder (returned)."""
    import tempfile

    root = Path(__file__).resolve().parents[1]
    folder = Path(tempfile.mkdtemp(prefix=f"baker_{rev}_"))
    archive = subprocess.run(["git", "-C", str(root), "archive", rev, "baker"], check=True,
                             capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(folder)], input=archive, check=True)
    return folder


def before_bake(tree, size, samples, rule, threads):
    """The same bake with the package in `tree`, in a child process: dict wall_s, cpu_s, embree
    share and rays (the child's mesh loading is not timed)."""
    code = (f"import sys; sys.path.insert(0, {str(tree)!r}); sys.path.insert(1, {str(Path(__file__).parent)!r}); "
            f"import bench_normal as b, baker; assert baker.__file__.startswith({str(tree)!r}); "
            f"b._before_main({size}, {samples}, {rule!r}, {threads})")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def _before_main(size, samples, rule, threads):
    low, high = load_pair()
    bake(low, high, 64, samples, rule, threads)  # numba's kernels compiled or loaded from its cache first
    _, _, m = bake(low, high, size, samples, rule, threads)
    print(json.dumps(dict(wall_s=m["wall_s"], cpu_s=m["cpu_s"], rays=m["rays"],
                          embree_share=m["embree_time_s"] / (m["wall_s"] * m["threads"]))))


def angle_error(image, reference, covered):
    """Mean and 99th percentile (degrees) of the angle between two encoded maps on covered texels."""
    from baker.conventions import decode_normals

    a, b = decode_normals(image[covered]), decode_normals(reference[covered])
    angle = np.degrees(np.arccos(np.clip(np.sum(a * b, axis=1), -1.0, 1.0)))
    return float(angle.mean()), float(np.percentile(angle, 99))


def peak_child(size, samples, rule, threads, adaptive):
    """Run one bake in a child process; returns its RSS before the bake and its peak (MiB)."""
    code = (f"import sys; sys.path.insert(0, {str(Path(__file__).parent)!r}); import bench_normal as b; "
            f"b._peak_main({size}, {samples}, {rule!r}, {threads}, {adaptive!r})")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def _peak_main(size, samples, rule, threads, adaptive):
    low, high = load_pair()
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    began = time.perf_counter()
    _, _, metrics = bake(low, high, size, samples, rule, threads, adaptive=adaptive)
    print(json.dumps(dict(rss_before_mib=before, peak_mib=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                          wall_s=time.perf_counter() - began, rays=metrics["rays"])))


def blender_bake(bpy_python, size, out_dir):
    """Run the Blender anchor (16 samples, same distances and margin, repeat 3) in this run.

    Returns (median wall seconds of the bake call, its normal map (H, W, 3) read from normal.exr).
    """
    from baker.io.images import read_image

    script = Path(__file__).resolve().parents[2] / "shared" / "anchors" / "blender" / "bake.py"
    out = Path(out_dir) / f"blender_{size}"
    subprocess.run([bpy_python, str(script), "--high", str(HIGH), "--low", str(LOW), "--out", str(out),
                    "--res", str(size), "--maps", "normal", "--normal-samples", "16",
                    "--extrusion", str(FRONT), "--max-ray", str(FRONT + BACK), "--margin", "16",
                    "--repeat", "3"], check=True, capture_output=True, text=True)
    summary = json.loads((out / "bake_summary.json").read_text())
    return summary["bakes"]["normal"]["median_s"], read_image(out / "normal.exr")[..., :3]


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--sizes", default="1024,2048")
    parser.add_argument("--samples", default="1,4,16")
    parser.add_argument("--rules", default="nearest,first")
    parser.add_argument("--reference-samples", type=int, default=64, help="0: no reference, no error column")
    parser.add_argument("--threads", type=int, default=os.cpu_count())
    parser.add_argument("--peak-size", type=int, default=4096, help="0 to skip the memory run")
    parser.add_argument("--quick", action="store_true", help="1024^2 only, no memory run")
    parser.add_argument("--blender", default=os.environ.get("BPY_PYTHON"),
                        help="Blender's Python (bpy): bake the anchor in this run for same-load ratios")
    parser.add_argument("--blender-out", default="/tmp/baker_bench_blender")
    parser.add_argument("--before", help="git revision: bake each row with the package as it was there too")
    parser.add_argument("--distance", action="store_true", help="add rows with distances and hit maps too")
    parser.add_argument("--adaptive", default="0,0.25",
                        help="adaptive tolerances in degrees, one row each (0: S x S rays everywhere)")
    parser.add_argument("--chart", help="write a wall time vs error chart (PNG) of the rows here")
    args = parser.parse_args(argv)
    tolerances = [float(x) for x in args.adaptive.split(",")]
    sizes = [1024] if args.quick else [int(x) for x in args.sizes.split(",")]
    samples = [int(x) for x in args.samples.split(",")]
    rules = args.rules.split(",")

    low, high = load_pair()
    print(f"bunny pair: high {len(high['faces'])} faces, low {len(low['faces'])} faces; "
          f"front {FRONT}, back {BACK}; threads {args.threads}; load {os.getloadavg()[0]:.2f}")
    baseline = baseline_rays_per_s(low, high, args.threads)
    print(f"baseline (bare Embree, this run): {baseline / 1e6:.2f} M rays/s")
    tree = before_tree(args.before) if args.before else None
    bake(low, high, 64, 4, rules[0], args.threads)  # numba's kernels compiled or loaded from its cache first

    rows = []
    for size in sizes:
        blender_s = blender_map = None
        if args.blender:
            blender_s, blender_map = blender_bake(args.blender, size, args.blender_out)
            print(f"Blender {size}^2 @ 16 samples, this run: {blender_s:.2f} s (median of 3), load {os.getloadavg()[0]:.1f}")
        if args.reference_samples:
            reference, covered, ref_metrics = bake(low, high, size, args.reference_samples, rules[0], args.threads)
            print(f"reference {size}^2 @ {args.reference_samples} samples ({rules[0]}): {ref_metrics['wall_s']:.1f} s")
        for rule in rules:
            for n, extra, adaptive in [(n, extra, a) for n in samples for a in tolerances
                                       for extra in ([False, True] if args.distance else [False])
                                       if n > 1 or a == tolerances[0]]:
                image, _, m = bake(low, high, size, n, rule, args.threads, extra=extra, adaptive=adaptive)
                mean, p99 = angle_error(image, reference, covered) if args.reference_samples else (np.nan, np.nan)
                if blender_map is not None and n == samples[-1] and not extra:
                    from baker.texels import rasterize_uv

                    cov = np.zeros((size, size), bool)
                    for t in rasterize_uv(low["uv"], low["faces"], size, size, supersample=1, tile=512):
                        cov[t.row0:t.row0 + t.shape[0], t.col0:t.col0 + t.shape[1]] = t.covered
                    flips = {"as stored": blender_map, "rows flipped": blender_map[::-1]}
                    name, other = min(flips.items(), key=lambda kv: angle_error(image, kv[1], cov)[0])
                    b_mean, b_p99 = angle_error(image, other, cov)
                    print(f"  vs Blender's map ({name}): mean {b_mean:.2f} deg, p99 {b_p99:.2f} deg on covered texels")
                share = m["embree_time_s"] / (m["wall_s"] * m["threads"])
                bare = m["rays"] / baseline
                before = (before_bake(tree, size, n, rule, args.threads)
                          if tree and not extra and adaptive == tolerances[0] else None)
                rows.append(dict(size=size, samples=n, rule=rule + (" +dist+hits" if extra else ""),
                                 adaptive=m.get("adaptive", 0.0), refined=m.get("refined_fraction", 1.0),
                                 wall_s=m["wall_s"], cpu_s=m["cpu_s"], rays=m["rays"],
                                 rays_per_s=m["rays"] / m["wall_s"], embree_share=share,
                                 embree_cpu_share=m.get("embree_cpu_s", 0.0) / m["cpu_s"] if m["cpu_s"] else 0.0,
                                 err_mean=mean, err_p99=p99, miss=m["miss_fraction"],
                                 vs_blender=m["wall_s"] / BLENDER_S[size] if size in BLENDER_S else None,
                                 vs_baseline=m["wall_s"] / bare, bare_s=bare, load=os.getloadavg()[0],
                                 vs_blender_run=m["wall_s"] / blender_s if blender_s else None,
                                 before=before))
                r = rows[-1]
                was = (f"  before: {before['wall_s']:.2f} s wall, {before['cpu_s']:.2f} s cpu, embree "
                       f"{before['embree_share'] * 100:.0f}%" if before else "")
                print(f"  {size}^2 {n:>2} samples {r['rule']:18s} adaptive {r['adaptive']:4.2f} "
                      f"(refined {r['refined'] * 100:3.0f}%) {r['wall_s']:6.2f} s  cpu {r['cpu_s']:6.2f} s  "
                      f"{r['rays'] / 1e6:6.1f} M rays {r['rays_per_s'] / 1e6:5.2f} M/s  embree {share * 100:4.0f}% "
                      f"(cpu {r['embree_cpu_share'] * 100:3.0f}%)  err {mean:.3f} / {p99:.2f} deg  "
                      f"x{r['vs_blender'] or float('nan'):.2f} Blender recorded  "
                      f"x{r['vs_blender_run'] or float('nan'):.2f} Blender this run  x{r['vs_baseline']:.2f} bare "
                      f"({bare:.2f} s)  load {r['load']:.1f}{was}", flush=True)

    print("\n| size | samples | rule | adaptive (refined) | wall s | cpu s | M rays | M rays/s | in Embree (wall / cpu) "
          "| err mean / p99 (deg, vs 64) | bare-Embree s (ceiling) | / bare | / Blender recorded "
          "| / Blender this run | before: wall s / cpu s / in Embree | load |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        blender = f"{r['vs_blender']:.2f}" if r["vs_blender"] is not None else "-"
        blender_run = f"{r['vs_blender_run']:.2f}" if r["vs_blender_run"] is not None else "-"
        b = r["before"]
        before = f"{b['wall_s']:.2f} / {b['cpu_s']:.2f} / {b['embree_share'] * 100:.0f}%" if b else "-"
        print(f"| {r['size']}² | {r['samples']} | {r['rule']} | {r['adaptive']:g} ({r['refined'] * 100:.0f}%) | "
              f"{r['wall_s']:.2f} | {r['cpu_s']:.2f} | "
              f"{r['rays'] / 1e6:.1f} | {r['rays_per_s'] / 1e6:.2f} | {r['embree_share'] * 100:.0f}% / "
              f"{r['embree_cpu_share'] * 100:.0f}% | {r['err_mean']:.3f} / {r['err_p99']:.2f} | {r['bare_s']:.2f} | "
              f"{r['vs_baseline']:.2f} | {blender} | {blender_run} | {before} | {r['load']:.1f} |")

    if args.chart:
        chart(rows, args.chart, args.reference_samples)
    if args.peak_size and not args.quick:
        for adaptive in tolerances:
            peak = peak_child(args.peak_size, 4, rules[0], args.threads, adaptive)
            print(f"\npeak memory {args.peak_size}² @ 4 samples ({rules[0]}, adaptive {adaptive:g}): "
                  f"{peak['peak_mib']:.0f} MiB (before the bake {peak['rss_before_mib']:.0f} MiB), "
                  f"{peak['wall_s']:.1f} s, {peak['rays'] / 1e6:.0f} M rays")


def chart(rows, path, reference_samples):
    """Wall time against mean error (vs the reference bake), one panel a map size, one line per
    adaptive tolerance through the sample counts (the full S x S bake is tolerance 0), for the
    first rule of the run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sizes = sorted({r["size"] for r in rows})
    fig, axes = plt.subplots(1, len(sizes), figsize=(5.5 * len(sizes), 4.2), squeeze=False)
    for ax, size in zip(axes[0], sizes):
        for rule in [rows[0]["rule"]]:
            for adaptive in sorted({r["adaptive"] for r in rows}):
                line = sorted((r for r in rows if r["size"] == size and r["rule"] == rule
                               and (r["adaptive"] == adaptive or r["samples"] == 1)), key=lambda r: r["samples"])
                if adaptive and len(line) < 2:
                    continue
                label = f"adaptive {adaptive:g}°" if adaptive else "S x S rays in every texel"
                ax.plot([r["wall_s"] for r in line], [r["err_mean"] for r in line], "o-" if adaptive else "s--",
                        label=label)
                for r in line:
                    ax.annotate(f"{r['samples']}", (r["wall_s"], r["err_mean"]), textcoords="offset points",
                                xytext=(4, 4), fontsize=8)
        ax.set_xlabel("wall s (BVH build included)")
        ax.set_ylabel(f"mean angle to the {reference_samples}-sample bake (deg)")
        ax.set_yscale("log")
        ax.set_title(f"bunny normal map {size}², rule {rows[0]['rule']}; S x S annotated", fontsize=10)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    print(f"chart: {path}")


if __name__ == "__main__":
    main()
