"""YAML -> validated config objects. Every option has a documented default; unknown keys are errors.

Errors name the file, the line and the YAML path, e.g.
``configs/spot.yaml:7: jobs[1].uv.method: 'xatals' is not one of keep, xatlas, spherical``.
"""

import re
from pathlib import Path
from typing import Annotated, Literal

import yaml
from pydantic import (BaseModel, ConfigDict, Field, PlainValidator, ValidationError, WithJsonSchema, field_validator,
                      model_validator)

from baker.envmap.job import EnvmapJob
from baker.errors import ConfigError


class Strict(BaseModel):
    """Base of every config block: unknown keys are errors."""

    model_config = ConfigDict(extra="forbid", frozen=True)


# ------------------------------------------------------------------------------------------------ UVs
class UVKeep(Strict):
    """Use the low-poly's authored UVs (error if it has none)."""

    method: Literal["keep"] = "keep"


class XatlasChart(Strict):
    """xatlas ChartOptions (see xatlas.h). 0 for a limit means "no limit"."""

    max_chart_area: float = Field(0.0, ge=0, description="Largest chart area, in mesh units squared; 0 = no limit.")
    max_boundary_length: float = Field(0.0, ge=0, description="Longest chart boundary, mesh units; 0 = no limit.")
    normal_deviation_weight: float = Field(2.0, ge=0, description="Weight of normal deviation from the chart average.")
    roundness_weight: float = Field(0.01, ge=0, description="Weight of chart roundness.")
    straightness_weight: float = Field(6.0, ge=0, description="Weight of straight chart boundaries.")
    normal_seam_weight: float = Field(4.0, ge=0, description="Weight of cutting along normal seams (hard edges).")
    texture_seam_weight: float = Field(0.5, ge=0, description="Weight of cutting along existing UV seams.")
    max_cost: float = Field(2.0, gt=0, description="Charts grow while their cost stays below this.")
    max_iterations: int = Field(1, ge=1, description="Chart growing iterations; more = better charts, slower.")


class XatlasPack(Strict):
    """xatlas PackOptions. Padding and texel density are in texels of the atlas."""

    resolution: int = Field(0, ge=0, description="Atlas size in texels; 0 = the job's size (largest side).")
    padding: int = Field(4, ge=0, description="Texels between charts (mip-map bleeding guard).")
    texels_per_unit: float = Field(0.0, ge=0, description="Texel density per mesh unit; 0 = fit the resolution.")
    bilinear: bool = Field(True, description="Leave room for bilinear filtering around charts.")
    block_align: bool = Field(False, description="Align charts to 4x4 blocks (block compression).")
    brute_force: bool = Field(False, description="Slower, tighter packing.")
    rotate_charts: bool = Field(True, description="Allow rotating charts for a tighter pack.")


class UVXatlas(Strict):
    """Unwrap with xatlas, isolated in a child process (a native crash or time-out is a job error)."""

    method: Literal["xatlas"]
    chart: XatlasChart = XatlasChart()
    pack: XatlasPack = XatlasPack()
    timeout_s: float = Field(300.0, ge=0, description="Kill xatlas after this many seconds; 0 = no limit.")


class UVSpherical(Strict):
    """Spherical projection about a centre."""

    method: Literal["spherical"]
    center: tuple[float, float, float] | None = Field(None, description="Projection centre, mesh units; default = bounding-box centre.")
    projection: Literal["longlat", "asin"] = Field(
        "longlat", description="longlat: longitude/latitude of the direction from the centre (no front/back overlap). "
        "asin: the seed's sphere-normal formula u = asin(x)/pi + 0.5 (front and back overlap; for comparison).")


UV = Annotated[UVKeep | UVXatlas | UVSpherical, Field(discriminator="method")]


# ------------------------------------------------------------------------------------------ projection
PERCENT = re.compile(r"[0-9]+(\.[0-9]*)?%")


def _check_distance(value):
    if isinstance(value, (int, float)) and not isinstance(value, bool) and value >= 0:
        return float(value)
    if isinstance(value, str) and PERCENT.fullmatch(value):
        return value
    raise ValueError(f"{value!r} is not a distance: a number >= 0 in mesh units, "
                     "or a percentage of the high-poly's bounding-box diagonal like '1.5%'")


Distance = Annotated[float | str, PlainValidator(_check_distance), WithJsonSchema(
    {"anyOf": [{"type": "number", "minimum": 0}, {"type": "string", "pattern": "^[0-9]+(\\.[0-9]*)?%$"}]})]


