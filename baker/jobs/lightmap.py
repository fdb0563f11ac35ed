"""The ``type: lightmap`` job: a static scene's irradiance baked once into one atlas over every
object (the seed's light mapping: display = reflectance x light map), viewable in any glTF viewer.

Stages: load (meshes placed in world space, albedo textures, the sky) -> atlas (one xatlas atlas
over every object, charts never spanning two) -> texels (each covered texel centre's world point
and normals) -> light (baker.lighting.irradiance) -> fill (leaks and padding from neighbours) ->
write. Outputs in the job folder:

    lightmap.exr   float32 linear RGB irradiance E (not divided by pi, no albedo), A = 1 on covered texels
    position.exr   float32 world position of each texel's sample point, A = coverage
    display.png    albedo x E / pi (outgoing Lambertian radiance), sRGB-encoded, dilated
    scene.glb      every object a node with its transform, TEXCOORD_0 (its own UVs) and TEXCOORD_1 (the
                   atlas), a material showing display.png on TEXCOORD_1 with KHR_materials_unlit
"""

from contextlib import nullcontext
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
from pydantic import Field, model_validator

from baker.conventions import linear_to_srgb, srgb_to_linear
from baker.errors import BakerError
from baker.io.gltf import stored_uv
from baker.io.images import read_image, write_image
from baker.io.mesh import load_mesh
from baker.options import MapSize, Strict, width_height
from baker.registry import JobType

Vec3 = tuple[float, float, float]
RGB = tuple[Annotated[float, Field(ge=0)], Annotated[float, Field(ge=0)], Annotated[float, Field(ge=0)]]


class SceneObject(Strict):
    """One mesh placed in the scene: translate, rotate, scale (M = T R S), or a 4x4 matrix."""

    mesh: str = Field(description="Mesh file (OBJ, PLY, STL, OFF, glTF, GLB), relative to the YAML file.")
    translate: Vec3 = Field((0.0, 0.0, 0.0), description="Scene units.")
    rotate: Vec3 = Field((0.0, 0.0, 0.0), description="Degrees, XYZ Euler: about X first, then Y, then Z (R = Rz Ry Rx).")
    scale: float | Vec3 = Field(1.0, description="Uniform, or [sx, sy, sz].")
    matrix: tuple[tuple[float, float, float, float], ...] | None = Field(
        None, description="4x4 row-major object-to-world matrix, instead of translate / rotate / scale.")
    albedo: RGB | str = Field((0.8, 0.8, 0.8), description=(
        "Linear RGB reflectance in [0, 1], or a texture (PNG: sRGB-encoded; EXR/HDR: linear) sampled with the mesh's own UVs."))

    @model_validator(mode="after")
    def _one_placement(self):
        if self.matrix is not None:
            given = {"translate", "rotate", "scale"} & self.model_fields_set
            if given:
                raise ValueError(f"matrix: replaces translate, rotate and scale; leave out {', '.join(sorted(given))}")
            if len(self.matrix) != 4:
                raise ValueError("matrix: 4 rows of 4 numbers (row-major)")
        if not isinstance(self.albedo, str) and max(self.albedo) > 1:
            raise ValueError("albedo: a reflectance above 1 creates energy")
        return self

    def transform(self) -> np.ndarray:
        """(4, 4) object-to-world matrix."""
        if self.matrix is not None:
            return np.asarray(self.matrix, np.float64)
        rx, ry, rz = np.radians(self.rotate)
        cx, sx, cy, sy, cz, sz = np.cos(rx), np.sin(rx), np.cos(ry), np.sin(ry), np.cos(rz), np.sin(rz)
        rotation = (np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]]) @ np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
                    @ np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]]))
        matrix = np.eye(4)
        matrix[:3, :3] = rotation * np.broadcast_to(np.asarray(self.scale, np.float64), (3,))
        matrix[:3, 3] = self.translate
        return matrix


