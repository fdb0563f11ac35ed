"""The ``type: bake`` job: the low-poly's UVs and tangent frames, the maps asked for (every map type
in baker.bakes.MAP_TYPES), and the low-poly written as a GLB whose material references them (file
names, channel packs and the GLB's 8-bit textures: baker.delivery).

Stages, over one BakeState:
    load -> normals -> uv -> tangents -> uv_metrics (baker.lowpoly.prepare_low)
         -> project (one shared projection, when a map asks for it) -> one stage per map
         -> pack (when ``pack`` asks) -> write_mesh
"""

from dataclasses import dataclass, field
from functools import cached_property
from typing import Annotated, Literal

import numpy as np
from pydantic import AfterValidator, Field, create_model, model_validator

from baker import delivery
from baker.bakes import MAP_TYPES
from baker.errors import MeshError
from baker.groups import (GroupBudgets, Groups, check_overrides, group_cages, group_caster, group_shading,
                          match_groups, ray_distances)
from baker.io.gltf import write_glb
from baker.io.html import thumbnail, write_thumbnail
from baker.io.images import EXTENSIONS, write_image
from baker.io.mesh import load_mesh, load_meshes
from baker.mesh import SHARP_ANGLE, faceted_fraction, shading, weld
from baker.options import Distance, MapSize, Strict, width_height
from baker.parallel import default_threads, map_chunks
from baker.registry import JobType
from baker.unwrap import UV, UVKeep


class Ray(Strict):
    """High-to-low projection rays: from the low-poly surface pushed out by ``front`` along its
    interpolated normal, towards the inside, up to ``front + back``. Distances in mesh units, or a
    string like '4%' = percent of the high-poly's bounding-box diagonal."""

    front: Distance = Field(Distance("4%"), description="Distance outside the low-poly the rays start from.")
    back: Distance = Field(Distance("4%"), description="Distance inside the low-poly the rays reach.")
    rule: Literal["nearest", "first"] = Field(
        "nearest", description="nearest: the hit closest to the low-poly surface; first: the first hit from the ray start.")


class UVBudgets(Strict):
    """Budgets for the UV layout and tangent frames of every bake job."""

    uv_overlap_fraction: float = Field(0.001, ge=0, le=1, description="Share of covered texels claimed by two or more faces (at the job's size).")
    uv_out_of_unit_fraction: float = Field(0.01, ge=0, le=1, description="Share of faces with a UV outside [0, 1].")
    degenerate_uv_faces: int = Field(0, ge=0, description="Faces with (near-)zero UV area.")
    fallback_frames: int = Field(0, ge=0, description="Vertices that got a fallback tangent frame.")
    hard_edges_in_charts: int = Field(0, ge=0, description=(
        "Hard edges of the low-poly (a normal jump) inside a UV chart, where a tangent-space map cannot hold the jump."))


class _Maps(Strict):
    """Maps to bake; a key given with no value (``normal:``) bakes that map with its defaults.
    Empty = UVs, tangents and the GLB only."""

    @model_validator(mode="before")
    @classmethod
    def _empty_means_defaults(cls, data):
        return {key: {} if value is None else value for key, value in data.items()} if isinstance(data, dict) else data


class _Verify(Strict):
    """How ``baker verify`` (and ``baker run --verify``) checks this job's outputs."""

    uv: UVBudgets = UVBudgets()
    groups: GroupBudgets = GroupBudgets()
    rerender_resolution: int = Field(192, ge=16, le=2048, description="Pixels per side of each of the six re-render views.")
    rerender_gap: Distance = Field(Distance("0.5%"), description="Largest depth difference at which a low- and a high-poly pixel count as the same surface.")


# one optional field per map type: maps.<name> (absent = not baked), verify.<name> (its budgets)
BakeMaps = create_model("BakeMaps", __base__=_Maps, __module__=__name__,
                        **{name: (t.options | None, None) for name, t in MAP_TYPES.items()})
Verify = create_model("Verify", __base__=_Verify, __module__=__name__,
                      **{name: (t.budgets, t.budgets()) for name, t in MAP_TYPES.items() if t.budgets is not None})


