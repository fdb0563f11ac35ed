"""Benchmark: a hard-edged asset baked by baker (defaults and the old conventions) and by Blender
Cycles in the same run, all scored by one closed-form check.

    python bench/hard_edges.py                   # baker rows only
    BPY_PYTHON=~/.venvs/bpy/bin/python python bench/hard_edges.py    # with Blender (../shared/anchors/blender)

The asset (built here, no files shipped): a thin slab with rounded edges, 2 x 0.5 x 0.08 units,
edge radius 0.03 (the high-poly, ~15k faces, its file normals the closed-form ones: normalize(p - c),
c = p clamped to the inner box), onto its bounding box with hard edges (the low-poly: 12
triangles, split normals in the file, no UVs). baker's defaults unwrap the box with xatlas (which
now cuts charts along the hard edges); every row then bakes those same UVs (`uv: keep` on
box_uv.obj, which Blender reads too) with the same ray distances (front = back = 4% of the
diagonal; Blender: cage extrusion = front, max ray distance = front + back), 1024^2, padding 16.

The score, independent of both tools: at every covered texel centre, the point of the low-poly
there, the ray along its face normal, the rounded box's closed-form normal where that ray meets it
(texels whose ray misses it, near the corners, are left out), against the map decoded through the
face's frame from its UV derivatives (T = normalize(dP/du), B = w N x T: MikkTSpace's on a flat
face). Printed: mean, p95, p99, share over 30 deg; `baker verify` on each map (Blender's copied
into a baker output folder, so the same checks read it), its seam_p95 and the seam metric of
before (the two sides' angle alone, no high-poly jump); and the whole process wall time of each
row (baker: `baker run`, start to exit; Blender: bake.py, start to exit: import, bake, save), with
the ratio to baker's defaults measured in this run.
"""

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
BLENDER = ROOT.parent / "shared" / "anchors" / "blender" / "bake.py"
HALF = np.array([1.0, 0.25, 0.04])  # the slab's half extents
RADIUS = 0.03
SIZE = 1024


def slab(path, spacing=0.02, bevel_steps=4):
    """The high-poly: the box surface gridded (finer over the bevels), pushed onto the rounded box;
    OBJ with v, vn (closed form) and f."""
    inner = HALF - RADIUS
    axes = [np.concatenate([np.linspace(-h, -i, bevel_steps + 1),
                            np.linspace(-i, i, max(2, int(round(2 * i / spacing))) + 1)[1:-1],
                            np.linspace(i, h, bevel_steps + 1)]) for h, i in zip(HALF, inner)]
    positions, faces = [], []
    for k in range(3):
        j1, j2 = [j for j in range(3) if j != k]
        a, b = np.meshgrid(axes[j1], axes[j2], indexing="xy")
        n1, n2 = len(axes[j1]), len(axes[j2])
        cell = (np.arange(n1 - 1)[None, :] + n1 * np.arange(n2 - 1)[:, None]).ravel()
        quads = np.concatenate([np.stack([cell, cell + 1, cell + n1 + 1], 1), np.stack([cell, cell + n1 + 1, cell + n1], 1)])
        for sign in (-1.0, 1.0):
            p = np.zeros((a.size, 3))
            p[:, j1], p[:, j2], p[:, k] = a.ravel(), b.ravel(), sign * HALF[k]
            # outward winding: (j1, j2, k) is right-handed for k = 0, 2 and left-handed for k = 1
            flip = (sign < 0) != (k == 1)
            faces.append((quads[:, ::-1] if flip else quads) + sum(len(q) for q in positions))
            positions.append(p)
    positions, faces = np.concatenate(positions), np.concatenate(faces)
    _, welded = np.unique(np.round(positions, 12), axis=0, return_inverse=True)
    welded = welded.reshape(-1)
    box = np.zeros((welded.max() + 1, 3))
    box[welded] = positions
    centre = np.clip(box, -inner, inner)
    normals = (box - centre) / np.linalg.norm(box - centre, axis=1, keepdims=True)
    lines = [f"v {x:.9f} {y:.9f} {z:.9f}" for x, y, z in centre + RADIUS * normals]
    lines += [f"vn {x:.9f} {y:.9f} {z:.9f}" for x, y, z in normals]
    lines += [f"f {a}//{a} {b}//{b} {c}//{c}" for a, b, c in welded[faces] + 1]
    Path(path).write_text("\n".join(lines) + "\n")
    return len(faces)


def box(path):
    """The low-poly: the slab's bounding box, four vertices and one vn a side (hard edges), no UVs."""
    vertices, normals, faces = [], [], []
    for k in range(3):
        j1, j2 = [j for j in range(3) if j != k]
        for sign in (-1.0, 1.0):
            corners = np.zeros((4, 3))
            corners[:, j1] = np.array([-1, 1, 1, -1]) * HALF[j1]
            corners[:, j2] = np.array([-1, -1, 1, 1]) * HALF[j2]
            corners[:, k] = sign * HALF[k]
            if (sign > 0) == (k == 1):  # wind outward
                corners = corners[::-1]
            vertices += [f"v {x:g} {y:g} {z:g}" for x, y, z in corners]
            normals.append("vn " + " ".join(f"{sign if j == k else 0:g}" for j in range(3)))
            side, first = len(normals), len(vertices) - 3
            faces += [f"f {first}//{side} {first + 1}//{side} {first + 2}//{side}",
                      f"f {first}//{side} {first + 2}//{side} {first + 3}//{side}"]
    Path(path).write_text("\n".join(vertices + normals + faces) + "\n")