class Sun(Strict):
    """A distant light: ``irradiance`` E on a surface facing it; ``direction`` the way its light travels."""

    type: Literal["sun"]
    direction: Vec3 = (0.0, -1.0, 0.0)
    color: RGB = (1.0, 1.0, 1.0)
    irradiance: float = Field(3.0, ge=0)
    angle: float = Field(0.53, ge=0, lt=180, description="Apparent diameter in degrees (soft shadows); 0 = hard.")


class Point(Strict):
    """A point light of radiant ``intensity`` I (per steradian); ``radius`` > 0 softens its shadows."""

    type: Literal["point"]
    position: Vec3
    color: RGB = (1.0, 1.0, 1.0)
    intensity: float = Field(10.0, ge=0)
    radius: float = Field(0.0, ge=0)


class Spot(Strict):
    """A point light limited to a cone of full angle ``cone`` about ``direction``; the outer ``blend``
    share of the half-angle fades out (smoothstep)."""

    type: Literal["spot"]
    position: Vec3
    direction: Vec3 = (0.0, -1.0, 0.0)
    color: RGB = (1.0, 1.0, 1.0)
    intensity: float = Field(10.0, ge=0)
    cone: float = Field(45.0, gt=0, lt=180, description="Full cone angle, degrees.")
    blend: float = Field(0.1, ge=0, le=1)
    radius: float = Field(0.0, ge=0)


class Rect(Strict):
    """A rectangular area light of ``radiance`` L, centred at ``position``, emitting towards ``direction``
    (and behind it when ``two_sided``); ``size`` along the frame baker.conventions.orthonormal_basis
    builds about the direction."""

    type: Literal["rect"]
    position: Vec3
    direction: Vec3 = (0.0, -1.0, 0.0)
    size: tuple[Annotated[float, Field(gt=0)], Annotated[float, Field(gt=0)]] = (1.0, 0.5)
    color: RGB = (1.0, 1.0, 1.0)
    radiance: float = Field(5.0, ge=0)
    two_sided: bool = False


Light = Annotated[Sun | Point | Spot | Rect, Field(discriminator="type")]


class SkyColor(Strict):
    """A constant sky: radiance L from every direction no geometry blocks."""

    color: RGB


class SkyHDRI(Strict):
    """An equirect HDRI sky (+Y up, +Z at the image centre) times ``intensity``, turned ``rotate`` degrees about +Y."""

    hdri: str
    intensity: float = Field(1.0, ge=0)
    rotate: float = 0.0


class LightmapBudgets(Strict):
    """Budgets for ``baker verify`` of a light map."""

    nan_fraction: float = Field(0.0, ge=0, le=1, description="Share of covered texels that are NaN or infinite.")
    leak_fraction: float = Field(0.02, ge=0, le=1, description="Share of covered texels inside other geometry (filled from neighbours).")
    seam_p95: float = Field(2.0, ge=0, description=(
        "p95 luminance jump across atlas seams over the p95 jump between neighbouring texels inside charts (~1 seamless); "
        "above it the bake blends the seams."))
    noise_rmse: float = Field(0.05, ge=0, description=(
        "RMS difference to a bake with seed + 1, divided by sqrt 2 and by the mean irradiance (relative per-texel noise)."))


class LightmapJob(Strict):
    """Light map of a static scene: direct light with ray-traced shadows, sky and bounces in one atlas."""

    name: str = Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9._-]*$", description="Unique; the job's output folder.")
    type: Literal["lightmap"]
    size: MapSize = Field(1024, description="Atlas size in texels: an int (square) or [width, height].")
    texels_per_unit: float = Field(0.0, ge=0, description="> 0: chart scale in texels per scene unit (size is then the maximum).")
    padding: int = Field(4, ge=0, description="Texels between charts; dilation fills the gaps.")
    seed: int = Field(0, ge=0, description="Equal seeds give bit-identical outputs.")
    objects: list[SceneObject] = Field(min_length=1)
    lights: list[Light] = []
    sky: SkyColor | SkyHDRI | None = Field(None, description="{color: [r, g, b]} or {hdri: file, intensity, rotate}; none = black.")
    bounces: int = Field(1, ge=0, le=16, description="Indirect bounces; 0 = direct light and sky only.")
    samples: int = Field(256, ge=1, le=65536, description="Hemisphere rays per texel (sky and indirect light).")
    light_samples: int = Field(16, ge=1, le=4096, description="Shadow rays per texel per sized light (a sun with an angle, a point or spot with a radius, a rect).")
    denoise: bool = Field(False, description="Intel Open Image Denoise's light-map filter, chart by chart (measure it: bench/bench_lightmap.py).")
    verify: LightmapBudgets = LightmapBudgets()

    @property
    def width_height(self) -> tuple[int, int]:
        return width_height(self.size)

    def input_files(self) -> dict[str, str]:
        files = {}
        for k, item in enumerate(self.objects):
            files[f"objects[{k}].mesh"] = item.mesh
            if isinstance(item.albedo, str):
                files[f"objects[{k}].albedo"] = item.albedo
        if isinstance(self.sky, SkyHDRI):
            files["sky.hdri"] = self.sky.hdri
        return files