class BakeJob(Strict):
    """High-to-low bake: UVs, tangent frames, the low-poly as GLB, and the maps asked for."""

    name: str = Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9._-]*$", description="Unique; the job's output folder.")
    type: Literal["bake"]
    low: str | list[str] = Field(description=(
        "Low-poly mesh (OBJ, PLY, STL, OFF, glTF, GLB), relative to the YAML file; or a list of them, joined into one."))
    high: str | list[str] | None = Field(None, description=(
        "High-poly mesh to project from, or a list of them joined into one; none = the low-poly itself."))
    cage: str | None = Field(None, description="Optional cage mesh (same topology as the low-poly) the rays start from, instead of ray.front.")
    uv: UV = Field(UVKeep(), description="How the low-poly gets its UVs.")
    low_normals: Literal["file", "smooth", "auto_sharp"] | None = Field(None, description=(
        "The low-poly's normals (and so its hard edges): file = the file's own, split where it splits them (OBJ vn "
        "or smoothing groups, glTF NORMAL); smooth = angle-weighted, no hard edge; auto_sharp = smooth, split at "
        "edges sharper than low_sharp_angle. Default: file when the mesh has normals, else smooth. xatlas cuts "
        "charts along hard edges; a hard edge inside a chart is counted (verify.uv.hard_edges_in_charts)."))
    low_sharp_angle: float | None = Field(None, gt=0, le=180, description=(
        f"With low_normals: auto_sharp: the split angle in degrees (default {SHARP_ANGLE:g}). Given alone, it implies auto_sharp."))
    size: MapSize = Field(1024, description="Map size in texels: an int (square) or [width, height].")
    supersample: int = Field(2, ge=1, le=8, description="S: S x S stratified samples per texel.")
    adaptive: float = Field(0.25, ge=0, lt=90, description=(
        "Adaptive supersampling tolerance in degrees: one ray per texel first, then S x S rays only where "
        "that map bends by more than this (edges, seams, misses); 0 = S x S rays in every texel."))
    padding: int = Field(16, ge=0, description="Texels of dilation outside the UV islands (mip-map bleeding guard).")
    ray: Ray = Ray()
    groups: Groups = Field(Groups(), description=(
        "Bake groups: match: name pairs the low- and high-poly's parts by name (low_suffix, high_suffix), and each "
        "low part's rays see only its own group's high parts; match: none (default) bakes them as one mesh."))
    seed: int = Field(0, ge=0, description="Seed for every random choice; equal seeds give bit-identical outputs.")
    maps: BakeMaps = BakeMaps()
    naming: Annotated[str, AfterValidator(delivery.check_naming)] = Field("{map}", description=(
        "Output file names (without extension): a template over {job}, {map} (the map's or pack's name) and "
        "{painter} (the name Substance Painter auto-assigns), or the preset painter = {job}_{painter}."))
    pack: dict[str, delivery.Pack] = Field({}, description=(
        "Channel-packed PNGs: {name: {r: map | map.channel | number, g: ..., b: ..., a: ...}}; one whose r is the "
        "GLB's occlusion map and which gives g and b is its occlusion and metallicRoughness texture (glTF ORM)."))
    verify: Verify = Verify()

    @model_validator(mode="after")
    def _sharp_angle_needs_auto_sharp(self):
        if self.low_sharp_angle is not None and self.low_normals not in (None, "auto_sharp"):
            raise ValueError(f"low_sharp_angle: splits auto_sharp normals; with low_normals: {self.low_normals} leave it out")
        for key in ("low", "high"):
            if getattr(self, key) == []:
                raise ValueError(f"{key}: an empty list; give a mesh file or a list of them")
        if self.groups.match != "none" and self.high is None:
            raise ValueError(f"groups: match: {self.groups.match} pairs the low-poly's parts with a high-poly's; give high:")
        delivery.check_packs(self, MAP_TYPES)
        return self

    def mesh_files(self, key) -> list[str]:
        """The files of ``low`` or ``high``: [] for none, one for a path, the list as it is."""
        paths = getattr(self, key)
        return [] if paths is None else [paths] if isinstance(paths, str) else list(paths)

    @property
    def width_height(self) -> tuple[int, int]:
        return width_height(self.size)

    def input_files(self) -> dict[str, str]:
        """The meshes, and the maps' own input images as ``maps.<name>.<key>`` (a map's options
        list them with ``input_files()``)."""
        files = {}
        for key in ("low", "high", "cage"):
            paths = getattr(self, key)
            if isinstance(paths, list):  # low.0, low.1, ...
                files.update({f"{key}.{k}": path for k, path in enumerate(paths)})
            elif paths:
                files[key] = paths
        for name, override in self.groups.overrides.items():
            if override.cage is not None:
                files[f"groups.overrides.{name}.cage"] = override.cage
        for name, _, options in present_maps(self):
            for key, path in getattr(options, "input_files", dict)().items():
                files[f"maps.{name}.{key}"] = path
        return files

    @property
    def casts_from_cage(self) -> bool:
        """Whether some projection rays start from a cage (the job's or a bake group's)."""
        return self.cage is not None or any(o.cage is not None for o in self.groups.overrides.values())