def resolve_distance(value, diagonal: float) -> float:
    """A config distance in mesh units: a number as is, '1.5%' as 1.5% of ``diagonal``."""
    return float(value[:-1]) / 100.0 * diagonal if isinstance(value, str) else float(value)


class Ray(Strict):
    """High-to-low projection rays: from the low-poly surface pushed out by ``front`` along its
    interpolated normal, towards the inside, up to ``front + back``. Distances in mesh units, or a
    string like '4%' = percent of the high-poly's bounding-box diagonal."""

    front: Distance = Field("4%", description="Distance outside the low-poly the rays start from.")
    back: Distance = Field("4%", description="Distance inside the low-poly the rays reach.")
    rule: Literal["nearest", "first"] = Field(
        "nearest", description="nearest: the hit closest to the low-poly surface; first: the first hit from the ray start.")


# ----------------------------------------------------------------------------------------------- maps
class NormalMap(Strict):
    """Normal map of the high-poly in the low-poly's tangent frames (or object space): normal.png/.exr."""

    space: Literal["tangent", "object"] = Field("tangent", description="tangent: in the exported TANGENT frames; object: mesh axes.")
    convention: Literal["opengl", "directx"] = Field("opengl", description="Green = +v (opengl, glTF, Blender) or -v (directx).")
    format: Literal["png8", "png16", "exr"] = Field("png16", description="Stored linear; exr is half float.")
    high_normals: Literal["smooth", "face"] = Field("smooth", description="High-poly shading normal: interpolated vertex normals, or face normals for faceted high-polys.")
    sharp_angle: float = Field(60.0, gt=0, le=180, description=(
        "With smooth high_normals: high-poly edges whose faces' normals differ by more than this many degrees "
        "split the vertex normals (hard edges stay hard); 180 = never split."))

    @model_validator(mode="after")
    def _convention_needs_tangent_space(self):
        if self.space == "object" and self.convention == "directx":
            raise ValueError("convention: 'directx' flips the tangent-space green axis; with space: object leave it out")
        if self.high_normals == "face" and "sharp_angle" in self.model_fields_set:
            raise ValueError("sharp_angle: splits smooth high-poly normals; with high_normals: face leave it out")
        return self


class HeightMap(Strict):
    """Signed distance low -> high along the low-poly's normal (positive outward), normalised to
    [0, 1]: height.png/.exr, with the range (mesh units) in the file's metadata and the report."""

    format: Literal["png16", "exr"] = Field("png16", description="png16: 16-bit grey; exr: half float.")
    range: tuple[float, float] | None = Field(
        None, description="[lo, hi] in mesh units mapped to [0, 1] (shared by a set of assets); default = the map's own min and max. Values outside are clipped and counted.")

    @field_validator("range")
    @classmethod
    def _ordered(cls, value):
        if value is not None and not value[0] < value[1]:
            raise ValueError(f"{list(value)}: lo must be below hi")
        return value


class DisplacementMap(Strict):
    """The same signed distance in mesh units, unnormalised: displacement.exr (float32)."""


class AOMap(Strict):
    """Ambient occlusion of the high-poly (the low-poly itself without a high) at each texel: ao.png,
    1 = unoccluded; the GLB's occlusionTexture."""

    samples: int = Field(64, ge=1, le=65536, description="Cosine-weighted hemisphere rays per texel.")
    distance: Distance = Field("10%", description="Longest occlusion ray: mesh units, or % of the high-poly's diagonal.")
    method: Literal["sobol", "r2", "jittered", "random"] = Field(
        "sobol", description="Sample pattern: sobol (Owen-scrambled, default), r2 lattice, jittered grid, random.")
    format: Literal["png8", "png16"] = Field("png8", description="8- or 16-bit grey, linear.")


class BakeMaps(Strict):
    """Maps to bake; a key given with no value (``normal:``) bakes that map with its defaults.
    Empty = UVs, tangents and the GLB only."""

    normal: NormalMap | None = None
    height: HeightMap | None = None
    displacement: DisplacementMap | None = None
    ao: AOMap | None = None

    @model_validator(mode="before")
    @classmethod
    def _empty_means_defaults(cls, data):
        return {key: {} if value is None else value for key, value in data.items()} if isinstance(data, dict) else data


# --------------------------------------------------------------------------------------------- verify
class UVBudgets(Strict):
    """Budgets for the UV layout and tangent frames of every bake job."""

    uv_overlap_fraction: float = Field(0.001, ge=0, le=1, description="Share of covered texels claimed by two or more faces (at the job's size).")
    uv_out_of_unit_fraction: float = Field(0.01, ge=0, le=1, description="Share of faces with a UV outside [0, 1].")
    degenerate_uv_faces: int = Field(0, ge=0, description="Faces with (near-)zero UV area.")
    fallback_frames: int = Field(0, ge=0, description="Vertices that got a fallback tangent frame.")