# ------------------------------------------------------------------------------------------- the bake
def run(job, run):
    """The stages of a light-map job, recorded in ``run`` (baker.pipeline.JobRun)."""
    with run.stage("load"):
        parts = _load(job, run.inputs)
        run.counts.update(objects=len(job.objects), faces=len(parts["faces"]), vertices=len(parts["positions"]))
    with run.stage("atlas"):
        atlas = _atlas(job, parts)
        run.counts.update(atlas_charts=atlas.counts["xatlas_charts"], atlas_clusters=atlas.counts["xatlas_clusters"],
                          atlas_width=atlas.counts["atlas_width"], atlas_height=atlas.counts["atlas_height"],
                          atlas_scale=atlas.counts.get("atlas_scale", 1.0),
                          atlas_utilization=atlas.counts["xatlas_utilization"])
        run.timings["xatlas"] = atlas.counts["xatlas_s"]
    baked = _light(job, parts, atlas, seed=job.seed, stage=run.stage, progress=run.progress)
    with run.stage("write"):
        _write(job, run, parts, atlas, baked)


def _load(job, inputs):
    """Every object in world space: {positions, faces, normals, uv0, face_object, albedo, textures,
    objects (per object: local positions, normals, uv0, matrix, vertex offset)}, and the sky."""
    from baker.mesh import smooth_normals

    positions, faces, normals, uv0, face_object, albedo, textures, objects = [], [], [], [], [], [], {}, []
    offset = 0
    for k, item in enumerate(job.objects):
        mesh = load_mesh(inputs[f"objects[{k}].mesh"])
        local_normals = mesh.normals if mesh.normals is not None else smooth_normals(mesh.positions, mesh.faces)
        matrix = item.transform()
        if abs(np.linalg.det(matrix[:3, :3])) < 1e-12:
            raise BakerError(f"objects[{k}]: the transform is singular (a scale of 0?)")
        world = mesh.positions @ matrix[:3, :3].T + matrix[:3, 3]
        world_normals = local_normals @ np.linalg.inv(matrix[:3, :3])  # normals transform by the inverse transpose
        world_normals /= np.maximum(np.linalg.norm(world_normals, axis=1, keepdims=True), 1e-300)
        flip = np.linalg.det(matrix[:3, :3]) < 0  # a mirroring transform turns the winding inside out
        local_faces = mesh.faces[:, ::-1] if flip else mesh.faces
        if isinstance(item.albedo, str):
            if mesh.uv is None:
                raise BakerError(f"objects[{k}].albedo: a texture needs UVs, and {mesh.source} has none")
            textures[k] = _albedo_texture(inputs[f"objects[{k}].albedo"])
            colour = (1.0, 1.0, 1.0)
        else:
            colour = item.albedo
        positions.append(world)
        faces.append(local_faces + offset)
        normals.append(world_normals)
        uv0.append(mesh.uv if mesh.uv is not None else np.zeros((len(world), 2)))
        face_object.append(np.full(len(local_faces), k))
        albedo.append(np.tile(np.asarray(colour, np.float64), (len(local_faces), 1)))
        objects.append({"name": Path(item.mesh).stem, "positions": mesh.positions, "normals": local_normals,
                        "uv0": mesh.uv, "matrix": matrix, "offset": offset, "vertices": len(world)})
        offset += len(world)
    sky = None
    if job.sky is not None:
        from baker.lighting import Sky

        sky = Sky(color=job.sky.color) if hasattr(job.sky, "color") else Sky(
            image=read_image(inputs["sky.hdri"])[..., :3], intensity=job.sky.intensity, rotate=job.sky.rotate)
    return {"positions": np.concatenate(positions), "faces": np.concatenate(faces), "normals": np.concatenate(normals),
            "uv0": np.concatenate(uv0), "face_object": np.concatenate(face_object), "albedo": np.concatenate(albedo),
            "textures": textures, "objects": objects, "sky": sky}