def present_maps(job):
    """[(name, map type, options)] of the maps the job asks for, in MAP_TYPES order."""
    return [(name, map_type, getattr(job.maps, name)) for name, map_type in MAP_TYPES.items()
            if getattr(job.maps, name) is not None]


def shared_projection(job) -> dict:
    """What the maps ask of the one shared projection (baker.projection.project keywords: normal,
    distance, hits, hit_faces) merged, the high-poly shading options every projection of the job uses
    (high_normals, sharp_angle of baker.mesh.shading: a map's request, else None = its default), and
    high_parts: whether the high-poly loads with its parts (a map reads their names), high_textures:
    with its glTF material textures (baker.mesh.Mesh.textures).
    No normal and distance = hits = hit_faces = high_parts = high_textures = False when no map asks."""
    request = {"distance": False, "hits": False, "hit_faces": False, "high_parts": False, "high_textures": False,
               "high_normals": None, "sharp_angle": None}
    for _, map_type, options in present_maps(job):
        asked = map_type.projection(options) if map_type.projection else {}
        for flag in ("distance", "hits", "hit_faces", "high_parts", "high_textures"):  # one map asking is enough
            asked[flag] = request[flag] or asked.get(flag, False)
        request.update(asked)
    return request


def high_shading(job, mesh, groups=None):
    """The shading (baker.mesh.Shading) of every projection of the job onto ``mesh``, the target as
    loaded (before welding): the maps' high_normals and sharp_angle (``shared_projection``'s), and
    with bake groups (baker.groups.GroupMatch) each group's own high_normals override."""
    request = shared_projection(job)
    default = shading(mesh, request["high_normals"], request["sharp_angle"])
    return group_shading(mesh, default, job.groups, groups, request["sharp_angle"])


# ------------------------------------------------------------------------------------------- the bake
@dataclass
class BakeState:
    """What the stages share. low_mesh / high: as loaded (high welded, None without a high-poly);
    low: the prepared low-poly's arrays (baker.lowpoly.LowPoly.arrays); target: what rays hit (the
    high-poly, else the low-poly itself), diagonal its bounding-box diagonal, front/back the ray
    distances resolved on it; shading: the target's shading normals (baker.mesh.Shading) in every
    projection; projection: the shared projection (baker.projection.Projection) once the project
    stage ran; groups: the bake groups (baker.groups.GroupMatch) with groups.match: name, else None."""

    job: object
    run: object
    low_mesh: object = None
    high: object = None
    shading: object = None
    low: dict | None = None
    vertex_map: np.ndarray | None = None
    projection: object = None
    groups: object = None
    textures: dict = field(default_factory=dict)

    @property
    def target(self):
        return self.high if self.high is not None else self.low_mesh

    @cached_property
    def diagonal(self) -> float:
        return self.target.diagonal

    @cached_property
    def front(self) -> float:
        return self.job.ray.front.resolve(self.diagonal)

    @cached_property
    def back(self) -> float:
        return self.job.ray.back.resolve(self.diagonal)

    @cached_property
    def ray_distances(self):
        """The projection's (front, back): the job's, or with bake groups' ray overrides (F,) per
        low face (baker.groups.ray_distances)."""
        return ray_distances(self.job.groups, self.groups, self.front, self.back, self.diagonal)

    @cached_property
    def caster(self):
        """The Embree scene over the target, shared by every map's rays."""
        from baker.raycast import EmbreeCaster  # numba kernels: off the config-loading path

        return EmbreeCaster(self.target.positions, self.target.faces)

    @cached_property
    def group_caster(self):
        """With bake groups, the projection's Embree scenes: one per group over its high-poly faces
        (the unmatched high parts in one more, which no ray is cast into); else None."""
        return None if self.groups is None else group_caster(self.target, self.groups)

    @cached_property
    def rays(self) -> dict:
        """How every projection of the job casts, as baker.projection.project's keywords: front, back
        (``ray_distances``), cage_positions at the output vertices (the job's cage, with bake groups'
        own cages: baker.groups.group_cages) or None, cage_faces (the low faces that cast from a
        cage; None: all, or none without a cage) and rule (None when every face casts from a cage)."""
        job = self.job
        cage = None if job.cage is None else _load_cage(self.run.inputs["cage"], self.low_mesh)
        paths = {name: self.run.inputs[f"groups.overrides.{name}.cage"] for name, o in job.groups.overrides.items()
                 if o.cage is not None}
        cage, caged = group_cages(job.groups, self.groups, self.low_mesh, paths, cage)
        front, back = self.ray_distances
        return dict(front=front, back=back, cage_positions=None if cage is None else cage[self.vertex_map],
                    cage_faces=caged, rule=None if cage is not None and caged is None else job.ray.rule)

    def progress(self, done, total):
        self.run.progress(done, total)


