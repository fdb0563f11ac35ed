"""Cone-map speed: relaxed and conservative cone maps at 1024² and 2048² (the same-run ratio
2048 / 1024 is the scaling), against a brute-force search measured on a sample of texels in the
same run (every cell for each sampled texel, extrapolated to the map), and the whole `baker run`
of a 1024² relaxed cone map from a height image, as the user waits for it.

    python bench/bench_cone.py            # 1024 and 2048, and the baker run
    python bench/bench_cone.py --quick    # 256 and 512 only (a smoke run)

Fields: a seeded smooth noise (Gaussian-filtered, sigma = size / 128, normalised to [0, 1]) and
the synthetic thin-wall / step field (baker.relief.synthetic_field(256), tiled). Times are the
median of 3 runs after one warm-up (numba compiled and cached).
"""

import argparse
import math
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import numpy as np
from scipy.ndimage import gaussian_filter

from baker import relief
from baker.io.images import write_image

ROOT = Path(__file__).resolve().parents[1]


def noise(size, seed=0):
    field = gaussian_filter(np.random.default_rng(seed).random((size, size)), size / 128.0, mode="wrap")
    return (field - field.min()) / (field.max() - field.min())


def synthetic(size):
    tile = relief.synthetic_field(256)
    return np.tile(tile, (size // 256, size // 256))


def median_time(work, repeats=3):
    """(median wall seconds, median CPU seconds over all threads) of ``repeats`` runs. On a shared
    machine the wall time depends on the load; CPU seconds / 2 estimates an idle 2-core run."""
    times = []
    for _ in range(repeats):
        start, cpu = time.perf_counter(), time.process_time()
        work()
        times.append((time.perf_counter() - start, time.process_time() - cpu))
    return tuple(float(x) for x in np.median(np.array(times), axis=0))


def brute_force_seconds(depth, samples=64, seed=0):
    """Seconds a brute-force conservative search (every cell against every texel, numpy) would take
    for the whole map, from ``samples`` texels timed in this run."""
    height, width = depth.shape
    cells = np.minimum(np.minimum(depth, np.roll(depth, -1, 1)), np.minimum(np.roll(depth, -1, 0), np.roll(depth, (-1, -1), (0, 1))))
    rows, cols = np.mgrid[0:height, 0:width]
    rng = np.random.default_rng(seed)
    picks = rng.integers(0, [height, width], size=(samples, 2))
    start = time.perf_counter()
    for i, j in picks:  # the bench's baseline: deliberately the naive O(texels^2) search
        dx = np.maximum(0.0, np.maximum(cols - (j + 0.5), (j - 0.5) - (cols + 1)))
        dy = np.maximum(0.0, np.maximum(rows - (i + 0.5), (i - 0.5) - (rows + 1)))
        higher = depth[i, j] - cells
        with np.errstate(divide="ignore", invalid="ignore"):
            np.min(np.where(higher > 0, np.hypot(dx, dy) / higher, np.inf))
    return (time.perf_counter() - start) / samples * height * width


def baker_run_seconds(size):
    """Wall time of `baker run` (a new process: imports, numba cache load, the bake, the writes)
    for a relaxed cone map from a size² height image."""
    with tempfile.TemporaryDirectory() as folder:
        folder = Path(folder)
        write_image(folder / "h.png", 1.0 - noise(size), fmt="png16")
        (folder / "low.obj").write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nf 1/1 2/2 3/3\nf 1/1 3/3 4/4\n")
        (folder / "bake.yaml").write_text(textwrap.dedent("""\
            jobs:
              - name: cone
                type: bake
                low: low.obj
                size: 8
                maps: {cone: {kind: relaxed, tiling: wrap, height: h.png}}
            """))
        start = time.perf_counter()
        done = subprocess.run([sys.executable, "-m", "baker", "run", str(folder / "bake.yaml"), "--quiet"],
                              capture_output=True, text=True)
        seconds = time.perf_counter() - start
        if done.returncode != 0:
            raise SystemExit(done.stdout + done.stderr)
        return seconds


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    sizes = (256, 512) if args.quick else (1024, 2048)
    relief.cone_ratios(noise(64), kind="relaxed", tiling="wrap")  # compile / load the cache
    results = {}
    print(f"{'field':10} {'kind':13} {'size':>5} {'wall s':>8} {'cpu s':>8}")
    for name, make in (("noise", noise), ("synthetic", synthetic)):
        for kind in ("conservative", "relaxed"):
            for size in sizes:
                depth = make(size)
                wall, cpu = median_time(lambda: relief.cone_ratios(depth, kind=kind, tiling="wrap"),
                                        repeats=3 if size <= sizes[0] else 2)
                results[name, kind, size] = wall, cpu
                print(f"{name:10} {kind:13} {size:5d} {wall:8.2f} {cpu:8.2f}", flush=True)
    small, large = sizes
    print(f"\nscaling {large}² / {small}² (same run; {(large / small) ** 2:.0f}x the texels): wall, cpu")
    for name in ("noise", "synthetic"):
        for kind in ("conservative", "relaxed"):
            (w1, c1), (w2, c2) = results[name, kind, small], results[name, kind, large]
            print(f"  {name:10} {kind:13} {w2 / w1:.2f}x  {c2 / c1:.2f}x")
    brute = brute_force_seconds(noise(small))
    print(f"\nbrute force (every cell per texel, numpy, {small}², extrapolated from 64 texels): {brute:.0f} s = "
          f"{brute / results['noise', 'conservative', small][0]:.0f}x the conservative pyramid search "
          f"({math.log10(float(small) ** 4):.1f} log10 texel pairs)")
    if not args.quick:
        print(f"\nbaker run, relaxed cone map from a {small}² height image (whole process): {baker_run_seconds(small):.2f} s")


if __name__ == "__main__":
    main()
