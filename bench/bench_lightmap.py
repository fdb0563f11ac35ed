"""Light-map speed vs accuracy (issue 13). Prints figures and ratios measured in the same run and
writes docs/lightmap_chart.png; not a test.

    python bench/bench_lightmap.py [--size 1024] [--quick] [--no-blender] [--rays-only SAMPLES]
    python bench/bench_lightmap.py --rays-only 64 --config bench/lightmap_dense.yaml  # 92.6k triangles

Scene: configs/lightmap.yaml's job (Spot and the bunny on a ground plane, a sun, a rect light, a
constant sky, 1 bounce), loaded with baker.config.load_config and re-run with size, samples,
light_samples, seed (and denoise) overridden. Work files go to /tmp/baker_lightmap_bench/<size>/.

1. Reference: one bake at the same size, seed 1: 1024 samples / 64 light samples (default, 1024^2),
   4096 / 256 with --quick (256^2); see FULL and QUICK.
2. Sweep: 16, 64, 256 samples (+ 1024 with --quick; light_samples = samples / 16, at least 1), seed 0, each a whole
   `python -m baker run` process (the `baker` command: its first worker starts while the config loads;
   the tree byte-compiled first, as an installed baker is), timed start to exit, with report.json's stage timings; RMSE
   of lightmap.exr against the reference over the covered texels, over the reference's mean. If the
   job has a `denoise` option, the same sweep with denoise: true as a second series.
3. Rays/s: the largest sweep bake's metrics.lightmap.rays / timings_s.light against bare
   EmbreeCaster calls on as many rays of the same kinds (cosine rays from the texels' points about
   their normals for the intersect share, shadow rays to the sun and the rect for the occluded
   share), cast in 64k-ray chunks from baker.parallel.map_chunks with the bake's thread count; then
   timing probes and cProfile on the light stage (a subset of the texels, in this process), and PAIRS
   interleaved pairs of (that light stage, bare intersect_raw/occluded_raw on as many rays of the same split):
   the median of their ratios is the figure the target is judged on (the load falls on both alike),
   per wall second and per CPU second (all threads: steadier when other work shares the cores).
   --rays-only SAMPLES runs only these pairs, on --config's scene if given (its first job).
4. Blender (unless --no-blender): bench/blender_lightmap.py with $BPY_PYTHON (default
   /tmp/bpyvenv/bin/python): its closed-form calibration, then Cycles DIFFUSE bakes of baker's
   scene.glb into the same atlas at 16, 32, 64, 128 samples (--quick: 16, 64, 256), each a whole bpy process; RMSE against
   baker's reference over the texels both bake (see MASK below); baker's time at Blender's RMSE
   interpolated log-log along the sweep.

MASK for every Blender comparison (and the sweep's second RMSE column): covered texels whose centre
lies in a triangle (baker's conservative coverage adds texels of thin charts that Cycles does not
bake), less those inside other geometry by baker's own rule (more than half of 64 cosine rays hit back faces; baker
fills them from their neighbours, Cycles bakes the dark inside), less those Cycles left unbaked
(zero: its rasteriser's edge rule differs on a few chart-border texels).
"""

import argparse
import cProfile
import gc
import io
import json
import os
import pstats
import subprocess
import sys
import time
from pathlib import Path

import numba
import numpy as np
import yaml

from baker.config import load_config
from baker.io.images import read_image
from baker.jobs.lightmap import LightmapJob, _atlas, _load
from baker.conventions import orthonormal_basis
from baker.lighting import Scene, irradiance
from baker.parallel import map_chunks
from baker.raycast import EmbreeCaster, intersect_packets, occluded_packets, packet_buffer
from baker.texels import texel_samples

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "configs/lightmap.yaml"
BLENDER_SCRIPT = ROOT / "bench/blender_lightmap.py"
CHART = ROOT / "docs/lightmap_chart.png"
WORK = Path("/tmp/baker_lightmap_bench")
STAGES = ("load", "atlas", "texels", "light", "fill", "denoise", "seams", "write")
# (reference samples, sweep samples, Blender samples): what fits a few minutes each on 2 cores
FULL = (1024, (16, 64, 256), (16, 32, 64, 128))
QUICK = (4096, (16, 64, 256, 1024), (16, 64, 256))
TARGET_RAYS = 0.85       # bake rays/s >= 0.85 x bare Embree
TARGET_BLENDER = 0.5     # baker <= 0.5 x Blender's time at equal RMSE
PROFILE_TEXELS = 16384   # texels of the in-process light-stage profile
RAY_CHUNK = 65536
PAIRS = 7                # interleaved (light stage, bare Embree) pairs for the rays/s ratio