def write_uv_obj(glb, path):
    """The baked low-poly (mesh.glb: positions, UVs, normals per vertex) as an OBJ for the other rows."""
    from baker.io.gltf import read_glb

    low = read_glb(glb)
    lines = [f"v {x:.9f} {y:.9f} {z:.9f}" for x, y, z in low["positions"]]
    lines += [f"vt {u:.9f} {v:.9f}" for u, v in low["uv"]]
    lines += [f"vn {x:.9f} {y:.9f} {z:.9f}" for x, y, z in low["normals"]]
    lines += [f"f {a}/{a}/{a} {b}/{b}/{b} {c}/{c}/{c}" for a, b, c in low["faces"] + 1]
    Path(path).write_text("\n".join(lines) + "\n")


def closed_form(points, normals):
    """The rounded box's normal where the line through each low-poly point along its (axis) face
    normal meets it, and whether it does."""
    inner = HALF - RADIUS
    axis = np.argmax(np.abs(normals), axis=1)
    excess = np.maximum(np.abs(points) - inner, 0.0)
    excess[np.arange(len(points)), axis] = 0.0
    rest = RADIUS**2 - (excess**2).sum(axis=1)
    expected = np.sign(points) * excess
    expected[np.arange(len(points)), axis] = np.sign(normals[np.arange(len(points)), axis]) * np.sqrt(np.maximum(rest, 0))
    return expected / RADIUS, rest > 0


def texel_samples(low_uv_obj):
    """Every covered texel centre of the layout: (row, col, point, face normal, T, B)."""
    from baker.io.mesh import load_mesh

    low = load_mesh(low_uv_obj)
    rows, cols, points, frames = [], [], [], []
    for face in low.faces:  # 12 triangles
        p, uv = low.positions[face], low.uv[face]
        pixel = np.column_stack([uv[:, 0] * SIZE, (1 - uv[:, 1]) * SIZE])
        lo, hi = np.floor(pixel.min(0)).astype(int), np.ceil(pixel.max(0)).astype(int)
        x, y = np.meshgrid(np.arange(lo[0], hi[0]) + 0.5, np.arange(lo[1], hi[1]) + 0.5)
        e1, e2 = pixel[1] - pixel[0], pixel[2] - pixel[0]
        det = e1[0] * e2[1] - e1[1] * e2[0]
        dx, dy = x.ravel() - pixel[0, 0], y.ravel() - pixel[0, 1]
        w1, w2 = (dx * e2[1] - dy * e2[0]) / det, (e1[0] * dy - e1[1] * dx) / det
        inside = (w1 >= 0) & (w2 >= 0) & (w1 + w2 <= 1)
        w1, w2 = w1[inside], w2[inside]
        points.append(p[0] + w1[:, None] * (p[1] - p[0]) + w2[:, None] * (p[2] - p[0]))
        rows.append(y.ravel()[inside].astype(int))
        cols.append(x.ravel()[inside].astype(int))
        # the face's frame from its UV derivatives: dP/du, dP/dv
        d1, d2 = uv[1] - uv[0], uv[2] - uv[0]
        inverse = np.linalg.inv(np.array([[d1[0], d1[1]], [d2[0], d2[1]]]))
        dp_du, dp_dv = inverse @ np.stack([p[1] - p[0], p[2] - p[0]])
        n = np.cross(p[1] - p[0], p[2] - p[0])
        n /= np.linalg.norm(n)
        t = dp_du / np.linalg.norm(dp_du)
        b = np.sign(np.dot(np.cross(n, t), dp_dv)) * np.cross(n, t)
        frames.append(np.repeat(np.stack([t, b, n])[None], len(w1), axis=0))
    return np.concatenate(rows), np.concatenate(cols), np.concatenate(points), np.concatenate(frames)


def score(normal_png, samples):
    """Angles (degrees) between the decoded map and the closed form at the texel centres that meet it."""
    from baker.io.images import read_image

    rows, cols, points, frames = samples
    colour = read_image(normal_png)[rows, cols, :3].astype(np.float64) * 2 - 1
    decoded = np.einsum("nk,nkc->nc", colour, frames)
    decoded /= np.linalg.norm(decoded, axis=1, keepdims=True)
    expected, hit = closed_form(points, frames[:, 2])
    cos = np.clip((decoded * expected).sum(1), -1, 1)
    return np.degrees(np.arccos(cos))[hit]


def baker_run(folder, name, job):
    config = folder / f"{name}.yaml"
    config.write_text(yaml.safe_dump({"output": "out", "jobs": [{"name": name, "type": "bake", **job}]}))
    began = time.perf_counter()
    subprocess.run([sys.executable, "-m", "baker", "run", str(config)], check=True, capture_output=True)
    return time.perf_counter() - began, folder / "out" / name


