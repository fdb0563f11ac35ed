"""Unwrap and tangent-frame timings (issue 2). Prints figures; not a test.

    python bench/bench_foundation.py [--repeat 3]

- xatlas time against face count (spot low 5.9k, spot high 23k, bunny high 69k faces), with the
  cost per 1k faces as a ratio to the smallest mesh: where xatlas stops scaling linearly.
- spherical unwrap and tangent frames on the same meshes, with their ratio to the time trimesh takes
  to compute vertex normals on the same mesh (a vectorised pass over the faces measured in the same run).
Times are medians over --repeat runs, in seconds, on whatever machine runs this.
"""

import argparse
import statistics
import time
from pathlib import Path

import trimesh

from baker.errors import UnwrapError
from baker.io.mesh import load_mesh
from baker.mesh import smooth_normals
from baker.tangents import compute_tangents
from baker.unwrap import unwrap_spherical, unwrap_xatlas

ROOT = Path(__file__).resolve().parents[1] / "sample_meshes"
MESHES = {"spot low": ROOT / "spot/spot_triangulated.obj", "spot high": ROOT / "spot/spot_highres_remesh.obj",
          "bunny high": ROOT / "bunny/stanford-bunny_full.obj"}


def median_time(fn, repeat):
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times), result


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    print(f"{'mesh':<11} {'faces':>7} {'normals(trimesh)':>17} {'spherical':>10} {'tangents':>9} "
          f"{'tan/base':>8} {'xatlas':>8} {'xatlas s/1k faces':>18} {'vs smallest':>11}")
    per_kface_first = None
    for name, path in MESHES.items():
        mesh = load_mesh(path)
        faces = len(mesh.faces)
        base, _ = median_time(lambda: trimesh.Trimesh(mesh.positions, mesh.faces, process=False).vertex_normals, args.repeat)
        normals = smooth_normals(mesh.positions, mesh.faces)
        t_sph, layout = median_time(lambda: unwrap_spherical(mesh.positions, mesh.faces), args.repeat)
        n = normals[layout.vertex_map]
        p = mesh.positions[layout.vertex_map]
        t_tan, _ = median_time(lambda: compute_tangents(p, layout.faces, n, layout.uv), args.repeat)
        try:
            t_xa, _ = median_time(lambda: unwrap_xatlas(mesh.positions, mesh.faces, chart={}, pack={"resolution": 2048},
                                                        timeout_s=600, source=name), 1)
            per_kface = t_xa / faces * 1000
            per_kface_first = per_kface_first or per_kface
            xa = f"{t_xa:8.2f} {per_kface:18.3f} {per_kface / per_kface_first:10.2f}x"
        except UnwrapError as exc:
            xa = f"  failed: {str(exc).split(':')[1].strip()[:40]}"
        print(f"{name:<11} {faces:7d} {base:17.4f} {t_sph:10.4f} {t_tan:9.4f} {t_tan / base:7.1f}x {xa}")


if __name__ == "__main__":
    main()