def _albedo_texture(path):
    """A texture as linear RGB: PNGs (and other 8/16-bit files) are sRGB-encoded, EXR and HDR linear."""
    pixels = read_image(path)[..., :3].astype(np.float64)
    if Path(path).suffix.lower() in (".exr", ".hdr"):
        return pixels
    return srgb_to_linear(pixels)


def _atlas(job, parts):
    """One xatlas atlas over the whole scene in world space, each object its own xatlas mesh (no
    chart spans two), a large object split into clusters (baker.unwrap.auto_clusters by its face
    count), packed together: uv1 (V', 2), faces (F, 3) into it, vertex_map (V',) into the scene's vertices."""
    from baker.unwrap import unwrap_xatlas

    width, height = job.width_height
    pack = {"resolution": max(width, height), "padding": job.padding, "texels_per_unit": job.texels_per_unit,
            "bilinear": True, "blockAlign": False, "bruteForce": False, "rotate_charts": True}

    fit = None if job.texels_per_unit > 0 else (width, height)
    layout = unwrap_xatlas(parts["positions"], parts["faces"], chart={}, pack=pack, timeout_s=300.0,
                           source=f"{job.name} (the scene)", groups=parts["face_object"], clusters="auto", fit=fit)
    if layout.counts["atlas_count"] > 1:
        raise BakerError(f"{job.name}: at texels_per_unit {job.texels_per_unit:g} the charts need "
                         f"{layout.counts['atlas_count']} atlases of {max(width, height)} texels; "
                         "lower texels_per_unit or raise size")
    layout.uv = stored_uv(layout.uv)  # the UVs scene.glb delivers, bit for bit: verify re-bakes on them
    return layout


def _delivered_atlas(ctx, parts, shape):
    """The atlas scene.glb delivers, as an Unwrap over the scene's faces at the stored map's ``shape``:
    verify re-bakes on the bake's own texels, whatever charts xatlas would make now (a crash retry,
    in the bake or in verify, packs other ones)."""
    from baker.io.gltf import read_scene_atlas
    from baker.unwrap import Unwrap

    path = ctx.out_dir / ctx.report["outputs"].get("mesh", "scene.glb")
    uv, faces = read_scene_atlas(path)
    vertex_map = np.full(len(uv), -1, np.int64)
    if faces.shape == parts["faces"].shape:
        vertex_map[faces] = parts["faces"]
    if faces.shape != parts["faces"].shape or not np.array_equal(vertex_map[faces], parts["faces"]):
        raise BakerError(f"{path}: its {len(faces)} faces do not follow the scene's {len(parts['faces'])}: "
                         "not this job's bake (bake it again)")
    return Unwrap(uv, faces, vertex_map, counts={"atlas_width": shape[1], "atlas_height": shape[0]})


def map_size(job, atlas):
    """(width, height) of the light map: the job's size, or xatlas's atlas with texels_per_unit."""
    if job.texels_per_unit > 0:
        return atlas.counts["atlas_width"], atlas.counts["atlas_height"]
    return job.width_height