def verify_map(folder, name, job, normal_png=None):
    """baker verify of job ``name``'s outputs (with another tool's normal.png in place of baker's):
    (seam_p95 with the high-poly's jump, failed metrics) and the seam metric without it."""
    from baker.bakes.normal import seam_check
    from baker.config import load_config
    from baker.io.gltf import read_glb
    from baker.io.images import read_image, read_metadata, write_image
    from baker.pipeline import verify_job

    out = folder / "out" / name
    if normal_png is not None:
        copy = folder / "out" / f"{name}_copy"
        shutil.copytree(out, copy, dirs_exist_ok=True)
        metadata = read_metadata(out / "normal.png")
        write_image(copy / "normal.png", read_image(normal_png)[..., :3], fmt="png16", metadata=metadata)
        out = copy
    config, base_dir = load_config(folder / f"{name}.yaml")
    result = verify_job(config.jobs[0], base_dir=base_dir, out_dir=out)
    normal = result["metrics"]["normal"]
    old = seam_check(read_glb(out / "mesh.glb"), read_image(out / "normal.png"), space="tangent", convention="opengl")
    failed = [f"{c['metric']} {c['value']:.3g} > {c['budget']:g}" for c in result["checks"] if not c["passed"]]
    return normal["seam_p95_deg"], old["seam_p95_deg"], failed


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=Path("/tmp/baker_bench_hard_edges"))
    args = parser.parse_args()
    folder = args.out
    shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir(parents=True)
    high_faces = slab(folder / "slab.obj")
    box(folder / "box.obj")
    diagonal = float(np.linalg.norm(2 * HALF))
    front = 0.04 * diagonal
    print(f"slab: {high_faces} faces, half extents {HALF.tolist()}, edge radius {RADIUS}; box low-poly 12 faces; "
          f"rays {front:.4f} each way (4% of the diagonal); {SIZE}^2")

    # baker's defaults unwrap the box with xatlas; every row bakes those UVs
    common = {"high": "slab.obj", "size": SIZE, "maps": {"normal": {}}}
    seconds, out = baker_run(folder, "xatlas", {**common, "low": "box.obj", "uv": {"method": "xatlas"}})
    report = json.loads((out / "report.json").read_text())
    print(f"xatlas on the hard-edged box: {report['counts']['uv_charts']} charts, "
          f"{report['counts'].get('hard_edge_patches', 1)} hard-edge patches, "
          f"{report['metrics']['hard_edges_in_charts']} hard edges inside charts ({seconds:.2f} s whole run)")
    write_uv_obj(out / "mesh.glb", folder / "box_uv.obj")
    samples = texel_samples(folder / "box_uv.obj")

    keep = {**common, "low": "box_uv.obj", "uv": {"method": "keep"}}
    rows = [("baker, defaults (file normals, high and low)", "defaults", keep),
            ("baker, the old default (high smooth, split at 60 deg)", "old",
             {**keep, "maps": {"normal": {"high_normals": "smooth", "sharp_angle": 60}}}),
            ("baker, high_normals: smooth (no split)", "smooth", {**keep, "maps": {"normal": {"high_normals": "smooth"}}})]
    results = []
    for label, name, job in rows:
        seconds, out = baker_run(folder, name, job)
        results.append((label, score(out / "normal.png", samples), seconds, verify_map(folder, name, job)))
    python = os.environ.get("BPY_PYTHON")
    if python and BLENDER.exists():
        began = time.perf_counter()
        subprocess.run([python, str(BLENDER), "--high", str(folder / "slab.obj"), "--low", str(folder / "box_uv.obj"),
                        "--out", str(folder / "blender"), "--res", str(SIZE), "--maps", "normal", "--normal-samples", "16",
                        "--extrusion", str(front), "--max-ray", str(2 * front), "--margin", "16"],
                       check=True, capture_output=True)
        seconds = time.perf_counter() - began
        results.append(("Blender Cycles 5.2.4, defaults (16 samples)", score(folder / "blender" / "normal.png", samples),
                        seconds, verify_map(folder, "defaults", keep, folder / "blender" / "normal.png")))
    else:
        print("(no Blender row: set BPY_PYTHON to a python with bpy, see ../shared/anchors/blender/README.md)")

    base = results[0][2]
    print("\n| bake | mean | p95 | p99 | > 30° | baker verify: seam_p95 (old metric) | failed | whole run s | vs baker defaults |")
    print("|---|---|---|---|---|---|---|---|---|")
    for label, error, seconds, (seam, old, failed) in results:
        print(f"| {label} | {error.mean():.2f}° | {np.percentile(error, 95):.2f}° | {np.percentile(error, 99):.2f}° | "
              f"{100 * (error > 30).mean():.2f}% | {seam:.1f}° ({old:.1f}°) | {'; '.join(failed) or 'passes'} | "
              f"{seconds:.2f} | {seconds / base:.2f}x |")
    print(f"\n{len(results[0][1])} texels scored (covered, their ray meets the rounded box)")


if __name__ == "__main__":
    main()