def run(job, run):
    """The stages of a bake job, in order, recorded in ``run`` (baker.pipeline.JobRun)."""
    from baker.lowpoly import prepare_low  # numba kernels: off the `baker schema` / `baker --help` path

    state = BakeState(job, run)
    with run.stage("load"):  # read, validate and clean both meshes
        high = _load(state)
    if job.groups.match != "none":
        _match_groups(state, high)
    with run.stage("high_normals"):
        _shade(state, high)
    if high is not None:
        with run.stage("weld"):
            state.high = weld(high)
            run.counts.update(high_vertices=len(state.high.positions), high_faces=len(state.high.faces))
        del high
    low = prepare_low(state.low_mesh, uv=job.uv, size=job.width_height, stage=run.stage,
                      normals="auto_sharp" if job.low_sharp_angle is not None else job.low_normals,
                      sharp_angle=job.low_sharp_angle)
    state.low, state.vertex_map = low.arrays(), low.vertex_map
    if state.groups is not None and len(state.low["faces"]) != len(state.low_mesh.faces):
        raise MeshError(f"{state.low_mesh.source}: the low-poly's faces changed in number while preparing it "
                        f"({len(state.low_mesh.faces)} -> {len(state.low['faces'])}); its bake groups cannot follow")
    run.counts.update(low.counts)
    run.metrics.update(low.metrics)
    run.timings.update(low.timings)
    for warning in low.warnings:
        run.warn(warning)

    maps = present_maps(job)
    request = shared_projection(job)
    if maps:
        run.counts.update(ray_front=state.front, ray_back=state.back)
        if state.groups is not None and job.groups.overrides:  # each group's own, resolved (mesh units)
            fronts, backs = (np.broadcast_to(d, (len(state.groups.low),)) for d in state.ray_distances)
            run.metrics["groups"]["ray"] = {
                name: [float(fronts[k][0]), float(backs[k][0])] for name in job.groups.overrides
                for k in [state.groups.low == state.groups.names.index(name)] if k.any()}
        with run.stage("bvh"):  # the Embree scene over the target, shared by every map's rays
            if state.groups is None:
                state.caster
            else:  # one scene per group: every map casts in its groups
                state.group_caster
    if request.get("normal") or request["distance"] or request["hits"] or request["hit_faces"]:
        with run.stage("project"):
            state.projection = _project(state, request)
    packed = delivery.packed_maps(job)
    kept, slot_of = {}, {}  # the pixels of the maps a pack reads; each map's glTF slot
    for name, map_type, options in maps:
        with run.stage(name):
            result = map_type.bake(options, state)
            images = result.image if isinstance(result.image, tuple) else (result.image,)
            if isinstance(result.image, tuple):  # several images: the outputs are {stem: file}
                run.outputs[name] = {image.stem: _write_output(state, image.stem, image.pixels, image.fmt,
                                                               image.metadata, None) for image in images}
            else:
                run.outputs[name] = _write_output(state, name, images[0].pixels, images[0].fmt, images[0].metadata,
                                                  result.slot)
            if result.metrics is not None:
                run.metrics[name] = result.metrics
            for warning in result.warnings:
                run.warn(warning)
            slot_of[name] = result.slot
            if name in packed:
                kept[name] = images[0].pixels
    if job.pack:
        with run.stage("pack"):
            for pack_name, pack in job.pack.items():
                width, height = job.width_height
                pixels, clipped = delivery.pack_pixels(pack, kept, height=height, width=width)
                run.metrics.setdefault("pack", {})[pack_name] = {"clipped_texels": clipped}
                for channel, count in clipped.items():
                    run.warn(f"pack.{pack_name}.{channel}: {count} texels of {getattr(pack, channel)} lie outside "
                             "[0, 1] and were clipped")
                metadata = {"baker:map": pack_name, "baker:encoding": "linear; " + ", ".join(
                    f"{channel} = {value}" for channel, value in pack.sources())}
                run.outputs[pack_name] = _write_output(state, pack_name, pixels, pack.format, metadata,
                                                       delivery.orm_slots(pack, slot_of))
    del kept

    with run.stage("write_mesh"):
        write_glb(run.out_dir / "mesh.glb", **state.low, textures=state.textures, name=job.name)
        run.outputs["mesh"] = "mesh.glb"


