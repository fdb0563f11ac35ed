"""Shadow-map bench: the seed's shadow-mapping "resolution problem", measured against baker's
ray-traced sun shadows in a light map. A comparison, not a user option: baker bakes with shadow rays.

Scene: configs/lightmap.yaml's courtyard (Spot and the bunny on the ground plane), lit by one hard
sun only (angle 0, no sky, no rect, bounces 0) at a grazing-ish elevation (--elevation, 30 degrees),
so the ground (n.l = sin elevation) and the meshes' flanks are prone to acne. The job runs through
baker.pipeline.run_job at --size (1024; --quick 256).

Reference: the bake's lightmap.exr. Each texel's ray-traced visibility is V_rt = E / (E_perp (n.l)+),
n the texel's shading normal, re-derived the way the job derives it (baker.jobs.lightmap._load /
_atlas, baker.texels.texel_samples, Scene.surface; the points are checked against position.exr). Texels
the job flags as leaks (inside other geometry; filled from neighbours) are recomputed with the same
seed (baker.lighting.irradiance with no lights) and left out.

Shadow maps: orthographic from the sun over the scene's bounds (square, N = 512 .. 4096 texels a
side, texel size s). Depth per texel = the nearest surface along the sun's direction through the
texel centre, found by one Embree ray per texel from the light's image plane (exactly what a
rasteriser sampling at texel centres stores); kept as float32. Lookup: each light-map texel's point
projected into the map, nearest texel (or 2x2 bilinear PCF), shadowed where its depth - bias >
stored depth. Biases, in shadow-map texels' worth of depth (k s): 'const' k s, 'slope' k s tan(theta)
(theta between the geometric normal and the sun, tan clamped at 10), 'world' k s_512 (one fixed depth
at every resolution, as a bias set once in scene units behaves), 'pcf' 2x2 PCF with k s.

Metrics over the texels facing the sun (shading and geometric n.l > 0, not leaks), V in [0, 1]:
  error         mean |V_sm - V_rt| (for 0/1 visibilities: the share of texels that differ), split into
  false shadow  mean (V_rt - V_sm)+  and  false light  mean (V_sm - V_rt)+ ;
  acne          mean (V_rt - V_sm)+ over lit texels farther than ACNE_TEXELS 512-map texels / sin(elevation)
                from any dark texel
                (ray-traced shadow or facing away): false shadow away from every shadow edge;
  peter-panning mean V_sm over contact shadows: shadowed texels whose depth gap (z minus the z of the
                first surface the light sees on the texel's line, i.e. the occluder's lit side) is
                below CONTACT_TEXELS 512-map texels - false light where a shadow should touch its caster.
Both distances are fixed in world units (from the 512 map's texel), so every
resolution is scored on the same texel sets. Times (same run, same machine): the shadow-map build
(rays from the image plane) and lookup against the sun's shadow rays for the same texels
(baker.lighting.irradiance with the sun alone, one Embree occluded call, and the job's own light stage).

    python bench/shadow_map.py [--size 1024] [--quick] [--elevation 30] [--out docs] [--keep DIR]
"""

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from baker.config import load_config
from baker.conventions import orthonormal_basis
from baker.io.images import read_image
from baker.jobs.lightmap import LightmapJob, _atlas, _load
from baker.lighting import Scene, irradiance
from baker.pipeline import run_job
from baker.raycast import EmbreeCaster
from baker.texels import texel_samples

ROOT = Path(__file__).resolve().parents[1]
RESOLUTIONS = [512, 1024, 2048, 4096]
BIASES = [0.0, 0.5, 1.0, 2.0, 4.0]           # shadow-map texels' worth of depth
SLOPE_BIASES = [0.5, 1.0, 2.0]               # times tan(theta)
WORLD_BIASES = [1.0, 2.0, 4.0]               # fixed depth: this many 512-map texels at every resolution
PCF_BIASES = [1.0, 2.0]
TAN_CLAMP = 10.0
ACNE_TEXELS = 4.0      # acne: lit texels farther than this many 512-map texels (over sin elevation) from a dark one
CONTACT_TEXELS = 4.0   # contact shadow: occluder closer than this many 512-map texels (the largest bias at 512)
ROW_BLOCK = 1 << 20    # shadow-map rays per Embree call


