"""Mesh maps (world_normal, position, curvature, thickness, bent_normal) on the bunny pair: each
map's stage time and the whole `baker run` it adds to, against a normal-map-only run measured in the
same session; each map's error against a reference bake; and what the GLB's 8-bit dithered texture
costs beside the 16-bit master. Prints figures; not a test.

    python bench/bench_mesh_maps.py [--size 1024] [--maps world_normal,position,curvature,thickness,bent_normal]
        [--reference-samples 512] [--reference-supersample 4] [--work /tmp/baker_mesh_maps]

What it bakes: `stanford-bunny_full.obj` (69k faces) onto the authored UVs of `bunny_low_1k_uv.obj`,
the job's defaults otherwise (supersample 2 with adaptive refinement, 64 rays a texel for thickness
and bent_normal). Each map is its own `baker run` process beside `maps.normal` (the baseline run
bakes the normal map alone), so "run / baseline" is what the map adds where the user waits.
Error, over the covered texels, against a reference bake of the same map: for the sampled maps
(thickness, bent_normal) a --reference-samples bake with another seed (its own noise adds in
quadrature); for the others a --reference-supersample bake with every texel fully supersampled
(adaptive 0). Units: the mean angle in degrees between decoded directions for world_normal and
bent_normal, the RMSE of the stored values otherwise (position: of the box, curvature: of the
encoding, thickness: of `distance`). The closed-form errors are the tests' (docs/mesh_maps.md).
"""

import argparse
import json
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np

from baker.io.images import png_bytes, read_image, write_image

ROOT = Path(__file__).resolve().parents[1]
HIGH = ROOT / "sample_meshes/bunny/stanford-bunny_full.obj"
LOW = ROOT / "sample_meshes/bunny/bunny_low_1k_uv.obj"
MAPS = ["world_normal", "position", "curvature", "thickness", "bent_normal"]
SAMPLED = {"thickness", "bent_normal"}
DIRECTIONS = {"world_normal", "bent_normal"}  # RGB = (n + 1) / 2: compared as angles


def run(work, name, size, maps, seed=0, **fields):
    folder = work / name
    folder.mkdir(parents=True, exist_ok=True)
    config = folder / "bake.yaml"
    config.write_text(textwrap.dedent(f"""\
        output: out
        jobs:
          - name: bunny
            type: bake
            low: {LOW}
            high: {HIGH}
            size: {size}
            seed: {seed}
            maps: {json.dumps(maps)}
        """) + "".join(f"    {key}: {json.dumps(value)}\n" for key, value in fields.items()))
    began = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "baker", "run", str(config), "--force"], capture_output=True, text=True)
    wall = time.perf_counter() - began
    if done.returncode:
        raise SystemExit(f"{name}: baker run failed\n{done.stdout}\n{done.stderr}")
    out = folder / "out" / "bunny"
    return wall, json.loads((out / "report.json").read_text()), out


def map_error(name, image, reference, covered):
    """Mean angle (degrees) between decoded directions, or RMSE of the stored values, over ``covered``."""
    if name in DIRECTIONS:
        a, b = (2.0 * x[covered][:, :3] - 1.0 for x in (image, reference))
        cos = np.sum(a * b, axis=1) / np.maximum(np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1), 1e-12)
        return f"{np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))).mean():.3f} deg"
    return f"{np.sqrt(np.mean((image[covered] - reference[covered]) ** 2)):.5f} RMSE"


def deliverable_cost(out, report):
    """Seconds to write the 16-bit normal map master and to make the GLB's 8-bit dithered PNG from it
    (dither + encode), median of 3, in this process."""
    from baker.delivery import glb_png

    pixels = read_image(out / report["outputs"]["normal"])
    master, deliverable = [], []
    for _ in range(3):
        began = time.perf_counter()
        write_image(out / "bench_master.png", pixels, fmt="png16")
        master.append(time.perf_counter() - began)
        began = time.perf_counter()
        _, data = glb_png("normal", pixels, "png16", {})
        deliverable.append(time.perf_counter() - began)
    plain = png_bytes(np.rint(np.clip(pixels, 0, 1) * 255).astype(np.uint8), colour=None)
    return float(np.median(master)), float(np.median(deliverable)), len(data), len(plain)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=1024)
    parser.add_argument("--maps", default=",".join(MAPS))
    parser.add_argument("--reference-samples", type=int, default=512)
    parser.add_argument("--reference-supersample", type=int, default=4)
    parser.add_argument("--work", type=Path, default=Path("/tmp/baker_mesh_maps"))
    args = parser.parse_args()
    from baker.io.gltf import read_glb
    from baker.texels import coverage_mask

    base_wall, base_report, base_out = run(args.work, "baseline", args.size, {"normal": {}})
    print(f"bunny pair, {args.size}²: baseline `baker run` (normal map only) {base_wall:.1f} s wall, "
          f"project stage {base_report['timings_s']['project']:.2f} s, normal stage (encode, write, GLB texture) "
          f"{base_report['timings_s']['normal']:.2f} s", flush=True)
    master_s, deliverable_s, size_8, size_rounded = deliverable_cost(base_out, base_report)
    print(f"normal map: 16-bit master write {master_s:.2f} s, GLB 8-bit dithered PNG {deliverable_s:.2f} s "
          f"(ratio {deliverable_s / master_s:.2f}); dithered {size_8 / 1e6:.2f} MB vs rounded {size_rounded / 1e6:.2f} MB",
          flush=True)
    low = read_glb(base_out / "mesh.glb")
    print(f"{'map':<13} {'stage s':>8} {'run s':>7} {'run / baseline':>15} {'error vs reference':>22} reference")
    for name in args.maps.split(","):
        wall, report, out = run(args.work, name, args.size, {"normal": {}, name: {}})
        stage = report["timings_s"][name]
        if name in SAMPLED:
            _, _, ref = run(args.work, name + "_ref", args.size,
                            {"normal": {}, name: {"samples": args.reference_samples}}, seed=977)
            what = f"{args.reference_samples} rays, seed 977"
        else:
            _, _, ref = run(args.work, name + "_ref", args.size, {"normal": {}, name: {}},
                            supersample=args.reference_supersample, adaptive=0)
            what = f"supersample {args.reference_supersample}, adaptive 0"
        image = read_image(out / report["outputs"][name]).astype(np.float64)
        reference = read_image(ref / report["outputs"][name]).astype(np.float64)
        covered = coverage_mask(low["uv"], low["faces"], *image.shape[:2])
        error = map_error(name, image, reference, covered)
        print(f"{name:<13} {stage:>8.2f} {wall:>7.1f} {wall / base_wall:>15.2f} {error:>22} {what}", flush=True)


if __name__ == "__main__":
    main()