def _light(job, parts, atlas, *, seed, stage=None, progress=None):
    """The texels and their light: {E (H, W, 3), position (H, W, 3), covered, valid, albedo (H, W, 3)};
    stage(name): an optional context manager timing each step (baker.pipeline.JobRun.stage)."""
    # numba kernels: off the `baker schema` / `baker --help` path
    from baker.lighting import Scene, blend_seams, inside_closed, irradiance, seam_jumps
    from baker.raycast import EmbreeCaster
    from baker.texels import Dilation, texel_samples

    stage = stage or (lambda name: nullcontext())
    width, height = map_size(job, atlas)
    scene = Scene(parts["positions"], parts["faces"], parts["normals"], parts["albedo"], parts["face_object"],
                  EmbreeCaster(parts["positions"], parts["faces"]), uv0=parts["uv0"], textures=parts["textures"])
    with stage("texels"):
        face, bary, at_centre = texel_samples(atlas.uv, atlas.faces, height, width)
        covered = face >= 0
        face_index, bary_at = face[covered], bary[covered]
        # the atlas faces are the scene's faces, in order, on split vertices
        points, shading, geometric = scene.surface(face_index, bary_at, scene.face_normals[face_index])
        ids = np.flatnonzero(covered.reshape(-1))
    with stage("light"):
        energy, leaked, rays = irradiance(scene, points, shading, geometric, ids, job.lights, parts["sky"],
                                          bounces=job.bounces, samples=job.samples, light_samples=job.light_samples,
                                          seed=seed, progress=progress)
        enclosed = inside_closed(scene, points, geometric, parts["face_object"][face_index])
        leaked |= enclosed
    with stage("fill"):
        valid = covered.copy()
        valid[covered] = ~leaked
        image = np.zeros((height, width, 3))
        image[covered] = energy
        position = np.zeros((height, width, 3))
        position[covered] = points
        albedo = np.zeros((height, width, 3))
        albedo[covered] = scene.albedo_at(face_index, bary_at)
        fill = Dilation(valid).grow(None, within=covered).grow(job.padding)
        image = fill.apply(image)
        albedo = Dilation(covered).grow(job.padding).apply(albedo)
    if job.denoise:
        from baker.lighting import chart_labels, denoise

        with stage("denoise"):
            image = fill.apply(denoise(image, covered, chart_labels(atlas.faces, face)))
    with stage("seams"):
        seam_positions = parts["positions"][atlas.vertex_map]
        seams, texels = seam_jumps(image, seam_positions, atlas.faces, atlas.uv)
        seams["seam_p95_unblended"] = seams["seam_p95"]
        if seams["seam_p95"] > job.verify.seam_p95:
            image = fill.apply(blend_seams(image, covered, texels))
            seams["seam_p95"] = seam_jumps(image, seam_positions, atlas.faces, atlas.uv)[0]["seam_p95"]
    covered_count = int(covered.sum())
    return {"E": image, "position": position, "covered": covered, "valid": valid, "albedo": albedo, "rays": rays,
            "leak_fraction": float(leaked.sum() / max(covered_count, 1)), "covered_texels": covered_count,
            "conservative_texels": int((covered & ~at_centre).sum()), "enclosed_texels": int(enclosed.sum()), **seams}


