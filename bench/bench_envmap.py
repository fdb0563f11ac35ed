"""Environment-map bench: GGX specular error per mip vs wall time by method, SH9 vs direct irradiance.

Prints figures and ratios against a baseline measured in the same run (no timed assertions):
- specular baseline: filtered importance sampling with 1024 samples (the usual count);
- irradiance baseline: SH9.
Writes docs/envmap_specular_chart.png, docs/envmap_specular_mips.png, docs/envmap_irradiance_chart.png
and the raw figures to docs/envmap_bench.json.

Errors: per texel |out - ref|_1 / |ref|_1 over RGB, averaged with solid-angle weights over a fixed
random set of texels per mip (all texels of the small mips). References: mip > 0, the brute-force
texel sum over every source texel (specular.prefilter_reference); mip 0, the area average of the
bilinearly reconstructed source over the texel (16 x 16 sub-texels); irradiance, the brute-force
sum of max(0, n.l) L dw over every source texel.

Times: 'spectral' is timed on the full 256^2 9-mip chain (mip 0 resample included). 'importance'
and 'dense' cost the same per texel wherever the texel is, so they are timed on the measured
texels and scaled to the full chain's texel count (marked 'extrapolated'); mip 0 is the same
resample for every method and is added to each.

    python bench/bench_envmap.py [--texels 400] [--hdri rooitou_park ...] [--out docs]
"""

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

from baker.envmap import irradiance as irr
from baker.envmap import projections as proj
from baker.envmap import specular as spec
from baker.envmap.resample import CubeMap, EquirectMap, resample
from baker.io.images import read_image

ROOT = Path(__file__).resolve().parents[1]
HDRI_DIR = ROOT.parent / "shared" / "data" / "hdri"
HDRIS = ["rooitou_park", "studio_small_03", "potsdamer_platz"]
SIZE, MIPS = 256, 9
IMPORTANCE_SAMPLES = [256, 1024, 4096]
TIMING_TEXELS = 1024  # texels per mip on which importance sampling is timed


def texel_subset(size, count, rng):
    """Flat texel indices of an N x N cube to measure: all if <= count, else a fixed random set."""
    total = 6 * size * size
    return np.arange(total) if total <= count else np.sort(rng.choice(total, size=count, replace=False))


def relative_errors(estimate, reference):
    return np.abs(estimate - reference).sum(axis=1) / np.maximum(np.abs(reference).sum(axis=1), 1e-300)


def mip0_reference(env, flat, size, supersample=16):
    """Area average of the bilinear source over each texel: (R, 3) float64."""
    face, rest = np.divmod(flat, size * size)
    rows, cols = np.divmod(rest, size)
    offsets = (np.arange(supersample) + 0.5) / supersample
    ob, oa = np.meshgrid(offsets, offsets, indexing="ij")
    s = (cols[:, None] + oa.ravel()[None]) / size
    t = (rows[:, None] + ob.ravel()[None]) / size
    dirs = proj.face_st_to_dir(face[:, None], s, t)
    weight = proj.cube_st_jacobian(s, t)
    values = env.sample_level(dirs.reshape(-1, 3), 0).reshape(dirs.shape[:2] + (3,)).astype(np.float64)
    return (values * weight[..., None]).sum(axis=1) / weight.sum(axis=1)[:, None], (face, rows, cols)