# ----------------------------------------------------------------------------------------------- the bake
def make_job(size, elevation, samples):
    """configs/lightmap.yaml's job with one hard sun (the config's azimuth, ``elevation`` degrees up)."""
    config, base = load_config(ROOT / "configs" / "lightmap.yaml")
    job = config.jobs[0]
    old = np.asarray(next(light for light in job.lights if light.type == "sun").direction, np.float64)
    horizontal = old * [1, 0, 1] / np.linalg.norm(old * [1, 0, 1])
    e = np.radians(elevation)
    travel = horizontal * np.cos(e) + np.array([0.0, -np.sin(e), 0.0])
    spec = job.model_dump(mode="json")
    # no denoiser and no seam blending (a budget no bake exceeds): the light map keeps the raw shadow rays
    spec.update(name="shadow_map_bench", size=size, sky=None, bounces=0, samples=samples, light_samples=1,
                denoise=False, verify={**spec["verify"], "seam_p95": 1e30},
                lights=[{"type": "sun", "direction": travel.tolist(), "irradiance": 3.0, "angle": 0.0}])
    return LightmapJob.model_validate(spec), base


def texels(job, base):
    """The job's texels, derived as baker.jobs.lightmap._light derives them."""
    parts = _load(job, {key: base / path for key, path in job.input_files().items()})
    atlas = _atlas(job, parts)
    width, height = job.width_height
    scene = Scene(parts["positions"], parts["faces"], parts["normals"], parts["albedo"], parts["face_object"],
                  EmbreeCaster(parts["positions"], parts["faces"]), uv0=parts["uv0"], textures=parts["textures"])
    face, bary, _ = texel_samples(atlas.uv, atlas.faces, height, width)
    covered = face >= 0
    points, shading, geometric = scene.surface(face[covered], bary[covered], scene.face_normals[face[covered]])
    return scene, covered, face[covered], points, shading, geometric, np.flatnonzero(covered.reshape(-1))


def shadow_rays(scene, points, shading, geometric, ids, sun, seed):
    """Ray-traced sun irradiance of every texel: baker.lighting.irradiance with the sun alone (no sky,
    no hemisphere rays), chunked and threaded as the job's light stage is."""
    return irradiance(scene, points, shading, geometric, ids, [sun], None, bounces=0, samples=0, light_samples=1,
                      seed=seed)[0]


# ----------------------------------------------------------------------------------------------- shadow maps
class LightFrame:
    """Orthographic light space: u, v across the sun's beam, z along its travel direction."""

    def __init__(self, travel, positions):
        self.d = travel / np.linalg.norm(travel)
        t, b = orthonormal_basis(self.d[None])
        self.t, self.b = t[0], b[0]
        uvz = self.project(positions)
        lo, hi = uvz.min(axis=0), uvz.max(axis=0)
        self.side = float((hi[:2] - lo[:2]).max()) * 1.001
        self.u0, self.v0 = (lo[:2] + hi[:2]) / 2 - self.side / 2
        self.z0 = float(lo[2]) - 1.0  # the image plane, in front of everything

    def project(self, points):
        return np.stack([points @ self.t, points @ self.b, points @ self.d], axis=1)


def build_depth(frame, caster, n):
    """(n, n) float32 depth (z of the nearest surface through each texel centre; inf: nothing)."""
    s = frame.side / n
    depth = np.empty(n * n, np.float32)
    centres = frame.u0 + (np.arange(n) + 0.5) * s, frame.v0 + (np.arange(n) + 0.5) * s
    for start in range(0, n * n, ROW_BLOCK):
        flat = np.arange(start, min(start + ROW_BLOCK, n * n))
        row, col = np.divmod(flat, n)
        origins = (centres[0][col, None] * frame.t + centres[1][row, None] * frame.b + frame.z0 * frame.d)
        hit, t, _, _ = caster.intersect(origins, np.broadcast_to(frame.d, origins.shape), 0.0, np.inf)
        depth[flat] = np.where(hit, frame.z0 + t, np.inf)
    return depth.reshape(n, n)