class NormalBudgets(Strict):
    """Budgets for a normal map; ``baker verify`` fails the job when a metric exceeds its budget.
    Defaults measured on the shipped samples: correct bakes re-render at 0.4-1.5 deg mean, 2-6 deg p95;
    a flipped green channel or random tangents at 4-16 deg mean, 19-48 deg p95."""

    rerender_mean_deg: float = Field(3.0, ge=0, description="Mean angle, baked low-poly vs high-poly, over the re-rendered pixels (degrees).")
    rerender_p95_deg: float = Field(12.0, ge=0, description="95th percentile of that angle (degrees).")
    seam_p95_deg: float = Field(15.0, ge=0, description="95th percentile of the angle across UV seams (degrees).")
    miss_fraction: float = Field(0.01, ge=0, le=1, description="Share of projection rays that missed the high-poly.")
    overlap_fraction: float = Field(0.001, ge=0, le=1, description="Share of covered texels claimed by two or more faces.")
    invalid_fraction: float = Field(0.001, ge=0, le=1, description="Share of covered texels that are NaN, not unit length, or point inwards (z < 0).")


class HeightBudgets(Strict):
    """Budgets for height and displacement maps."""

    nan_fraction: float = Field(0.0, ge=0, le=1, description="Share of covered texels that are NaN/inf.")
    range_fraction_of_diagonal: float = Field(0.2, ge=0, description="(max - min) distance over the low-poly's diagonal: larger means rays found far-away surfaces.")
    height_normal_median_deg: float = Field(4.0, ge=0, description="Median angle between the normal the height map implies and the baked normal map (when both are baked), degrees.")


class AOBudgets(Strict):
    """Budgets for ambient-occlusion maps."""

    nan_fraction: float = Field(0.0, ge=0, le=1, description="Share of covered texels that are NaN.")
    out_of_range_fraction: float = Field(0.0, ge=0, le=1, description="Share of covered texels outside [0, 1].")
    noise_rmse: float = Field(0.03, ge=0, description="Per-texel noise: RMS difference to a bake with seed + 1, divided by sqrt 2.")


class Verify(Strict):
    """How ``baker verify`` (and ``baker run --verify``) checks this job's outputs."""

    uv: UVBudgets = UVBudgets()
    normal: NormalBudgets = NormalBudgets()
    height: HeightBudgets = HeightBudgets()
    ao: AOBudgets = AOBudgets()
    rerender_resolution: int = Field(192, ge=16, le=2048, description="Pixels per side of each of the six re-render views.")
    rerender_gap: Distance = Field("0.5%", description="Largest depth difference at which a low- and a high-poly pixel count as the same surface.")


# ----------------------------------------------------------------------------------------------- jobs

class BakeJob(Strict):
    """High-to-low bake: UVs, tangent frames, the low-poly as GLB, and the maps asked for."""

    name: str = Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9._-]*$", description="Unique; the job's output folder.")
    type: Literal["bake"]
    low: str = Field(description="Low-poly mesh (OBJ, PLY, STL, OFF, glTF, GLB), relative to the YAML file.")
    high: str | None = Field(None, description="High-poly mesh to project from; none = the low-poly itself.")
    cage: str | None = Field(None, description="Optional cage mesh (same topology as the low-poly) the rays start from, instead of ray.front.")
    uv: UV = Field(UVKeep(), description="How the low-poly gets its UVs.")
    size: int | tuple[int, int] = Field(1024, description="Map size in texels: an int (square) or [width, height].")
    supersample: int = Field(2, ge=1, le=8, description="S: S x S stratified samples per texel.")
    adaptive: float = Field(0.25, ge=0, lt=90, description=(
        "Adaptive supersampling tolerance in degrees: one ray per texel first, then S x S rays only where "
        "that map bends by more than this (edges, seams, misses); 0 = S x S rays in every texel."))
    padding: int = Field(16, ge=0, description="Texels of dilation outside the UV islands (mip-map bleeding guard).")
    ray: Ray = Ray()
    seed: int = Field(0, ge=0, description="Seed for every random choice; equal seeds give bit-identical outputs.")
    maps: BakeMaps = BakeMaps()
    verify: Verify = Verify()

    @field_validator("size")
    @classmethod
    def _size_in_range(cls, size):
        for side in (size,) if isinstance(size, int) else size:
            if not 1 <= side <= 16384:
                raise ValueError(f"{side} is not between 1 and 16384")
        return size

    @property
    def width_height(self) -> tuple[int, int]:
        return (self.size, self.size) if isinstance(self.size, int) else tuple(self.size)

    def input_files(self) -> dict[str, str]:
        return {key: path for key, path in (("low", self.low), ("high", self.high), ("cage", self.cage)) if path}