def bench_hdri(name, texels, seed=0):
    print(f"\n=== {name} ===", flush=True)
    env = EquirectMap(read_image(HDRI_DIR / f"{name}_1k.hdr"))
    env.texels(0)  # the texel table is shared by every reference below; build it outside the timings
    rng = np.random.default_rng(seed)
    roughness = spec.mip_roughness(MIPS)
    sizes = [SIZE >> m for m in range(MIPS)]
    subsets = [texel_subset(n, texels, rng) for n in sizes]
    weights = [np.tile(proj.cube_texel_solid_angles(n).ravel(), 6)[sub] for n, sub in zip(sizes, subsets)]
    # 1. references
    start = time.perf_counter()
    references = []
    ref0, (face0, rows0, cols0) = mip0_reference(env, subsets[0], SIZE)
    references.append(ref0)
    for m in range(1, MIPS):
        dirs = proj.cube_texel_dirs(sizes[m]).reshape(-1, 3)[subsets[m]]
        references.append(spec.prefilter_reference(env, dirs, roughness[m]))
    box_constant = spec.box_reference(env, face0, rows0, cols0, SIZE)
    print(f"references: {time.perf_counter() - start:.1f} s", flush=True)

    def errors_of(mips):
        return [float(np.average(relative_errors(mips[m].reshape(-1, 3)[subsets[m]].astype(np.float64), references[m]), weights=weights[m]))
                for m in range(MIPS)]

    results = {}
    # 2. spectral: the full chain, timed end to end (median of 3)
    times = []
    for _ in range(3):
        start = time.perf_counter()
        base = resample(env, "cube", SIZE)
        mips, info = spec.prefilter_specular(env, size=SIZE, mips=MIPS, base=base)
        times.append(time.perf_counter() - start)
    start = time.perf_counter()
    resample(env, "cube", SIZE)
    base_time = time.perf_counter() - start
    errors = errors_of(mips)
    results["spectral"] = {"time_s": float(np.median(times)), "times_s": times, "errors": errors, "extrapolated": False,
                           "band_limits": info["band_limits"]}
    mip0_error_constant = float(np.average(relative_errors(base.reshape(-1, 3)[subsets[0]].astype(np.float64), box_constant), weights=weights[0]))
    print(f"spectral: full chain {np.median(times):.2f} s (median of 3; mip 0 resample {base_time:.2f} s), band limits {info['band_limits']}")
    print(f"mip 0 vs the piecewise-constant box average instead: {100 * mip0_error_constant:.2f}%")
    cube = CubeMap(base)
    # 3. importance sampling and dense, scaled to the full chain. Importance is timed on at least
    #    TIMING_TEXELS texels per mip (the measured subset plus more), so per-call overhead is not
    #    multiplied up; dense rows cost O(source texels) each, so the subset suffices.
    methods = [(f"importance {s}", "importance", s) for s in IMPORTANCE_SAMPLES] + [("dense", "dense", None)]
    timing_sets = []
    for m in range(MIPS):
        total = 6 * sizes[m] ** 2
        extra = np.setdiff1d(rng.permutation(total)[:TIMING_TEXELS], subsets[m])
        timing_sets.append(np.concatenate([subsets[m], extra[: max(0, TIMING_TEXELS - len(subsets[m]))]]))
    for label, method, samples in methods:
        elapsed, errors = 0.0, [results["spectral"]["errors"][0]]
        for m in range(1, MIPS):
            flat = timing_sets[m] if method == "importance" else subsets[m]
            dirs = proj.cube_texel_dirs(sizes[m]).reshape(-1, 3)[flat]
            start = time.perf_counter()
            if method == "importance":
                values = spec.prefilter_importance(cube, dirs, roughness[m], samples=samples, seed=seed, texel_ids=flat)
            else:
                values = spec.prefilter_dense(cube, dirs, roughness[m])
            elapsed += (time.perf_counter() - start) * (6 * sizes[m] ** 2) / len(flat)
            values = values[: len(subsets[m])]
            errors.append(float(np.average(relative_errors(values.astype(np.float64), references[m]), weights=weights[m])))
        results[label] = {"time_s": elapsed + base_time, "errors": errors, "extrapolated": True}
        print(f"{label}: {elapsed + base_time:.1f} s (extrapolated), worst mip {100 * max(errors[1:]):.2f}%", flush=True)
    # 4. irradiance
    irr_dirs = proj.cube_texel_dirs(32).reshape(-1, 3)
    irr_weights = np.tile(proj.cube_texel_solid_angles(32).ravel(), 6)
    irr_subset = texel_subset(32, 600, rng)
    irr_reference = irr.irradiance_reference(env, irr_dirs[irr_subset])
    irradiance = {}
    for method in ("sh9", "direct", "auto"):
        times = []
        for _ in range(3):
            start = time.perf_counter()
            values, info = irr.compute_irradiance(env, irr_dirs, method=method)
            times.append(time.perf_counter() - start)
        error = irr.relative_error(values[irr_subset], irr_reference, irr_weights[irr_subset])
        irradiance[method] = {"time_s": float(np.median(times)), "error": error, "used": info["method"], "min": float(values.min()),
                              "checks": info.get("checks")}
    return {"specular": results, "irradiance": irradiance, "mip0_error_vs_constant_box": mip0_error_constant,
            "roughness": [float(r) for r in roughness], "texels_per_mip": [int(len(s)) for s in subsets]}


def print_tables(figures):
    for name, data in figures.items():
        print(f"\n--- {name}: specular mean relative error per mip (%), full-chain time, ratios vs importance 1024 ---")
        base = data["specular"]["importance 1024"]
        print(f"{'method':16s} {'time s':>8s} {'t/base':>7s}  " + " ".join(f"m{m}(r={r:.2f})" for m, r in enumerate(data["roughness"])) + "  max/base")
        for label, result in data["specular"].items():
            mark = "*" if result["extrapolated"] else " "
            ratio = max(result["errors"][1:]) / max(base["errors"][1:])
            print(f"{label:16s} {result['time_s']:7.2f}{mark} {result['time_s'] / base['time_s']:7.3f}  "
                  + " ".join(f"{100 * e:10.3f}" for e in result["errors"]) + f"  {ratio:8.4f}")
        print("  (* = extrapolated from the measured texels)")
        print(f"--- {name}: irradiance (face 32) mean relative error vs brute force, ratios vs sh9 ---")
        base = data["irradiance"]["sh9"]
        for method, result in data["irradiance"].items():
            print(f"{method:8s} used {result['used']:8s} {100 * result['error']:8.3f}%  {result['time_s']:6.3f} s  "
                  f"error/sh9 {result['error'] / base['error']:7.4f}  time/sh9 {result['time_s'] / base['time_s']:6.2f}  min {result['min']:.4g}")