def lookup(depth, frame, uvz, bias, pcf=False):
    """Visibility in [0, 1] of points (u, v, z) against a depth map: nearest texel or 2x2 PCF."""
    n = len(depth)
    x = (uvz[:, 0] - frame.u0) / (frame.side / n)
    y = (uvz[:, 1] - frame.v0) / (frame.side / n)
    z = (uvz[:, 2] - bias).astype(np.float32)
    if not pcf:
        i = np.clip(y.astype(np.int64), 0, n - 1)
        j = np.clip(x.astype(np.int64), 0, n - 1)
        return (z <= depth[i, j]).astype(np.float64)
    x, y = x - 0.5, y - 0.5
    j0, i0 = np.floor(x).astype(np.int64), np.floor(y).astype(np.int64)
    wx, wy = x - j0, y - i0
    visible = np.zeros(len(z))
    for di, dj, w in ((0, 0, (1 - wy) * (1 - wx)), (0, 1, (1 - wy) * wx), (1, 0, wy * (1 - wx)), (1, 1, wy * wx)):
        visible += w * (z <= depth[np.clip(i0 + di, 0, n - 1), np.clip(j0 + dj, 0, n - 1)])
    return visible


# ----------------------------------------------------------------------------------------------- metrics
def score(v_sm, v_rt, sets):
    over = v_sm - v_rt
    facing = sets["facing"]
    return {"error": float(np.abs(over[facing]).mean()),
            "false_shadow": float(np.maximum(-over[facing], 0).mean()),
            "false_light": float(np.maximum(over[facing], 0).mean()),
            "acne": float(np.maximum(-over[sets["far_lit"]], 0).mean()),
            "acne_ground": float(np.maximum(-over[sets["far_lit"] & sets["ground"]], 0).mean()),
            "acne_meshes": float(np.maximum(-over[sets["far_lit"] & ~sets["ground"]], 0).mean()),
            "peter_panning": float(v_sm[sets["contact"]].mean())}


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--size", type=int, default=1024, help="light-map size (texels a side)")
    parser.add_argument("--quick", action="store_true", help="a 256^2 light map")
    parser.add_argument("--elevation", type=float, default=30.0, help="sun elevation, degrees")
    parser.add_argument("--samples", type=int, default=16, help="the job's hemisphere rays (its leak test)")
    parser.add_argument("--out", type=Path, default=ROOT / "docs", help="where the chart goes")
    parser.add_argument("--keep", type=Path, help="keep the bake in this folder (default: a temporary one)")
    args = parser.parse_args()
    size = 256 if args.quick else args.size
    job, base = make_job(size, args.elevation, args.samples)
    sun = job.lights[0]
    print(f"scene: configs/lightmap.yaml objects, one hard sun at {args.elevation:g} deg elevation, "
          f"direction {np.round(sun.direction, 4).tolist()}; light map {size}^2; {os.cpu_count()} cores", flush=True)

    # 1. the ray-traced reference: baker's own bake
    with tempfile.TemporaryDirectory() as scratch:
        out = args.keep or Path(scratch)
        report = run_job(job, base_dir=base, out_dir=out)
        stored = read_image(out / "lightmap.exr").astype(np.float64)
        stored_position = read_image(out / "position.exr").astype(np.float64)
    print(f"bake: {report['counts']}, light stage {report['timings_s']['light']:.2f} s "
          f"({report['metrics']['lightmap']['rays']} rays incl. {job.samples} leak-test rays/texel)")
    scene, covered, face, points, shading, geometric, ids = texels(job, base)
    assert np.array_equal(covered, stored[..., 3] > 0.5), "re-derived coverage differs from the bake's"
    position_error = float(np.abs(stored_position[covered][:, :3] - points).max())
    assert position_error < 1e-4, f"re-derived texel points differ from position.exr by {position_error}"
    toward = -np.asarray(sun.direction) / np.linalg.norm(sun.direction)
    cos_s, cos_g = shading @ toward, geometric @ toward
    _, leaked, _ = irradiance(scene, points, shading, geometric, ids, [], None, bounces=0, samples=job.samples,
                              seed=job.seed)
    e_perp = sun.irradiance
    v_rt = np.where(cos_s > 0, stored[covered][:, 0] / (e_perp * np.maximum(cos_s, 1e-12)), 0.0)

    # the same texels' shadow rays, timed alone (and a check: they reproduce the bake)
    start = time.perf_counter()
    energy = shadow_rays(scene, points, shading, geometric, ids, sun, job.seed)
    rt_seconds = time.perf_counter() - start
    rays = int((cos_s > 0).sum())
    cast = np.flatnonzero(cos_s > 0)  # the same shadow rays in one Embree call (no per-chunk sampling)
    origins = points[cast] + scene.offset * geometric[cast]
    start = time.perf_counter()
    raw_visible = ~scene.caster.occluded(origins, np.broadcast_to(toward, origins.shape), 0.0, np.inf)
    raw_seconds = time.perf_counter() - start
    assert np.array_equal(raw_visible, energy[cast, 0] > 0), "one-call shadow rays differ"
    v_direct = np.where(cos_s > 0, energy[:, 0] / (e_perp * np.maximum(cos_s, 1e-12)), 0.0)
    agrees = np.abs(v_direct - v_rt) < 1e-3
    agree = float(agrees[~leaked].mean())
    kept = ~leaked & agrees  # leaks are filled from neighbours; any other post-processed texel is left out too
    facing = kept & (cos_s > 0) & (cos_g > 0)
    binary = float(((v_rt[facing] < 1e-3) | (v_rt[facing] > 1 - 1e-3)).mean())
    print(f"texels: {covered.sum()} covered, {leaked.sum()} leaks (left out), {facing.sum()} facing the sun "
          f"({((cos_s > 0) != (cos_g > 0))[kept].sum()} with shading and geometric n.l of opposite signs left out); "
          f"bake vs re-cast shadow rays agree on {100 * agree:.3f}% of the other texels; V_rt binary on "
          f"{100 * binary:.3f}%")
    v_rt = np.where(v_rt > 0.5, 1.0, 0.0)

    # the texel sets: far-from-edge lit texels (acne) and contact shadows (peter-panning)
    from scipy.spatial import cKDTree

    frame = LightFrame(np.asarray(sun.direction, np.float64), scene.positions)
    s512 = frame.side / 512
    sin_e = np.sin(np.radians(args.elevation))
    acne_distance, contact_distance = ACNE_TEXELS * s512 / sin_e, CONTACT_TEXELS * s512
    dark = kept & ((cos_s <= 0) | (cos_g <= 0) | (v_rt < 0.5))
    lit = facing & (v_rt > 0.5)
    far_lit = np.zeros(len(points), bool)
    far_lit[lit] = cKDTree(points[dark]).query(points[lit], distance_upper_bound=acne_distance)[0] > acne_distance
    # the depth gap of a shadowed texel: its z minus the z of the first surface the light sees on its line
    # (the occluder's light-facing side: what a shadow map stores there, sampled exactly)
    shadowed = np.flatnonzero(facing & (v_rt < 0.5))
    uvz = frame.project(points)
    origins = points[shadowed] - (uvz[shadowed, 2] - frame.z0)[:, None] * frame.d
    hit, first, _, _ = scene.caster.intersect(origins, np.broadcast_to(frame.d, origins.shape), 0.0, np.inf)
    gap = uvz[shadowed, 2] - (frame.z0 + first)
    contact = np.zeros(len(points), bool)
    contact[shadowed] = hit & (gap < contact_distance)
    sets = {"facing": facing, "far_lit": far_lit, "contact": contact, "ground": scene.face_object[face] == 0}
    print(f"sets: {facing.sum()} facing ({lit.sum()} lit, {len(shadowed)} shadowed); acne set: {far_lit.sum()} lit "
          f"texels > {acne_distance:.4f} from a dark one ({(far_lit & sets['ground']).sum()} on the ground); "
          f"contact set: {contact.sum()} shadowed texels whose depth gap to the occluder's lit side is < "
          f"{contact_distance:.4f}")
    print(f"shadow-map frame: {frame.side:.3f} units a side; texel s = {s512:.5f} (512) .. {frame.side / 4096:.6f} "
          f"(4096); on the ground a texel spans s / sin(elevation) = {1 / sin_e:.2f} s along the sun")

    # 2. shadow maps
    slope = np.minimum(np.sqrt(np.maximum(1 - cos_g ** 2, 0)) / np.maximum(cos_g, 1e-12), TAN_CLAMP)
    variants = ([("const", k) for k in BIASES] + [("slope", k) for k in SLOPE_BIASES]
                + [("world", k) for k in WORLD_BIASES] + [("pcf", k) for k in PCF_BIASES])
    rows, steep = [], {}
    for n in RESOLUTIONS:
        start = time.perf_counter()
        depth = build_depth(frame, scene.caster, n)
        build = time.perf_counter() - start
        s = frame.side / n
        for kind, k in variants:
            bias = k * (s512 if kind == "world" else s) * (slope if kind == "slope" else 1.0)
            start = time.perf_counter()
            v_sm = lookup(depth, frame, uvz, bias, pcf=kind == "pcf")
            seconds = time.perf_counter() - start
            rows.append({"resolution": n, "bias": kind, "k": k, "build_s": build, "lookup_s": seconds,
                         **score(v_sm, v_rt, sets)})
            if kind == "const" and n == RESOLUTIONS[-1]:  # where the false shadows of a constant bias lie
                wrong = facing & (v_rt > 0.5) & (v_sm < 0.5)
                steep[k] = (int(wrong.sum()), float((slope[wrong] > np.sqrt(2) * k).mean()) if wrong.any() else 0.0)
        print(f"  {n}^2 depth map built in {build:.2f} s ({n * n} rays)", flush=True)

    # 3. the figures
    print(f"\nray-traced sun shadows of the same texels: {rt_seconds:.3f} s ({rays} shadow rays, "
          f"{rays / rt_seconds / 1e6:.2f} M rays/s, baker.lighting.irradiance with the sun alone); the same rays in one "
          f"Embree occluded call {raw_seconds:.3f} s ({rays / raw_seconds / 1e6:.2f} M rays/s); the job's light stage "
          f"{report['timings_s']['light']:.2f} s")
    print(f"\n{'map':>5} {'bias':>10} {'error %':>8} {'f.shadow':>8} {'f.light':>8} {'acne %':>7} {'ground':>7} "
          f"{'meshes':>7} {'peter %':>8} {'build s':>8} {'lookup s':>8}")
    for r in rows:
        label = f"{r['bias']} {r['k']:g}"
        print(f"{r['resolution']:>5} {label:>10} {100 * r['error']:8.3f} {100 * r['false_shadow']:8.3f} "
              f"{100 * r['false_light']:8.3f} {100 * r['acne']:7.3f} {100 * r['acne_ground']:7.3f} "
              f"{100 * r['acne_meshes']:7.3f} {100 * r['peter_panning']:8.2f} {r['build_s']:8.2f} {r['lookup_s']:8.3f}")
    print(f"\nfalse shadows of a constant bias at {RESOLUTIONS[-1]}^2 on texels steeper than the planar bound "
          "(tan theta > sqrt 2 k: nearest-texel depth error up to s tan theta / sqrt 2 exceeds k s):")
    for k, (count, share) in steep.items():
        print(f"  const {k:g}: {count} texels, {100 * share:.1f}% of them steeper")
    print("\nlog-log slope against resolution, 512 -> 4096 (-1: ~ 1/N; 0: no gain), and 512 / 4096:")
    print(f"{'bias':>10} {'error':>14} {'false shadow':>14} {'false light':>14}")
    for kind, k in variants:
        chosen = [r for r in rows if r["bias"] == kind and r["k"] == k]
        cells = []
        for key in ("error", "false_shadow", "false_light"):
            values = np.maximum([r[key] for r in chosen], 1e-9)
            fit = np.polyfit(np.log(RESOLUTIONS), np.log(values), 1)[0]
            cells.append(f"{fit:+.2f} ({values[0] / values[-1]:4.1f}x)")
        print(f"{kind + ' ' + format(k, 'g'):>10} " + " ".join(f"{c:>14}" for c in cells))
    args.out.mkdir(parents=True, exist_ok=True)
    chart(rows, variants, args.out / "lightmap_shadow_map_chart.png", size, args.elevation)
    print(json.dumps({"size": size, "elevation": args.elevation, "rt_seconds": rt_seconds, "rt_rays": rays,
                      "rt_one_call_seconds": raw_seconds,
                      "light_stage_s": report["timings_s"]["light"], "facing": int(facing.sum()),
                      "far_lit": int(far_lit.sum()), "contact": int(contact.sum()),
                      "acne_distance": acne_distance, "contact_distance": contact_distance}))


