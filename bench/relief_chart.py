"""The parallax family measured where it fails: per method, the hit-position error and the share of
rays that tunnel (stand above the surface beyond the first hit: they crossed a feature; parallax,
which does not march: its offset lands more than a texel past the first hit),
against height fetches per ray, at view angles 0, 45, 70 and 85 degrees from the normal, on the
bunny's baked height map and on the synthetic thin-wall / steep-step field. The reference is the
exact first intersection with the bilinear surface (baker.relief.first_hits).

    python bench/relief_chart.py                     # bakes the bunny's height map (512², ~1-2 min)
    python bench/relief_chart.py --height FILE.png   # or uses a height image
Writes docs/relief_chart.png and docs/relief_chart.json and prints the table.

Rays: 2000 per angle and field, seeded (baker.relief.view_rays); relief depth 5% of the map's side
for the bunny (25.6 texels), 16 texels for the synthetic 256² field. The error is the 3D distance
from the reported hit to the exact one in texels (depth scaled to texels by the relief depth).
Cone maps are computed from the stored depth and read back through their 16-bit encoding.
"""

import argparse
import json
import subprocess
import sys
import tempfile
import textwrap
from pathlib import Path

import numpy as np

from baker import relief
from baker.bakes.cone import quantise
from baker.io.images import read_image

ROOT = Path(__file__).resolve().parents[1]
ANGLES = (0.0, 45.0, 70.0, 85.0)
FETCHES = (4, 8, 16, 32, 64, 128)
RAYS = 2000


def bunny_height(size=512):
    with tempfile.TemporaryDirectory() as folder:
        folder = Path(folder)
        meshes = ROOT / "sample_meshes" / "bunny"
        (folder / "bake.yaml").write_text(textwrap.dedent(f"""\
            jobs:
              - name: bunny
                type: bake
                low: {meshes / 'bunny_low_1k_uv.obj'}
                high: {meshes / 'stanford-bunny_full.obj'}
                size: {size}
                supersample: 1
                maps: {{height: }}
            """))
        done = subprocess.run([sys.executable, "-m", "baker", "run", str(folder / "bake.yaml"), "--quiet"],
                              capture_output=True, text=True)
        if done.returncode != 0:
            raise SystemExit(done.stdout + done.stderr)
        return read_image(folder / "out" / "bunny" / "height.png")[..., 0].astype(np.float64)


def measure(depth, tiling, depth_texels):
    """{method: {angle: {"error": [...], "past": [...]}}} over FETCHES (parallax: one value)."""
    ratios = {kind: relief.decode_ratios(relief.encode_ratios(relief.cone_ratios(depth, kind=kind, tiling=tiling),
                                                              depth.shape, fmt="png16"), depth.shape)
              for kind in ("conservative", "relaxed")}
    table = {}
    for method in relief.METHODS:
        table[method] = {}
        for k, angle in enumerate(ANGLES):
            rays = relief.view_rays(depth.shape, count=RAYS, angle_deg=angle, depth_texels=depth_texels, seed=k)
            reference = relief.first_hits(depth, rays, tiling=tiling)
            scale = np.hypot(np.hypot(rays[:, 2], rays[:, 3]), depth_texels)  # texels per unit of s
            errors, past = [], []
            for fetches in (1,) if method == "parallax" else FETCHES:
                found, above = relief.march(method, depth, rays, fetches=fetches, tiling=tiling,
                                            ratios=ratios["conservative" if method == "cone" else "relaxed"])
                error = np.abs(found - reference) * scale
                if method == "parallax":  # no march: its one offset lands past the first hit
                    beyond = (found - reference) * scale > 1.0
                else:  # it stood above the surface beyond the first hit: crossed a feature
                    beyond = relief.tunnelled(above, reference)
                errors.append(float(np.mean(error)))
                past.append(float(np.mean(beyond)))
            table[method][str(int(angle))] = {"error": errors, "past": past}
    return table


def chart(results, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fields = list(results)
    figure, axes = plt.subplots(2 * len(fields), len(ANGLES), figsize=(4.2 * len(ANGLES), 3.2 * 2 * len(fields)),
                                sharex=True)
    colours = dict(zip(relief.METHODS, plt.rcParams["axes.prop_cycle"].by_key()["color"]))
    for f, field in enumerate(fields):
        for a, angle in enumerate(ANGLES):
            for row, metric, label in ((2 * f, "error", "mean hit error (texels)"), (2 * f + 1, "past", "share tunnelled")):
                axis = axes[row, a]
                for method in relief.METHODS:
                    values = results[field][method][str(int(angle))][metric]
                    if method == "parallax":
                        axis.axhline(values[0], color=colours[method], linestyle="--", label=method)
                    else:  # steep and pom march the same layers: their tunnel shares coincide
                        axis.plot(FETCHES, values, marker="o", color=colours[method], label=method,
                                  linestyle=":" if method == "pom" and metric == "past" else "-")
                axis.set_xscale("log", base=2)
                if metric == "error":
                    axis.set_yscale("symlog", linthresh=1e-3)
                else:  # symlog: the relaxed map's 0.2-1% shows next to the layers' tens of percent
                    axis.set_yscale("symlog", linthresh=1e-3)
                    axis.set_ylim(-1e-4, 1.05)
                axis.set_title(f"{field}, {int(angle)}°", fontsize=10)
                if a == 0:
                    axis.set_ylabel(label)
                if row == 2 * len(fields) - 1:
                    axis.set_xlabel("height fetches per ray")
    axes[0, 0].legend(fontsize=8)
    figure.tight_layout()
    figure.savefig(path, dpi=80)


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--height", type=Path, help="a height image instead of baking the bunny's")
    args = parser.parse_args()
    heights = read_image(args.height)[..., 0].astype(np.float64) if args.height else bunny_height()
    bunny = quantise(1.0 - heights, "png16")
    results = {"bunny": measure(bunny, "clamp", 0.05 * max(bunny.shape)),
               "synthetic": measure(relief.synthetic_field(256), "wrap", 16.0)}
    docs = ROOT / "docs"
    (docs / "relief_chart.json").write_text(json.dumps({"fetches": FETCHES, "rays": RAYS, "results": results}, indent=1))
    chart(results, docs / "relief_chart.png")
    for field, table in results.items():
        print(f"\n{field}: mean error (texels) / share tunnelled, at fetches {FETCHES} (parallax: 1)")
        for method, angles in table.items():
            for angle, row in angles.items():
                cells = "  ".join(f"{e:7.3f}/{p:5.3f}" for e, p in zip(row["error"], row["past"]))
                print(f"  {method:9} {angle:>2}°  {cells}")


if __name__ == "__main__":
    main()