def _write_output(state, name, pixels, fmt, metadata, slots):
    """Write output ``name`` (a map, one image of a map, or a pack) under the job's file name, its
    thumbnail, and its 8-bit deliverable into ``state.textures`` for each glTF slot in ``slots`` (one
    slot, a tuple, or None); returns the file's name."""
    run = state.run
    file = delivery.output_stem(state.job, name) + EXTENSIONS[fmt]
    slots = (slots,) if isinstance(slots, str) else slots or ()

    def write_master():
        write_image(run.out_dir / file, pixels, fmt=fmt, metadata=metadata)

    def previews():  # from memory: the report need not read the map back
        return thumbnail(pixels), delivery.glb_png(file.rsplit(".", 1)[0], pixels, fmt, metadata) if slots else None

    # the master beside the thumbnail and the GLB's 8-bit copy, on two threads where the job has
    # them (2048^2 normal map, one run at low load: 0.52-0.69 s against 0.72-0.98 s one after the
    # other; no gain measured when the other core is busy); in order on one thread
    _, (small, png) = map_chunks(lambda task: task(), (write_master, previews), threads=min(2, default_threads()))
    write_thumbnail(run.out_dir, file, small)  # after the map, so that the report takes it as it is
    state.textures.update({slot: png for slot in slots})
    return file


def _load(state):
    """The low-poly (into state) and the high-poly (returned, None without one), as loaded and
    cleaned; counts and warnings."""
    run = state.run
    parts = state.job.groups.match != "none"
    low = state.low_mesh = load_meshes(_mesh_inputs(run, "low"), parts=parts)
    request = shared_projection(state.job)
    high = (load_meshes(_mesh_inputs(run, "high"), parts=parts or request["high_parts"],
                        textures=request["high_textures"]) if state.job.high is not None else None)
    run.counts.update(low_vertices_loaded=len(low.positions), low_faces=len(low.faces),
                      removed_degenerate_faces=low.counts["degenerate_faces"],
                      removed_duplicate_faces=low.counts["duplicate_faces"])
    for mesh in (low, high):
        if mesh is not None and mesh.counts["degenerate_faces"] + mesh.counts["duplicate_faces"]:
            run.warn(f"{mesh.source}: removed {mesh.counts['degenerate_faces']} degenerate and "
                     f"{mesh.counts['duplicate_faces']} duplicate faces")
    return high


def _match_groups(state, high):
    """The bake groups by part name (state.groups); counts, metrics.groups and a warning naming the
    unmatched parts."""
    run, low = state.run, state.low_mesh
    match = state.groups = match_groups(low.part, low.part_names, high.part, high.part_names, state.job.groups)
    check_overrides(state.job.groups, match)
    run.counts.update(groups=len(match.names), low_parts=len(low.part_names), high_parts=len(high.part_names))
    run.metrics["groups"] = dict(unmatched_parts=match.unmatched_parts, names=list(match.names),
                                 unmatched_low=list(match.unmatched_low), unmatched_high=list(match.unmatched_high))
    if match.unmatched_low:
        run.warn(f"groups: low-poly parts without a high-poly part of their group (their rays hit nothing): "
                 f"{', '.join(match.unmatched_low)}")
    if match.unmatched_high:
        run.warn(f"groups: high-poly parts without a low-poly part of their group (not baked): "
                 f"{', '.join(match.unmatched_high)}")


def _mesh_inputs(run, key):
    """The paths of the low- or high-poly's files (run.inputs' ``key`` or ``key.0``, ``key.1`` ...)."""
    return [run.inputs[key]] if key in run.inputs else [run.inputs[f"{key}.{k}"] for k in range(len(run.inputs))
                                                         if f"{key}.{k}" in run.inputs]