def chart(rows, variants, path, size, elevation):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(16, 6))
    styles = {"const": "-", "slope": "--", "world": "-.", "pcf": ":"}
    colours = plt.cm.viridis(np.linspace(0, 0.9, len(BIASES)))
    colour = {k: c for k, c in zip(BIASES, colours)}
    for kind, k in variants:
        chosen = [r for r in rows if r["bias"] == kind and r["k"] == k]
        label = {"const": f"bias {k:g} s", "slope": f"slope {k:g} s tan", "world": f"fixed {k:g} s(512)",
                 "pcf": f"PCF 2x2, bias {k:g} s"}[kind]
        for ax, key in zip(axes, ("error", "acne", "peter_panning")):
            ax.plot(RESOLUTIONS, [100 * r[key] for r in chosen], styles[kind], marker="o", ms=4,
                    color=colour[k], label=label)
    first = [r for r in rows if r["bias"] == "slope" and r["k"] == 2.0]
    axes[0].plot(RESOLUTIONS, [100 * first[0]["error"] * 512 / n for n in RESOLUTIONS], color="grey", lw=4, alpha=0.3,
                 label="~ 1/N")
    titles = ["shadow-edge error: texels differing from the ray tracer (%)",
              "acne: lit texels far from an edge, falsely shadowed (%)",
              "peter-panning: contact-shadow texels falsely lit (%)"]
    for ax, title in zip(axes, titles):
        ax.axhline(0, color="k", lw=1.5, label="ray traced (reference)")
        ax.set_xscale("log", base=2)
        ax.set_yscale("symlog", linthresh=0.01, linscale=0.5)  # linear through 0 (the ray tracer), log above
        ax.set_ylim(-0.002, 150)
        ax.set_xticks(RESOLUTIONS, [f"{n}²" for n in RESOLUTIONS])
        ax.set_xlabel("shadow-map resolution")
        ax.set_title(title, fontsize=10)
        ax.grid(alpha=0.3)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=8, fontsize=8, frameon=False)
    fig.suptitle(f"Shadow map vs ray-traced sun shadows, courtyard light map {size}², sun at {elevation:g}° "
                 "(s = one shadow-map texel at that resolution, s(512) = one 512² texel)")
    fig.tight_layout(rect=(0, 0.1, 1, 1))
    fig.savefig(path, dpi=110)
    print(f"chart: {path}")


if __name__ == "__main__":
    main()