Job = Annotated[BakeJob | EnvmapJob, Field(discriminator="type")]


class Config(Strict):
    """A baker config file: where outputs go and the jobs to run."""

    output: str = Field("out", description="Output folder, relative to the YAML file; each job writes <output>/<name>/.")
    jobs: list[Job] = Field(min_length=1, description="The jobs, run in order; one failing does not stop the others.")

    @model_validator(mode="after")
    def _unique_names(self):
        seen = {}
        for index, job in enumerate(self.jobs):
            if job.name in seen:
                raise ValueError(f"jobs[{index}].name: {job.name!r} is already the name of jobs[{seen[job.name]}]")
            seen[job.name] = index
        return self


# --------------------------------------------------------------------------------------------- loading
def load_config(path) -> tuple[Config, Path]:
    """Read and validate a YAML config. Returns (config, directory the config's paths are relative to).

    Raises ConfigError naming the file, the line and the YAML path of the first problems.
    """
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: config file not found")
    text = path.read_text(encoding="utf-8")
    try:
        root = yaml.compose(text, Loader=_UniqueKeyLoader)
        data = yaml.load(text, Loader=_UniqueKeyLoader)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: invalid YAML: {exc}") from exc
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: a config is a mapping with 'jobs:' (and optionally 'output:')")
    try:
        config = Config.model_validate(data)
    except ValidationError as exc:
        lines = [_describe(path, root, error) for error in exc.errors(include_url=False)]
        raise ConfigError("\n".join(lines)) from None
    return config, path.parent.resolve()


def config_schema() -> dict:
    """JSON Schema of the config (for editors' YAML validation)."""
    schema = Config.model_json_schema()
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    schema["title"] = "baker config"
    return schema


def _describe(path, root, error) -> str:
    """One pydantic error as 'file:line: yaml.path: message'."""
    loc = [part for part in error["loc"] if part not in ("bake", "envmap", "keep", "xatlas", "spherical", "int", "tuple[int,int]",
                                                          "str", "list[str]", "dict[str,str]")
           and not (isinstance(part, str) and part.startswith(("function-", "tagged-union")))]
    kind, ctx, value = error["type"], error.get("ctx", {}), error.get("input")
    if kind == "union_tag_invalid":
        loc.append(ctx["discriminator"].strip("'"))
        allowed = ctx["expected_tags"].replace("'", "")
        message = f"{ctx['tag']!r} is not one of {allowed}"
    elif kind == "union_tag_not_found":
        loc.append(ctx["discriminator"].strip("'"))
        message = "is required"
    elif kind == "literal_error":
        allowed = ctx["expected"].replace("'", "").replace(" or ", ", ")
        message = f"{value!r} is not one of {allowed}"
    elif kind == "extra_forbidden":
        message = "unknown key"
    elif kind == "missing":
        message = "is required"
    else:
        message = error["msg"].removeprefix("Value error, ")
        if "already the name of" in message:  # the model-level check names its own path
            return f"{path}: {message}"
    dotted = "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in loc).lstrip(".")
    line = _line_of(root, loc)
    where = f"{path}:{line}" if line else f"{path}"
    return f"{where}: {dotted or '(top level)'}: {message}"


def _line_of(node, loc):
    """1-based line of the YAML node at ``loc`` (or of its deepest existing parent)."""
    line = None
    for part in loc:
        if node is None:
            break
        line = node.start_mark.line + 1
        if isinstance(node, yaml.MappingNode):
            node = next((value for key, value in node.value if key.value == part), None)
            if node is None:  # an unknown or missing key: point at the key itself if present
                return line
        elif isinstance(node, yaml.SequenceNode) and isinstance(part, int) and part < len(node.value):
            node = node.value[part]
        else:
            node = None
    return node.start_mark.line + 1 if node is not None else line


class _UniqueKeyLoader(yaml.SafeLoader):
    """SafeLoader that rejects a key given twice in one mapping (YAML would silently keep the last)."""

    def construct_mapping(self, node, deep=False):
        seen = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=deep)
            if key in seen:
                raise yaml.constructor.ConstructorError(None, None, f"duplicate key {key!r}", key_node.start_mark)
            seen.add(key)
        return super().construct_mapping(node, deep)