def charts(figures, out_dir):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(figures)
    # specular, per mip: error vs full-chain wall time, one panel per (HDRI, mip)
    fig, axes = plt.subplots(len(names), MIPS, figsize=(2.3 * MIPS, 2.4 * len(names)), squeeze=False, sharex=True)
    for row, name in enumerate(names):
        for m in range(MIPS):
            ax = axes[row, m]
            for index, (label, result) in enumerate(figures[name]["specular"].items()):
                ax.scatter(result["time_s"], 100 * max(result["errors"][m], 1e-4), s=18, color=f"C{index}",
                           label=label + (" (extrap.)" if result["extrapolated"] else ""))
            ax.axhline(2.0, color="grey", ls="--", lw=0.8)
            ax.axvline(10.0, color="grey", ls=":", lw=0.8)
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.set_title(f"{name[:12]} m{m} r={figures[name]['roughness'][m]:.2f}", fontsize=7)
            ax.tick_params(labelsize=6)
            if m == 0:
                ax.set_ylabel("mean rel. error %", fontsize=7)
            if row == len(names) - 1:
                ax.set_xlabel("chain wall s", fontsize=7)
    axes[0, 0].legend(fontsize=5, loc="lower left")
    fig.suptitle("GGX prefilter, 256² x 9 mips from a 1024x512 HDRI, 2 cores: error per mip vs wall time "
                 "(dashed: 2% target, dotted: 10 s; mip 0 is the same resample for every method)", fontsize=9)
    fig.tight_layout()
    fig.savefig(out_dir / "envmap_specular_chart.png", dpi=110)
    plt.close(fig)
    # specular: error per mip
    fig, axes = plt.subplots(1, len(names), figsize=(5 * len(names), 4.2), squeeze=False)
    for ax, name in zip(axes[0], names):
        for label, result in figures[name]["specular"].items():
            ax.plot(range(MIPS), [100 * max(e, 1e-6) for e in result["errors"]], marker="o", label=label)
        ax.axhline(2.0, color="grey", ls="--", lw=0.8)
        ax.set_yscale("log")
        ax.set_xlabel("mip (roughness = mip/8)")
        ax.set_ylabel("mean relative error %")
        ax.set_title(name)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out_dir / "envmap_specular_mips.png", dpi=110)
    plt.close(fig)
    # irradiance
    fig, ax = plt.subplots(figsize=(7, 4))
    methods = ["sh9", "direct", "auto"]
    width = 0.25
    for k, method in enumerate(methods):
        ax.bar(np.arange(len(names)) + (k - 1) * width, [100 * figures[n]["irradiance"][method]["error"] for n in names], width,
               label=method)
    ax.axhline(1.0, color="grey", ls="--", lw=0.8)
    ax.set_yscale("log")
    ax.set_xticks(range(len(names)), names)
    ax.set_ylabel("mean relative error % vs brute force")
    ax.set_title("Irradiance, 32² cube: SH9 vs direct vs auto (dashed: 1%)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out_dir / "envmap_irradiance_chart.png", dpi=110)
    plt.close(fig)


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--texels", type=int, default=400, help="texels measured per mip (all for smaller mips)")
    parser.add_argument("--hdri", nargs="*", default=HDRIS)
    parser.add_argument("--out", default=str(ROOT / "docs"))
    parser.add_argument("--charts-from", help="redraw the charts from an envmap_bench.json instead of measuring")
    args = parser.parse_args()
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    if args.charts_from:
        figures = json.loads(Path(args.charts_from).read_text())["figures"]
        print_tables(figures)
        charts(figures, out_dir)
        return
    print(f"cores: {os.cpu_count()}, load average at start: {os.getloadavg()}")
    figures = {name: bench_hdri(name, args.texels) for name in args.hdri}
    print_tables(figures)
    print(f"\nload average at end: {os.getloadavg()}")
    (out_dir / "envmap_bench.json").write_text(json.dumps({"load_average_end": os.getloadavg(), "figures": figures}, indent=1))
    charts(figures, out_dir)
    print(f"wrote {out_dir}/envmap_specular_chart.png, envmap_specular_mips.png, envmap_irradiance_chart.png, envmap_bench.json")


if __name__ == "__main__":
    main()