def light_samples(samples):
    return max(1, samples // 16)


def job_dict(job, base, **override):
    """The job as a YAML-ready dict, mesh paths absolute, with overrides."""
    d = job.model_dump(mode="json")
    for item in d["objects"]:
        item["mesh"] = str((base / item["mesh"]).resolve())
        if isinstance(item["albedo"], str):
            item["albedo"] = str((base / item["albedo"]).resolve())
    d.update(override)
    return d


def baker_run(work, d):
    """One whole `baker run` process: wall seconds, report.json, E (H, W, 3), covered (H, W)."""
    path = work / f"{d['name']}.yaml"
    path.write_text(yaml.safe_dump({"output": str(work / "out"), "jobs": [d]}, sort_keys=False))
    began = time.perf_counter()
    # --force: a bake of this work folder from an earlier tree would otherwise be "up to date" (same baker version)
    done = subprocess.run([sys.executable, "-m", "baker", "run", str(path), "--quiet", "--force"], capture_output=True,
                          text=True)
    wall = time.perf_counter() - began
    if done.returncode != 0:
        raise SystemExit(f"baker run {path} failed:\n{done.stdout}\n{done.stderr}")
    folder = work / "out" / d["name"]
    report = json.loads((folder / "report.json").read_text())
    image = read_image(folder / "lightmap.exr").astype(np.float64)
    return {"wall": wall, "report": report, "E": image[..., :3], "covered": image[..., 3] > 0.5, "folder": folder,
            "samples": d["samples"], "light_samples": d["light_samples"]}


def rel_rmse(e, reference, mask):
    return float(np.sqrt(np.mean((e[mask] - reference[mask]) ** 2)) / reference[mask].mean())


def loglog_time_at(rmse, points):
    """Time at a given RMSE along (rmse, time) points, log-log interpolated; None outside them."""
    points = sorted(points)
    r = np.log([p[0] for p in points])
    t = np.log([p[1] for p in points])
    x = np.log(rmse)
    if x < r[0] or x > r[-1]:
        return None
    return float(np.exp(np.interp(x, r, t)))


def stage_cells(run):
    timings = run["report"]["timings_s"]
    return "  ".join(f"{timings.get(name, 0.0):7.2f}" if name in timings else "      -" for name in STAGES)


# ----------------------------------------------------------------------------- the scene in-process
def cosine_directions(normals, u1, u2):
    """Cosine-weighted directions about unit normals (P, 3) from (P, K) uniforms: (P, K, 3)."""
    t, b = orthonormal_basis(normals)
    r, phi = np.sqrt(u1), 2 * np.pi * u2
    z = np.sqrt(np.maximum(1.0 - u1, 0.0))
    return ((r * np.cos(phi))[..., None] * t[:, None] + (r * np.sin(phi))[..., None] * b[:, None]
            + z[..., None] * normals[:, None])


def scene_texels(job, base, size):
    """What the bake's texels stage computes (same code path): the Scene, points, shading and
    geometric normals and flat ids of the covered texels, the covered mask and at_centre (the
    texel's centre lies in a triangle; the others are conservative coverage of thin charts)."""
    sized = job.model_copy(update={"size": size})
    inputs = {key: base / path for key, path in sized.input_files().items()}
    parts = _load(sized, inputs)
    atlas = _atlas(sized, parts)
    scene = Scene(parts["positions"], parts["faces"], parts["normals"], parts["albedo"], parts["face_object"],
                  EmbreeCaster(parts["positions"], parts["faces"]), uv0=parts["uv0"], textures=parts["textures"])
    face, bary, at_centre = texel_samples(atlas.uv, atlas.faces, size, size)
    covered = face >= 0
    points, shading, geometric = scene.surface(face[covered], bary[covered], scene.face_normals[face[covered]])
    return scene, points, shading, geometric, np.flatnonzero(covered.reshape(-1)), covered, at_centre & covered, parts["sky"]


def inside_geometry(scene, points, shading, geometric, rays=64, seed=5):
    """baker's leak rule with its own rays: more than half of ``rays`` cosine rays hit back faces."""
    rng = np.random.default_rng(seed)
    inside = np.zeros(len(points), bool)
    for a in range(0, len(points), 4096):
        s = slice(a, a + 4096)
        d = cosine_directions(shading[s], rng.random((len(shading[s]), rays)), rng.random((len(shading[s]), rays)))
        o = np.repeat(points[s] + scene.offset * geometric[s], rays, axis=0)
        flat = d.reshape(-1, 3)
        hit, _, face, _ = scene.caster.intersect(o.astype(np.float32), flat.astype(np.float32))
        back = np.zeros(len(flat), bool)
        back[hit] = (scene.face_normals[face[hit]] * flat[hit]).sum(1) > 0
        inside[s] = back.reshape(-1, rays).mean(1) > 0.5
    return inside


def profile_light(job, scene, points, shading, geometric, ids, sky, samples, cprofile=True):
    """The light stage on PROFILE_TEXELS evenly spread texels: with the bake's threads (probes:
    where the thread-seconds go), and (cprofile) single-threaded under cProfile (which functions)."""
    pick = np.linspace(0, len(points) - 1, min(PROFILE_TEXELS, len(points))).astype(np.int64)
    args = (points[pick], shading[pick], geometric[pick], ids[pick], job.lights, sky)
    kwargs = dict(bounces=job.bounces, samples=samples, light_samples=light_samples(samples), seed=0)
    scene.caster.reset_counters()
    threads = os.cpu_count()
    began, cpu = time.perf_counter(), time.process_time()
    _, _, rays = irradiance(scene, *args, **kwargs)
    wall, cpu = time.perf_counter() - began, time.process_time() - cpu
    probe = {"texels": len(pick), "rays": rays, "wall": wall, "cpu": cpu, "threads": threads,
             "rays_by_kind": dict(scene.caster.rays_by_kind)}
    if not cprofile:
        return probe
    profiler = cProfile.Profile()
    began = time.perf_counter()
    profiler.enable()
    irradiance(scene, *args, threads=1, **kwargs)
    profiler.disable()
    probe["wall_1thread"] = time.perf_counter() - began
    text = io.StringIO()
    pstats.Stats(profiler, stream=text).sort_stats("tottime").print_stats(14)
    probe["cprofile"] = text.getvalue()
    return probe


def random_rays(scene, points, shading, geometric, lights, total, split):
    """``total`` rays, ``split`` = {intersect: share, occluded: share}, for bare_embree: cosine rays
    from the texels about their normals (intersect), shadow rays to the lights (occluded; the sun
    unbounded, a rect up to its centre); a pool of at most 2M rays per kind, cycled, in RAY_CHUNK
    chunks. Made once, before any clock starts: a pool made per round allocates ~200 MB of fresh
    memory each time, and the page faults and the kernel's work on them slowed the timed runs after
    it by ~20% (both the bake and the bare calls) and made their rounds noisy."""
    rng = np.random.default_rng(3)
    pool = min(2_000_000, max(total, 1))
    pick = rng.integers(0, len(points), pool)
    origins = (points[pick] + scene.offset * geometric[pick])
    cosine = cosine_directions(shading[pick], rng.random((pool, 1)), rng.random((pool, 1)))[:, 0]
    shadow_dir = np.empty_like(origins)
    shadow_far = np.full(pool, np.inf)
    for k, light in enumerate(lights):
        rows = np.arange(k, pool, len(lights))
        if light.type == "sun":
            shadow_dir[rows] = -np.asarray(light.direction) / np.linalg.norm(light.direction)
        else:
            offset = np.asarray(light.position) - origins[rows]
            shadow_far[rows] = np.linalg.norm(offset, axis=1) * (1 - 1e-6)
            shadow_dir[rows] = offset / shadow_far[rows, None]
    o32, c32, s32 = (np.ascontiguousarray(a, np.float32) for a in (origins, cosine, shadow_dir))
    far32 = shadow_far.astype(np.float32)
    counts = {kind: int(round(total * share)) for kind, share in split.items()}
    jobs = []
    for kind, count in counts.items():
        done, start = 0, 0
        while done < count:
            n = min(RAY_CHUNK, count - done, pool - start)
            jobs.append((kind, slice(start, start + n)))
            done, start = done + n, (start + n) % pool
    return {"jobs": jobs, "o32": o32, "c32": c32, "s32": s32, "far": shadow_far, "far32": far32}


def bare_embree(scene, prepared, raw=False):
    """Bare EmbreeCaster calls on random_rays' rays, in their chunks on map_chunks with
    os.cpu_count() threads, threads=1 per call; raw: through intersect_raw and occluded_raw
    (float32 in, Embree's own outputs: what the light stage calls) instead."""
    o32, c32, s32, far, far32 = (prepared[key] for key in ("o32", "c32", "s32", "far", "far32"))

    def work(item):
        kind, s = item
        if kind == "intersect" and raw:
            return scene.caster.intersect_raw(o32[s], c32[s], np.full(s.stop - s.start, np.inf, np.float32))[0].size
        if kind == "intersect":
            return scene.caster.intersect(o32[s], c32[s], 0.0, np.inf, threads=1)[0].size
        if raw:
            return scene.caster.occluded_raw(o32[s], s32[s], far32[s].copy()).size
        return scene.caster.occluded(o32[s], s32[s], 0.0, far[s], threads=1).size

    scene.caster.reset_counters()
    began, cpu = time.perf_counter(), time.process_time()
    cast = sum(map_chunks(work, prepared["jobs"], threads=os.cpu_count()))
    wall, cpu = time.perf_counter() - began, time.process_time() - cpu
    return {"rays": cast, "wall": wall, "cpu": cpu, "embree": scene.caster.embree_seconds}


def the_bakes_rays(job, scene, points, shading, geometric, ids, samples):
    """Rays like the light stage's own, in its order (the same coherence): per texel its shadow
    rays (light_samples to each sized light, one to the others; towards the sun's direction / the
    light's centre, those the surface faces), then its ``samples`` Sobol' cosine rays keyed as the
    bake keys them; then from each of their hits (untimed pre-pass) one shadow ray per light and one
    cosine ray onwards (bounces >= 1; an any-hit ray, as the bake's last level casts it, when
    bounces is 1). Returns {"intersect": (origins, directions), "occluded": (origins, directions,
    tfar)}, float32."""
    from baker.occlusion import point_keys, sample_unit_square

    def shadow(origin, normal, sized):
        rows, far = [], []
        for light in job.lights:
            count = sized if getattr(light, "angle", 0) or getattr(light, "radius", 0) or light.type == "rect" else 1
            if light.type == "sun":
                d = np.broadcast_to(-np.asarray(light.direction, float) / np.linalg.norm(light.direction), origin.shape)
                t = np.full(len(origin), np.inf)
            else:
                v = np.asarray(light.position, float) - origin
                t = np.linalg.norm(v, axis=1)
                d = v / t[:, None]
            faces = np.einsum("ij,ij->i", normal, d) > 0
            if light.type == "rect" and not light.two_sided:  # a rect sends light to its front only
                faces &= d @ -np.asarray(light.direction, float) > 0
            rows.append(np.repeat(np.flatnonzero(faces), count))
            far.append((d, t * (1 - 1e-6), faces, count))
        order = np.argsort(np.concatenate(rows), kind="stable")  # texel-major, lights in order
        o = np.concatenate([np.repeat(origin[f], c, axis=0) for d, t, f, c in far])[order]
        d = np.concatenate([np.repeat(d[f], c, axis=0) for d, t, f, c in far])[order]
        t = np.concatenate([np.repeat(t[f], c) for d, t, f, c in far])[order]
        return o, d, t

    origin = points + scene.offset * geometric
    u1, u2 = sample_unit_square("sobol", point_keys(0, ids), samples)
    directions = cosine_directions(shading, u1.astype(float), u2.astype(float)).reshape(-1, 3)
    starts = np.repeat(origin, samples, axis=0)
    hit, _, face, bary = scene.caster.intersect(starts, directions)
    at, at_shading, at_side = scene.surface(face[hit], bary[hit], -directions[hit])
    rng = np.random.default_rng(7)
    onward = cosine_directions(at_shading, rng.random((len(at), 1)), rng.random((len(at), 1)))[:, 0]
    at_origin = at + scene.offset * at_side
    first, second = shadow(origin, shading, light_samples(samples)), shadow(at_origin, at_shading, 1)
    f32 = lambda a: np.ascontiguousarray(a, np.float32)
    if job.bounces == 1:
        last = (at_origin, onward, np.full(len(at_origin), np.inf))
        return {"intersect": (f32(starts), f32(directions)),
                "occluded": tuple(f32(np.concatenate([a, b, c])) for a, b, c in zip(first, second, last))}
    return {"intersect": (f32(np.concatenate([starts, at_origin])), f32(np.concatenate([directions, onward]))),
            "occluded": tuple(f32(np.concatenate([a, b])) for a, b in zip(first, second))}


@numba.njit(nogil=True)
def _packets_of(rtc_intersect16, rtc_occluded16, embree_scene, origins, directions, tfar, closest):
    """origins, directions (3, N), tfar float32 traced in packets of 16 (the light stage's calls)."""
    n = origins.shape[1]
    packet = packet_buffer()
    face, b1, b2, blocked = np.empty(n, np.int64), np.empty(n, np.float32), np.empty(n, np.float32), np.empty(n, np.bool_)
    if closest:
        intersect_packets(rtc_intersect16, embree_scene, packet, origins, directions, tfar, n, face, b1, b2, blocked)
    else:
        occluded_packets(rtc_occluded16, embree_scene, packet, origins, directions, tfar, n, blocked)
    return n


def same_ray_jobs(rays, packets=False):
    """The_bakes_rays in RAY_CHUNK chunks for bare_same_rays: (kind, origins, directions, tfar),
    as (R, 3) rows, or (packets) as x, y, z rows laid out as the light stage's packets read them.
    Made once, before any clock starts (see random_rays)."""
    jobs = []
    for kind in ("intersect", "occluded"):
        o, d = rays[kind][0], rays[kind][1]
        far = np.full(len(o), np.inf, np.float32) if kind == "intersect" else rays["occluded"][2]
        for a in range(0, len(o), RAY_CHUNK):
            s = slice(a, a + RAY_CHUNK)
            rows = (np.ascontiguousarray(o[s].T), np.ascontiguousarray(d[s].T)) if packets else (o[s], d[s])
            jobs.append((kind, *rows, far[s]))
    return jobs


def bare_same_rays(scene, jobs, packets=False):
    """Same_ray_jobs cast by bare Embree on map_chunks (os.cpu_count() threads): rtcIntersect1 /
    rtcOccluded1 through intersect_raw / occluded_raw, or (packets) rtcIntersect16 / rtcOccluded16
    on consecutive rays, as the light stage calls them."""
    caster = scene.caster

    def work(item):
        kind, o, d, far = item
        far = far.copy()
        if packets:
            return _packets_of(caster.intersect16, caster.occluded16, caster.scene, o, d, far, kind == "intersect")
        if kind == "intersect":
            return caster.intersect_raw(o, d, far)[0].size
        return caster.occluded_raw(o, d, far).size

    for kind in ("intersect", "occluded"):  # compiled before the clock starts
        first = next(job for job in jobs if job[0] == kind)
        work((kind, *(np.ascontiguousarray(a[:, :64]) if packets else a[:64] for a in first[1:3]), first[3][:64]))
    began, cpu = time.perf_counter(), time.process_time()
    cast = sum(map_chunks(work, jobs, threads=os.cpu_count()))
    return {"rays": cast, "wall": time.perf_counter() - began, "cpu": time.process_time() - cpu}


def interleaved_pairs(job, scene, points, shading, geometric, ids, sky, samples, split, texels, pairs=PAIRS):
    """``pairs`` rounds of (the light stage on the probe texels; bare Embree on as many rays of the same
    split, random texels and directions; bare Embree on the_bakes_rays of the same texels, one ray
    at a time and in packets of 16), in this process, one after the other so that the machine's load
    falls on all alike: rays per wall second and per CPU second (all threads; steadier when other
    work shares the cores) of the bake over each bare run, each round's ratio and the median. The
    target is judged on the bake's own rays against the faster of the two bare calls."""
    pick = np.linspace(0, len(points) - 1, min(PROFILE_TEXELS, len(points))).astype(np.int64)
    rays = the_bakes_rays(job, scene, points[pick], shading[pick], geometric[pick], ids[pick], samples)
    probe = profile_light(job, scene, points, shading, geometric, ids, sky, samples, cprofile=False)
    prepared = {"random rays": random_rays(scene, points, shading, geometric, job.lights, probe["rays"], split),
                "its rays, 1 at a time": same_ray_jobs(rays), "its rays, packets of 16": same_ray_jobs(rays, packets=True)}
    # as in a job's worker (baker.isolate._warm): the imports' objects frozen, so that the garbage
    # collector's full passes over them (9% of a one-thread light stage here, by perf) stay out of
    # the rounds; the worker's light stage shows none
    gc.collect()
    gc.freeze()
    ratios = {(kind, key): [] for kind in ("random rays", "its rays, 1 at a time", "its rays, packets of 16")
              for key in ("wall", "cpu")}
    rates = {kind: [] for kind in ("light stage", "random rays", "its rays, 1 at a time", "its rays, packets of 16")}
    for _ in range(pairs):
        bake = profile_light(job, scene, points, shading, geometric, ids, sky, samples, cprofile=False)
        bares = {"random rays": bare_embree(scene, prepared["random rays"], raw=True),
                 "its rays, 1 at a time": bare_same_rays(scene, prepared["its rays, 1 at a time"]),
                 "its rays, packets of 16": bare_same_rays(scene, prepared["its rays, packets of 16"], packets=True)}
        for (kind, key), values in ratios.items():
            values.append((bake["rays"] / bake[key]) / (bares[kind]["rays"] / bares[kind][key]))
        for kind, run in {"light stage": bake, **bares}.items():
            rates[kind].append(run["rays"] / run["wall"] / 1e6)
    gc.unfreeze()  # collectable again at exit (nanobind reports the OpenImageIO objects it finds alive then)
    print(f"  interleaved in this process, {pairs} rounds: {texels}-texel light stage ({bake['rays']} rays) vs bare "
          f"Embree (the bake's own rays rebuilt: {sum(len(r[0]) for r in rays.values())}):")
    print("    M rays per wall second, by round: " + "; ".join(f"{kind} {', '.join(f'{r:.2f}' for r in values)}"
                                                        for kind, values in rates.items()))
    for (kind, key), values in ratios.items():
        print(f"    vs {kind:24s} per {key:4s} second: ratios {', '.join(f'{r:.3f}' for r in values)}, "
              f"median {np.median(values):.3f}")
    for key in ("wall", "cpu"):
        worst = min(np.median(ratios[(kind, key)]) for kind in ("its rays, 1 at a time", "its rays, packets of 16"))
        verdict = "meets" if worst >= TARGET_RAYS else "misses"
        print(f"  per {key} second, against the faster bare call on its own rays: {worst:.3f} (target >= {TARGET_RAYS}: {verdict})")


# ----------------------------------------------------------------------------- Blender
def blender(bpy_python, glb, spec_path, size, samples, out):
    began = time.perf_counter()
    done = subprocess.run([bpy_python, str(BLENDER_SCRIPT), "bake", "--glb", str(glb), "--scene", str(spec_path),
                           "--res", str(size), "--samples", str(samples), "--out", str(out)], capture_output=True, text=True)
    wall = time.perf_counter() - began
    line = next((l for l in done.stdout.splitlines() if l.startswith("BLENDER_RESULT ")), None)
    if done.returncode != 0 or line is None:
        raise SystemExit(f"Blender bake failed:\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}")
    result = json.loads(line.removeprefix("BLENDER_RESULT "))
    result["wall"] = wall
    result["E"] = read_image(out)[..., :3].astype(np.float64)
    return result


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--size", type=int, default=1024)
    ap.add_argument("--quick", action="store_true", help="256^2, more samples per point (a fast check)")
    ap.add_argument("--no-blender", action="store_true")
    ap.add_argument("--rays-only", type=int, metavar="SAMPLES",
                    help="only the interleaved rays/s pairs, at SAMPLES samples per texel (no reference, sweep, Blender)")
    ap.add_argument("--pairs", type=int, default=PAIRS, help=f"rounds of the rays/s pairs (default {PAIRS})")
    ap.add_argument("--config", type=Path, default=CONFIG,
                    help="the scene's config (its first job), for --rays-only: e.g. bench/lightmap_dense.yaml")
    a = ap.parse_args()
    size = 256 if a.quick else a.size
    reference_samples, sweep, blender_samples = QUICK if a.quick else FULL
    work = WORK / str(size)
    work.mkdir(parents=True, exist_ok=True)
    # byte-compiled as an installed baker is (a checkout under PYTHONDONTWRITEBYTECODE recompiles every process)
    subprocess.run([sys.executable, "-m", "compileall", "-q", str(ROOT / "baker")], check=True)
    if a.config != CONFIG and not a.rays_only:
        ap.error("--config is for --rays-only (the sweep and Blender's scene are configs/lightmap.yaml's)")
    config, base = load_config(a.config)
    job = config.jobs[0]
    has_denoise = "denoise" in LightmapJob.model_fields
    threads = os.cpu_count()
    print(f"baker light map bench: {a.config.resolve().relative_to(ROOT)} job {job.name}, {size}x{size}, bounces {job.bounces}, "
          f"{threads} threads (os.cpu_count()); machine shared: same-run ratios only")

    if a.rays_only:
        scene, points, shading, geometric, ids, _, _, sky = scene_texels(job, base, size)
        probe = profile_light(job, scene, points, shading, geometric, ids, sky, a.rays_only, cprofile=False)
        total = max(sum(probe["rays_by_kind"].values()), 1)
        split = {kind: probe["rays_by_kind"][kind] / total for kind in ("intersect", "occluded")}
        print(f"rays/s at {a.rays_only} samples, {size}^2 ({probe['texels']} texels, split {split}):")
        interleaved_pairs(job, scene, points, shading, geometric, ids, sky, a.rays_only, split, probe["texels"], a.pairs)
        return

    # 1. reference
    ref = baker_run(work, job_dict(job, base, name="reference", size=size, samples=reference_samples,
                                   light_samples=light_samples(reference_samples), seed=1))
    reference, covered = ref["E"], ref["covered"]
    lm = ref["report"]["metrics"]["lightmap"]
    print(f"\nreference: samples {reference_samples}, light_samples {light_samples(reference_samples)}, seed 1: "
          f"{ref['wall']:.1f} s process, light stage {ref['report']['timings_s']['light']:.1f} s, "
          f"{lm['covered_texels']} covered texels, mean E {reference[covered].mean():.4f}, leak_fraction {lm['leak_fraction']:.4f}")

    # the texels in-process (for the mask, bare Embree and the profile)
    scene, points, shading, geometric, ids, covered_here, at_centre, sky = scene_texels(job, base, size)
    position = read_image(ref["folder"] / "position.exr")[..., :3]
    same = covered_here.shape == covered.shape and (covered_here == covered).all()
    gap = float(np.abs(position[covered_here] - points).max()) if same else float("nan")
    print(f"in-process texels: {len(points)}, same coverage as the bake: {same}, max |position.exr - point| {gap:.2e}")
    inside = np.zeros(covered.shape, bool)
    inside[covered_here] = inside_geometry(scene, points, shading, geometric)
    mask = covered & at_centre & ~inside
    print(f"MASK: {int(mask.sum())} texels = covered less {int((covered & ~at_centre).sum())} conservative-coverage "
          f"texels (centre outside every triangle) less {int((covered & at_centre & inside).sum())} inside geometry")

    # 2. sweeps
    series = {"baker": []}
    if has_denoise:
        series["baker + denoise"] = []
    for name in series:
        for samples in sweep:
            run = baker_run(work, job_dict(job, base, name=f"s{samples}{'_dn' if 'denoise' in name else ''}", size=size,
                                           samples=samples, light_samples=light_samples(samples), seed=0,
                                           **({"denoise": True} if "denoise" in name else {})))
            run["rmse"] = rel_rmse(run["E"], reference, covered)
            run["rmse_mask"] = rel_rmse(run["E"], reference, mask)
            series[name].append(run)
    print(f"\nsweep (light_samples = samples / 16; RMSE over the reference's mean; 'masked' = the Blender MASK "
          f"before Cycles' unbaked texels, {int(mask.sum())} texels)")
    print(f"{'series':16s} {'samples':>7s} {'light':>5s} {'process s':>9s}  " + "  ".join(f"{s:>7s}" for s in STAGES)
          + f"  {'rays':>11s} {'Mrays/s':>7s} {'RMSE':>8s} {'masked':>8s}")
    for name, runs in series.items():
        for run in runs:
            m = run["report"]["metrics"]["lightmap"]
            print(f"{name:16s} {run['samples']:7d} {run['light_samples']:5d} {run['wall']:9.2f}  {stage_cells(run)}  "
                  f"{m['rays']:11d} {m['rays_per_s'] / 1e6:7.2f} {run['rmse']:8.4f} {run['rmse_mask']:8.4f}")
    if not has_denoise:
        print("denoising: not available yet (LightmapJob has no 'denoise' option)")
    base_runs = series["baker"]
    for k in range(1, len(base_runs)):
        p, q = base_runs[k - 1], base_runs[k]
        print(f"  {p['samples']} -> {q['samples']} samples: time x{q['wall'] / p['wall']:.2f}, RMSE x{q['rmse'] / p['rmse']:.3f} "
              f"(1/sqrt(N) would be x{np.sqrt(p['samples'] / q['samples']):.3f})")
    top = base_runs[-1]
    print(f"  reference noise: at 1/N variance its own RMSE is ~{top['rmse'] * np.sqrt(top['samples'] / reference_samples):.4f}, "
          f"which inflates the {top['samples']}-sample figure by ~x{np.sqrt(1 + top['samples'] / reference_samples):.3f} (quadrature)")

    # 3. rays/s: the bake vs bare Embree, then where the light stage's time goes
    probe = profile_light(job, scene, points, shading, geometric, ids, sky, top["samples"])
    kinds = probe["rays_by_kind"]
    total = max(sum(kinds.values()), 1)
    split = {"intersect": kinds["intersect"] / total, "occluded": kinds["occluded"] / total}
    bake_rays, bake_light = top["report"]["metrics"]["lightmap"]["rays"], top["report"]["timings_s"]["light"]
    pool = random_rays(scene, points, shading, geometric, job.lights, bake_rays, split)
    bare, bare_raw = bare_embree(scene, pool), bare_embree(scene, pool, raw=True)
    bake_rate, bare_rate = bake_rays / bake_light, bare["rays"] / bare["wall"]
    print(f"\nrays/s, the {top['samples']}-sample bake's light stage vs bare EmbreeCaster ({threads} threads, "
          f"{RAY_CHUNK}-ray chunks; {100 * split['intersect']:.0f}% intersect / {100 * split['occluded']:.0f}% occluded, "
          "as in the bake)")
    print(f"  bake:  {bake_rays:12d} rays in {bake_light:8.2f} s = {bake_rate / 1e6:6.2f} Mrays/s")
    print(f"  bare:  {bare['rays']:12d} rays in {bare['wall']:8.2f} s = {bare_rate / 1e6:6.2f} Mrays/s "
          f"(Embree calls {bare['embree'] / (bare['wall'] * threads):.0%} of the thread-seconds)")
    raw_rate = bare_raw["rays"] / bare_raw["wall"]
    print(f"  bare, through intersect_raw / occluded_raw: {bare_raw['rays']:12d} rays in {bare_raw['wall']:8.2f} s = "
          f"{raw_rate / 1e6:6.2f} Mrays/s")
    for label, rate in (("intersect/occluded", bare_rate), ("intersect_raw/occluded_raw", raw_rate)):
        verdict = "meets" if bake_rate / rate >= TARGET_RAYS else "misses"
        print(f"  ratio bake / bare ({label}) = {bake_rate / rate:.3f} (target >= {TARGET_RAYS}: {verdict})")
    print(f"  in-bake split (counted in the probe run): {kinds}")
    # the same comparison in this process, interleaved so that the machine's load falls on both alike
    interleaved_pairs(job, scene, points, shading, geometric, ids, sky, top["samples"], split, probe["texels"], a.pairs)
    thread_s = probe["wall"] * probe["threads"]
    print(f"\nlight stage probe ({probe['texels']} texels, {top['samples']} samples, {probe['threads']} threads, "
          f"{probe['rays']} rays, {probe['wall']:.2f} s wall = {thread_s:.2f} thread-s, {probe['rays'] / probe['wall'] / 1e6:.2f} Mrays/s; "
          "the rays are traced inside the compiled sampling loops, so Embree's share is not timed apart)")
    print(f"  single-threaded under cProfile: {probe['wall_1thread']:.2f} s; top functions by own time:")
    table = probe["cprofile"]
    print("\n".join("   " + line for line in table[table.index("   ncalls"):].rstrip().splitlines()))

    # 4. Blender
    blender_runs = []
    if not a.no_blender:
        bpy_python = os.environ.get("BPY_PYTHON", "/tmp/bpyvenv/bin/python")
        calibration = work / "calibration.json"
        done = subprocess.run([bpy_python, str(BLENDER_SCRIPT), "calibrate", "--out", str(calibration)],
                              capture_output=True, text=True)
        if done.returncode != 0:
            raise SystemExit(f"Blender calibration failed:\n{done.stderr[-3000:]}")
        print("\nBlender calibration (DIFFUSE, direct + indirect, no colour, x pi; a 32^2 plane, 256 samples):")
        worst = 0.0
        for case in json.loads(calibration.read_text())["cases"]:
            worst = max(worst, max(abs(r - 1) for r in case["ratio"]))
            print(f"  {case['case']:28s} closed form E {case['expected_E'][0]:.4f}  Blender x pi {case['measured_E'][0]:.4f}  "
                  f"ratio {case['ratio'][0]:.4f}")
        print(f"  worst |ratio - 1| = {worst:.4f}" + ("" if worst < 0.01 else "  ** the conversion does not agree **"))
        spec = {"objects": {Path(o.mesh).stem: list(o.albedo) for o in job.objects},
                "lights": [light.model_dump(mode="json") for light in job.lights],
                "sky": list(job.sky.color) if job.sky is not None else None, "bounces": job.bounces}
        spec_path = work / "blender_scene.json"
        spec_path.write_text(json.dumps(spec))
        for samples in blender_samples:
            run = blender(bpy_python, ref["folder"] / "scene.glb", spec_path, size, samples, work / f"blender_{samples}.exr")
            blender_runs.append(run)
        baked = np.all([(run["E"].sum(axis=2) > 0) for run in blender_runs], axis=0)
        both = mask & baked
        print(f"\nBlender Cycles DIFFUSE into the same atlas ({size}^2, {blender_runs[0]['threads']} threads, Blender "
              f"{blender_runs[0]['blender']}); RMSE vs baker's reference over {int(both.sum())} texels "
              f"({int((mask & ~baked).sum())} masked texels Cycles left unbaked, {int((covered & inside).sum())} inside geometry)")
        for name, runs in series.items():
            for run in runs:
                run["rmse_both"] = rel_rmse(run["E"], reference, both)
        curve_wall = [(r["rmse_both"], r["wall"]) for r in base_runs]
        n = np.array([r["samples"] for r in blender_runs], float)
        rmse2 = np.array([rel_rmse(r["E"], reference, both) for r in blender_runs]) ** 2
        (floor2, c), *_ = np.linalg.lstsq(np.stack([np.ones_like(n), 1 / n], 1), rmse2, rcond=None)
        floor = float(np.sqrt(max(floor2, 0.0)))
        cheapest = min(base_runs, key=lambda r: r["wall"])
        print(f"  fit RMSE^2 = b^2 + c/N over Blender's points: b = {floor:.4f} (systematic: does not fall with samples)")
        print(f"{'samples':>7s} {'process s':>9s} {'bake s':>8s} {'RMSE':>8s} {'noise':>8s} {'mean E / ref':>12s}   "
              f"{'baker s at RMSE':>15s} {'ratio':>7s}   {'baker s at noise':>16s} {'ratio':>7s}")
        for run in blender_runs:
            run["rmse"] = rel_rmse(run["E"], reference, both)
            run["noise"] = float(np.sqrt(max(run["rmse"] ** 2 - floor ** 2, 0.0)))
            level = run["E"][both].mean() / reference[both].mean()
            cells = []
            for target in (run["rmse"], run["noise"]):
                at = loglog_time_at(target, curve_wall) if target > 0 else None
                if at is not None:
                    cells.append(f"{at:15.2f} {at / run['wall']:7.3f}")
                elif target > max(p[0] for p in curve_wall):  # baker's cheapest point is already better
                    cells.append(f"{'<= ' + format(cheapest['wall'], '.2f'):>15s} {'<= ' + format(cheapest['wall'] / run['wall'], '.2f'):>7s}")
                else:
                    cells.append(f"{'below the sweep':>15s} {'':7s}")
            print(f"{run['samples']:7d} {run['wall']:9.2f} {run['bake_s']:8.2f} {run['rmse']:8.4f} {run['noise']:8.4f} "
                  f"{level:12.4f}   {cells[0]}   {cells[1]}")
        print("  baker's sweep over the same texels: " + ", ".join(f"{r['samples']}: {r['rmse_both']:.4f} in {r['wall']:.1f} s"
                                                                  for r in base_runs))
        print("  'noise' = sqrt(RMSE^2 - b^2): Blender's error without the systematic part; times are whole processes, "
              "baker's log-log interpolated along its sweep ('<=': baker's cheapest point is already more accurate)")
        print(f"  target: baker <= {TARGET_BLENDER} x Blender's time at equal RMSE (ratio columns: baker / Blender)")

    # chart
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 5))
    for name, runs in series.items():
        ax.plot([r["wall"] for r in runs], [r["rmse"] for r in runs], "o-", label=f"{name} (covered texels)")
        for r in runs:
            ax.annotate(str(r["samples"]), (r["wall"], r["rmse"]), textcoords="offset points", xytext=(4, 4), fontsize=8)
    if blender_runs:
        ax.plot([r["wall"] for r in blender_runs], [r["rmse"] for r in blender_runs], "s--",
                label="Blender Cycles DIFFUSE (masked texels)")
        for r in blender_runs:
            ax.annotate(str(r["samples"]), (r["wall"], r["rmse"]), textcoords="offset points", xytext=(4, 4), fontsize=8)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("wall time of the whole process, s (2 shared cores)")
    ax.set_ylabel(f"RMSE vs {reference_samples}-sample reference / mean E")
    ax.set_title(f"light map {size}x{size}, {job.name}: time vs error")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    chart = CHART if not a.quick else work / "lightmap_chart_quick.png"
    fig.savefig(chart, dpi=120)
    print(f"\nchart: {chart}")


if __name__ == "__main__":
    main()