def _write(job, run, parts, atlas, baked):
    from baker.io.gltf import write_scene_glb

    out = run.out_dir
    alpha = baked["covered"][..., None].astype(np.float32)
    from baker.io.html import write_thumbnail

    maps = {"lightmap.exr": (np.concatenate([baked["E"], alpha], axis=2), "exr32",
                             "irradiance E, linear RGB (not divided by pi), A = coverage"),
            "position.exr": (np.concatenate([baked["position"], alpha], axis=2), "exr32",
                             "world position of the texel's sample point, A = coverage"),
            "display.png": (linear_to_srgb(baked["albedo"] * baked["E"] / np.pi), "png8", "albedo x E / pi, sRGB")}
    for file, (pixels, fmt, encoding) in maps.items():
        write_image(out / file, pixels, fmt=fmt, metadata={"baker:map": Path(file).stem, "baker:encoding": encoding},
                    colour="srgb" if file == "display.png" else "linear")
        write_thumbnail(out, file, pixels)  # from memory: the report need not read the map back
    write_scene_glb(out / "scene.glb", _glb_objects(parts, atlas), texture=out / "display.png", name=job.name)
    run.outputs.update(lightmap="lightmap.exr", position="position.exr", display="display.png", mesh="scene.glb")
    valid = baked["valid"]
    energy = baked["E"][baked["covered"]]
    run.metrics["lightmap"] = {
        "covered_texels": baked["covered_texels"], "leak_fraction": baked["leak_fraction"], "rays": baked["rays"],
        "rays_per_s": baked["rays"] / max(run.timings.get("light", 0.0), 1e-9),
        "mean_irradiance": float(energy.mean()) if len(energy) else 0.0, "seam_p95": baked["seam_p95"],
        "seam_p95_unblended": baked["seam_p95_unblended"], "seam_edges": baked["seam_edges"],
        "conservative_texels": baked["conservative_texels"], "enclosed_texels": baked["enclosed_texels"],
        "nan_fraction": float((~np.isfinite(energy)).any(axis=1).mean()) if len(energy) else 0.0,
        "valid_texels": int(valid.sum())}
    if baked["leak_fraction"] > 0:
        run.warn(f"lightmap: {100 * baked['leak_fraction']:.2f}% of covered texels lie inside other geometry "
                 "(filled from their neighbours)")


def _glb_objects(parts, atlas):
    """Per object: its own (local) vertices as the atlas split them, with both UV sets."""
    objects = []
    for k, item in enumerate(parts["objects"]):
        chosen = parts["face_object"] == k
        faces = atlas.faces[chosen]
        used, local_faces = np.unique(faces, return_inverse=True)
        source = atlas.vertex_map[used] - item["offset"]  # the object's own vertices
        objects.append({"name": item["name"], "matrix": item["matrix"], "positions": item["positions"][source],
                        "faces": local_faces.reshape(-1, 3), "normals": item["normals"][source],
                        "uv0": None if item["uv0"] is None else item["uv0"][source], "uv1": atlas.uv[used]})
    return objects


# ------------------------------------------------------------------------------------------- verify
def verify(job, ctx):
    """NaN and leak shares from the files and the report, and the per-texel noise: the same bake
    with seed + 1 (from the inputs, on the atlas scene.glb delivers), RMS difference / sqrt 2,
    relative to the mean irradiance; seam_p95 over that atlas."""
    stored, _ = ctx.read_map("lightmap")
    covered = stored[..., 3] > 0.5
    energy = stored[..., :3][covered].astype(np.float64)
    metrics = {"nan_fraction": float((~np.isfinite(energy)).any(axis=1).mean()) if len(energy) else 0.0,
               "leak_fraction": ctx.report["metrics"]["lightmap"]["leak_fraction"]}
    from baker.lighting import seam_jumps

    parts = _load(job, {key: ctx.base_dir / path for key, path in job.input_files().items()})
    atlas = _delivered_atlas(ctx, parts, stored.shape)
    metrics["seam_p95"] = seam_jumps(stored[..., :3].astype(np.float64), parts["positions"][atlas.vertex_map],
                                     atlas.faces, atlas.uv)[0]["seam_p95"]
    other = _light(job, parts, atlas, seed=job.seed + 1)["E"]
    difference = (stored[..., :3].astype(np.float64) - other)[covered]
    mean = float(np.abs(energy).mean()) if len(energy) else 0.0
    metrics["noise_rmse"] = float(np.sqrt(np.mean(difference ** 2) / 2.0) / mean) if mean > 0 else 0.0
    ctx.check("lightmap", metrics, job.verify)


def check_input(key, path):
    """Meshes load as the load stage loads them; textures and the HDRI read."""
    if key.endswith(".mesh"):
        load_mesh(path)
    else:
        read_image(path)


def covered(job, out_dir, report):
    """The covered texels: lightmap.exr's alpha (``baker chart``)."""
    return read_image(out_dir / report["outputs"]["lightmap"])[..., 3] > 0.5


JOB_TYPE = JobType(name="lightmap", config=LightmapJob, run=run, verify=verify, check_input=check_input,
                   covered=covered)