def _shade(state, high):
    """The shading normals of what the rays hit (the high-poly as loaded, else the low-poly)."""
    run = state.run
    target = high if high is not None else state.low_mesh
    state.shading = high_shading(state.job, target, state.groups)
    run.counts["high_normals"] = state.shading.label
    if state.shading.label == "file" and faceted_fraction(target.positions, target.faces, state.shading.corners) > 0.99:
        run.warn(f"{target.source}: the file's normals are its face normals (faceted), and the maps follow them; "
                 "maps.normal.high_normals: smooth shades it smooth")


def _project(state, request):
    """The shared projection at the job's size and supersampling; its metrics and miss warning."""
    from baker.projection import project, shaded  # numba kernels: off the `baker schema` / `baker --help` path

    job, run = state.job, state.run
    width, height = job.width_height
    high, high_normals = shaded(state.target, state.shading)
    result = project(state.low, high, height=height, width=width, supersample=job.supersample, adaptive=job.adaptive,
                     **state.rays, padding=job.padding,
                     normal=request.get("normal"), distance=request["distance"], hits=request["hits"],
                     hit_faces=request["hit_faces"],
                     high_normals=high_normals, progress=state.progress,
                     caster=state.caster if state.groups is None else state.group_caster,
                     low_groups=None if state.groups is None else state.groups.low)
    metrics = result.metrics
    run.metrics["projection"] = metrics
    if metrics["miss_fraction"] > 0:
        run.warn(f"projection: {100 * metrics['miss_fraction']:.2f}% of rays missed the high-poly "
                 f"({metrics['missed_texels']} texels filled from neighbours); raise ray.front/ray.back if this is large")
    return result


def _load_cage(path, low):
    """The cage's positions over the low-poly's vertices as loaded; the cage must have the low-poly's
    faces (same topology)."""
    cage = load_mesh(path)
    if len(cage.positions) != len(low.positions) or not np.array_equal(cage.faces, low.faces):
        raise MeshError(f"{path}: the cage must have the low-poly's topology ({len(low.positions)} vertices, "
                        f"{len(low.faces)} faces in the same order); it has {len(cage.positions)} vertices, "
                        f"{len(cage.faces)} faces")
    return cage.positions


# ------------------------------------------------------------------------------------------- verify
def verify(job, ctx):
    """The UV budgets from report.json, then each map type's own checks (baker.verify.VerifyContext)."""
    ctx.shading = high_shading(job, ctx.target_loaded, ctx.groups)
    counts = ctx.report["counts"]
    if "ray_front" in counts:
        ctx.ray_distances = ray_distances(job.groups, ctx.groups, counts["ray_front"], counts["ray_back"],
                                          ctx.high_mesh.diagonal)
        ctx.rays = dict(front=ctx.ray_distances[0], back=ctx.ray_distances[1], cage_positions=None, cage_faces=None,
                        rule=job.ray.rule)
    ctx.check("uv", ctx.report["metrics"], job.verify.uv, record=False)
    if job.groups.match != "none":
        groups = ctx.report["metrics"]["groups"]
        ctx.check("groups", {"unmatched_parts": groups["unmatched_parts"]}, job.verify.groups)
    for name, map_type, options in present_maps(job):
        if map_type.verify is not None:
            budgets = getattr(job.verify, name)
            ctx.check(name, map_type.verify(options, budgets, ctx), budgets)


def check_input(key, path):
    """A map's input (``maps.<name>.<key>``) is an image; every other input a mesh, loaded as the
    load stage does (``baker validate``)."""
    if key.startswith("maps."):
        from baker.io.images import read_image

        read_image(path)
        return
    load_mesh(path)


def covered(job, out_dir, report):
    """The texels whose centre the baked mesh.glb's UVs cover, at the job's size (``baker chart``)."""
    from baker.io.gltf import read_glb
    from baker.texels import coverage_mask  # numba: off the `baker schema` / `baker --help` path

    mesh = read_glb(out_dir / report["outputs"]["mesh"])
    width, height = job.width_height
    return coverage_mask(mesh["uv"], mesh["faces"], height, width)


JOB_TYPE = JobType(name="bake", config=BakeJob, run=run, verify=verify, check_input=check_input, covered=covered)
