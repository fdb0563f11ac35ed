"""The ``type: envmap`` job: its config model, ``run_envmap_job`` (the only envmap module doing I/O) and its verify.

A job reads one panorama (equirect .hdr/.exr, six faces, or a horizontal cross) and writes each
output it names into its output folder; an output that is absent from the YAML is not produced,
one given with no value (``cube:``) is produced with its defaults. Files (relative to the job folder):

    cube/{px,nx,py,ny,pz,nz}.<ext>, cube_cross.<ext>       radiance, OpenGL face order/orientation
    sphere.<ext>                                             GL_SPHERE_MAP reflection-vector map
    paraboloid_front.<ext>, paraboloid_back.<ext>            dual paraboloid (+Z, -Z hemispheres)
    equirect.<ext>                                           the panorama at another size
    irradiance/<face>.<ext>, irradiance_cross.<ext>, irradiance_sphere.<ext>   E, not E/pi
    specular/m<mip>_<face>.<ext>, specular_m<mip>_cross.<ext>   GGX mips, roughness in metadata
    brdf_lut.<ext>                                           split-sum scale (R) and bias (G)
    cube.ktx2, specular.ktx2, irradiance.ktx2                with ``ktx2: true``
"""

import math
import tempfile
import time
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from baker.envmap import brdf, budgets, irradiance, ktx2, specular
from baker.envmap import projections as proj
from baker.envmap.irradiance import LUMINANCE
from baker.envmap.resample import CubeMap, EquirectMap, cube_energy, energy, reduce_cube, resample
from baker.errors import BakerError, ImageError
from baker.io.images import EXTENSIONS, read_image, write_image
from baker.registry import JobType

HDR_FORMATS = Literal["exr", "exr32", "hdr"]
CUBE_LAYOUTS = Literal["faces", "cross", "both"]


class _Output(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class CubeOutput(_Output):
    """Six cube faces (and/or a horizontal cross) resampled from the source, area-weighted."""

    size: int = Field(0, ge=0, le=8192, description="Face size in texels; 0 = match the source (equirect width / 4, or the source's face size).")
    format: HDR_FORMATS = Field("exr", description="exr: half float; exr32: float; hdr: Radiance RGBE.")
    layout: CUBE_LAYOUTS = Field("both", description="faces: cube/<face>.<ext>; cross: cube_cross.<ext> (4N x 3N); both.")


class SphereOutput(_Output):
    """Classic sphere map (GL_SPHERE_MAP, reflection vector; centre +Z, rim -Z, +Y up)."""

    size: int = Field(512, ge=1, le=8192, description="Pixels per side. Texels outside the disc are 0.")
    format: HDR_FORMATS = Field("exr", description="exr: half float; exr32: float; hdr: Radiance RGBE.")


class ParaboloidOutput(_Output):
    """Dual paraboloid (Heidrich-Seidel): front = +Z hemisphere, back = -Z, both seen with +Y up."""

    size: int = Field(512, ge=1, le=8192, description="Pixels per side of each of the two images. Texels outside the disc are 0.")
    format: HDR_FORMATS = Field("exr", description="exr: half float; exr32: float; hdr: Radiance RGBE.")


class EquirectOutput(_Output):
    """The panorama resampled (area-weighted) to another size."""

    width: int = Field(1024, ge=2, le=16384, description="Width in texels.")
    height: int = Field(0, ge=0, le=8192, description="Height in texels; 0 = width / 2.")
    format: HDR_FORMATS = Field("exr", description="exr: half float; exr32: float; hdr: Radiance RGBE.")


class IrradianceOutput(_Output):
    """Diffuse irradiance E = integral of L max(0, n.l) dw (not divided by pi), as a small cube and a sphere map."""

    method: Literal["sh9", "direct", "auto"] = Field(
        "auto", description="sh9: 9 spherical harmonics; direct: cosine convolution of ~8k clustered source texels; "
        "auto: sh9 if it agrees with direct within 0.5% and is never negative, else sun + sh9, else direct.")
    size: int = Field(32, ge=1, le=1024, description="Cube face size in texels.")
    sphere_size: int = Field(64, ge=0, le=2048, description="Sphere-map pixels per side; 0 = no sphere map.")
    format: HDR_FORMATS = Field("exr", description="exr: half float; exr32: float; hdr: Radiance RGBE.")
    layout: CUBE_LAYOUTS = Field("both", description="faces: irradiance/<face>.<ext>; cross: irradiance_cross.<ext>; both.")


class SpecularOutput(_Output):
    """GGX-prefiltered cube (split-sum radiance) with a mip chain; mip m stores roughness r_m."""

    size: int = Field(256, ge=1, le=4096, description="Face size of mip 0 in texels (a power of two).")
    mips: int = Field(0, ge=0, le=13, description="Number of mips; 0 = the full chain down to 1 x 1 (log2(size) + 1).")
    roughness: Literal["linear", "filament"] = Field(
        "linear", description="Roughness of mip m of M: linear r = m/(M-1) (glTF-IBL-Sampler); filament: lod = 2r - r^2.")
    method: Literal["spectral", "importance", "dense"] = Field(
        "spectral", description="spectral: the exact texel-sum convolution through band-limited spherical harmonics (default; "
        "~3 s and <= 0.5% error for the 256^2 9-mip chain in the bench); importance: filtered importance sampling "
        "(~200 s at 1024 samples, 2-36% error on sunny/studio maps); dense: texel sum on a matched source mip "
        "(~20 min; for comparisons).")
    samples: int = Field(1024, ge=1, le=65536, description="Samples per texel, method importance only.")
    seed: int = Field(0, ge=0, description="Seed of the per-texel sample rotation, method importance only.")
    verify_samples: int = Field(16, ge=0, le=4096, description="Texels per mip checked against the brute-force texel sum over the source (report metrics); 0 = skip.")
    format: HDR_FORMATS = Field("exr", description="exr: half float; exr32: float; hdr: Radiance RGBE.")
    layout: CUBE_LAYOUTS = Field("both", description="faces: specular/m<mip>_<face>.<ext>; cross: specular_m<mip>_cross.<ext>; both.")

    @model_validator(mode="after")
    def _sampling_options_need_importance(self):
        unused = {"samples", "seed"} & self.model_fields_set
        if unused and self.method != "importance":
            raise ValueError(f"{', '.join(sorted(unused))}: only read by method: importance (method is {self.method})")
        if self.size & (self.size - 1):
            raise ValueError(f"size: {self.size} is not a power of two")
        if self.mips > int(round(math.log2(self.size))) + 1:
            raise ValueError(f"mips: {self.mips} is more than log2(size) + 1 = {int(round(math.log2(self.size))) + 1}")
        return self


class BrdfLutOutput(_Output):
    """Split-sum BRDF table: R = scale, G = bias to F0, for (n.v, roughness), height-correlated Smith GGX."""

    size: int = Field(128, ge=2, le=1024, description="Texels per side (u = n.v, v = roughness, bottom-left origin).")
    samples: int = Field(1024, ge=16, le=65536, description="Hammersley samples per texel.")
    format: Literal["png16", "exr", "exr32"] = Field("png16", description="png16: 16-bit RGB with B = 0; exr: half RG; exr32: float RG.")


OUTPUT_KEYS = ("cube", "sphere", "paraboloid", "equirect", "irradiance", "specular", "brdf_lut")


class EnvmapBudgets(BaseModel):
    """Budgets for ``baker verify`` on an envmap job (metrics from the files on disk)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    white_furnace: float = Field(0.005, ge=0, description="Largest relative error when the job's own settings run on a constant environment: every specular mip = L, irradiance = pi L.")
    energy_error: float = Field(0.01, ge=0, description="Largest |integral of L over the sphere, mip m / source - 1| over the stored specular mips with faces of 4 texels or more.")
    edge_ratio: float = Field(3.0, ge=0, description="Worst cube face edge, worst mip with faces of 8 texels or more: mean jump across the edge over the mean step one texel inside both faces (1.0-1.5 measured on seamless maps).")
    irradiance_negative_fraction: float = Field(0.0, ge=0, le=1, description="Share of stored irradiance texels below zero (SH ringing).")
    fireflies: int = Field(0, ge=0, description="Texels of the convolved outputs (specular mips >= 1, irradiance) brighter than 4x every neighbour.")


class EnvmapJob(BaseModel):
    """Environment-map job: resample a panorama and pre-convolve it for image-based lighting."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str = Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9._-]*$", description="Unique; the job's output folder.")
    type: Literal["envmap"]
    source: str | list[str] | dict[str, str] = Field(
        description="Relative to the YAML file: an equirect .hdr/.exr (2:1), a horizontal cross (4:3), "
        "or six face images as a list in px nx py ny pz nz order or a mapping {px: ..., nx: ..., ...}.")
    source_layout: Literal["auto", "equirect", "cross"] = Field(
        "auto", description="For a single source file: auto = equirect if 2:1, cross if 4:3.")
    cube: CubeOutput | None = Field(None, description="Cube faces; absent = not produced.")
    sphere: SphereOutput | None = Field(None, description="Sphere map; absent = not produced.")
    paraboloid: ParaboloidOutput | None = Field(None, description="Dual paraboloid; absent = not produced.")
    equirect: EquirectOutput | None = Field(None, description="Resampled panorama; absent = not produced.")
    irradiance: IrradianceOutput | None = Field(None, description="Diffuse irradiance; absent = not produced.")
    specular: SpecularOutput | None = Field(None, description="GGX mip chain; absent = not produced.")
    brdf_lut: BrdfLutOutput | None = Field(None, description="Split-sum BRDF table; absent = not produced.")
    ktx2: bool = Field(False, description="Also write cube, specular and irradiance (those produced) as KTX2 RGBA16F with their mips.")
    verify: EnvmapBudgets = EnvmapBudgets()

    @model_validator(mode="before")
    @classmethod
    def _empty_means_defaults(cls, data):
        if isinstance(data, dict):
            return {key: {} if key in OUTPUT_KEYS and value is None else value for key, value in data.items()}
        return data

    @model_validator(mode="after")
    def _six_faces(self):
        if isinstance(self.source, list) and len(self.source) != 6:
            raise ValueError(f"source: a list of faces needs 6 paths (px nx py ny pz nz), got {len(self.source)}")
        if isinstance(self.source, dict) and set(self.source) != set(proj.FACE_NAMES):
            raise ValueError(f"source: a mapping of faces needs exactly the keys {', '.join(proj.FACE_NAMES)}")
        return self

    def input_files(self) -> dict[str, str]:
        if isinstance(self.source, str):
            return {"source": self.source}
        faces = self.source if isinstance(self.source, dict) else dict(zip(proj.FACE_NAMES, self.source))
        return {f"source.{name}": faces[name] for name in proj.FACE_NAMES}


# ------------------------------------------------------------------------------------------- reading


def _rgb(pixels, path):
    """(H, W, C) -> (H, W, 3) float32: grey replicated, alpha dropped; NaN/inf are errors, negatives clamp."""
    channels = pixels.shape[2]
    if channels == 1:
        pixels = np.repeat(pixels, 3, axis=2)
    elif channels == 2:
        raise ImageError(f"{path}: 2-channel image; an environment needs RGB (or grey)")
    pixels = np.ascontiguousarray(pixels[:, :, :3], dtype=np.float32)
    if not np.isfinite(pixels).all():
        raise ImageError(f"{path}: {int((~np.isfinite(pixels)).sum())} NaN or infinite values")
    return pixels


def read_source(job, base_dir):
    """The job's source as an EquirectMap or CubeMap, and a list of warnings."""
    warnings = []
    base_dir = Path(base_dir)
    if isinstance(job.source, str):
        path = base_dir / job.source
        pixels = _rgb(read_image(path), path)
        height, width = pixels.shape[:2]
        layout = job.source_layout
        if layout == "auto":
            layout = "equirect" if width == 2 * height else "cross" if 3 * width == 4 * height else None
            if layout is None:
                raise ImageError(f"{path}: {width} x {height} is neither 2:1 (equirect) nor 4:3 (horizontal cross); set source_layout")
        if layout == "cross":
            try:
                faces = proj.cross_to_faces(pixels)
            except ValueError as exc:
                raise ImageError(f"{path}: {exc}") from None
            env = CubeMap(faces)
        else:
            if width != 2 * height:
                warnings.append(f"{path}: equirect is {width} x {height}, not 2:1; texels are not square in angle")
            env = EquirectMap(pixels)
    else:
        faces_by_name = job.source if isinstance(job.source, dict) else dict(zip(proj.FACE_NAMES, job.source))
        faces = []
        for name in proj.FACE_NAMES:
            path = base_dir / faces_by_name[name]
            face = _rgb(read_image(path), path)
            if face.shape[0] != face.shape[1] or (faces and face.shape != faces[0].shape):
                raise ImageError(f"{path}: face {name} is {face.shape[1]} x {face.shape[0]}; all six faces must be square and the same size")
            faces.append(face)
        env = CubeMap(np.stack(faces))
    negative = int((env.levels[0] < 0).sum())
    if negative:
        warnings.append(f"source: {negative} negative values clamped to 0")
        env = type(env)(np.maximum(env.levels[0], 0.0))
    return env, warnings


# ------------------------------------------------------------------------------------------- writing


def _write(out_dir, relative, pixels, fmt, metadata, outputs, key):
    path = Path(out_dir) / (relative + EXTENSIONS[fmt])
    write_image(path, pixels, fmt=fmt, metadata=metadata)
    outputs.setdefault(key, []).append(str(path.relative_to(out_dir)))


def _write_cube(out_dir, stem, faces, fmt, layout, metadata, outputs, key):
    """Six faces as <stem>/<face>.<ext> and/or a cross <stem>_cross.<ext>."""
    if layout in ("faces", "both"):
        for index, name in enumerate(proj.FACE_NAMES):
            _write(out_dir, f"{stem}/{name}", faces[index], fmt, {**metadata, "baker:face": name}, outputs, key)
    if layout in ("cross", "both"):
        _write(out_dir, f"{stem}_cross", proj.faces_to_cross(faces), fmt, {**metadata, "baker:layout": "horizontal cross"}, outputs, key)


BASE_METADATA = {"baker:convention": "+Y up, right-handed; cube faces in OpenGL order and orientation (px nx py ny pz nz)"}


def _cube_pyramid(faces):
    """(6, N, N, 3) -> the solid-angle-weighted box pyramid while the size stays even (cube.ktx2 mips)."""
    levels = [faces]
    while levels[-1].shape[1] % 2 == 0:
        levels.append(reduce_cube(levels[-1]))
    return levels


def _energy_ratios(source_energy, cubes):
    """Luminance int L dw of each (6, N, N, 3) level over the source's."""
    return [float((cube_energy(level) @ irradiance.LUMINANCE) / (source_energy @ irradiance.LUMINANCE)) for level in cubes]


# ------------------------------------------------------------------------------------------- the job


def run_envmap_job(job: EnvmapJob, *, base_dir: Path, out_dir: Path, progress=None) -> dict:
    """Run one envmap job: read the source, write every requested output into ``out_dir`` atomically.

    Returns the report dict (JSON-serialisable): outputs (paths relative to out_dir), metrics,
    warnings, timings_s, and 'irradiance' / 'specular' sections when those outputs were asked for.
    progress : optional callable progress(stage: str, done: int, total: int).
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    report = {"outputs": {}, "metrics": {}, "warnings": [], "timings_s": {}}
    outputs, metrics, timings = report["outputs"], report["metrics"], report["timings_s"]
    stages = [key for key in OUTPUT_KEYS if getattr(job, key) is not None] + (["ktx2"] if job.ktx2 else [])
    done = 0

    def step(stage):
        nonlocal done
        if progress:
            progress(stage, done, len(stages) + 1)
        done += 1

    def timed(stage, start):
        timings[stage] = round(time.perf_counter() - start, 4)

    # 1. source
    start = time.perf_counter()
    step("read")
    env, warnings = read_source(job, base_dir)
    report["warnings"].extend(warnings)
    source_energy = energy(env)
    shape = env.levels[0].shape
    metrics["source"] = {
        "layout": env.kind, "size": [int(shape[-2]), int(shape[-3])] if env.kind == "equirect" else [int(shape[1])] * 2,
        "energy_rgb": [float(x) for x in source_energy], "max": float(env.levels[0].max()),
        "flux_top_0.1%": irradiance.flux_concentration(env),
    }
    timed("read", start)
    cubes = {}  # face size -> resampled radiance cube, shared by the cube output, specular and KTX2

    def radiance_cube(size):
        if size not in cubes:
            cubes[size] = resample(env, "cube", size)
        return cubes[size]

    default_size = env.pixels.shape[1] // 4 if env.kind == "equirect" else env.faces.shape[1]
    ktx_sources = {}

    def check_upsampling(key, size):
        if size > 2 * default_size:
            report["warnings"].append(f"{key}: face size {size} is over twice the source's ({default_size}): "
                                      "the extra texels are interpolated, not detail")

    # 2. projections
    if job.cube is not None:
        start = time.perf_counter()
        step("cube")
        size = job.cube.size or default_size
        check_upsampling("cube", size)
        faces = radiance_cube(size)
        meta = {**BASE_METADATA, "baker:content": "radiance", "baker:filter": "area-weighted (2x2 sub-texels, bilinear source, matched mip)"}
        _write_cube(out_dir, "cube", faces, job.cube.format, job.cube.layout, meta, outputs, "cube")
        pyramid = _cube_pyramid(faces)
        metrics["cube"] = {"size": size, "energy_ratio_per_mip": _energy_ratios(source_energy, pyramid)}
        ktx_sources["cube"] = (pyramid, {"baker:content": "radiance; mips are solid-angle-weighted box reductions"})
        timed("cube", start)
    for key, projection in (("sphere", "sphere"), ("paraboloid", "paraboloid"), ("equirect", "equirect")):
        options = getattr(job, key)
        if options is None:
            continue
        start = time.perf_counter()
        step(key)
        if key == "equirect":
            height = options.height or options.width // 2
            images = resample(env, projection, height, options.width)
        else:
            images = resample(env, projection, options.size)
        names = {"sphere": ["sphere"], "paraboloid": ["paraboloid_front", "paraboloid_back"], "equirect": ["equirect"]}[key]
        for name, image in zip(names, images):
            _write(out_dir, name, image, options.format, {**BASE_METADATA, "baker:content": "radiance", "baker:projection": name}, outputs, key)
        timed(key, start)

    # 3. irradiance
    if job.irradiance is not None:
        start = time.perf_counter()
        step("irradiance")
        options = job.irradiance
        cube_dirs = proj.cube_texel_dirs(options.size).reshape(-1, 3)
        sphere_dirs = inside = None
        if options.sphere_size:
            s, t = np.meshgrid((np.arange(options.sphere_size) + 0.5) / options.sphere_size,
                               1.0 - (np.arange(options.sphere_size) + 0.5) / options.sphere_size, indexing="xy")
            sphere_dirs, inside = proj.sphere_st_to_dir(s, t)
        dirs = cube_dirs if sphere_dirs is None else np.concatenate([cube_dirs, sphere_dirs[inside]])
        values, info = irradiance.compute_irradiance(env, dirs, method=options.method)
        values = values.astype(np.float32)
        count = cube_dirs.shape[0]
        faces = values[:count].reshape(6, options.size, options.size, 3)
        meta = {**BASE_METADATA, "baker:content": "irradiance E = integral L max(0, n.l) dw (not divided by pi)",
                "baker:method": info["method"]}
        _write_cube(out_dir, "irradiance", faces, options.format, options.layout, meta, outputs, "irradiance")
        if sphere_dirs is not None:
            sphere = np.zeros((options.sphere_size, options.sphere_size, 3), np.float32)
            sphere[inside] = values[count:]
            _write(out_dir, "irradiance_sphere", sphere, options.format, {**meta, "baker:projection": "sphere"}, outputs, "irradiance")
        ktx_sources["irradiance"] = ([faces], {"baker:content": meta["baker:content"]})
        section = {
            "method": info["method"], "requested": options.method, "stored": "E (not E/pi)",
            "sh9": [[float(c) for c in row] for row in info["sh9"]],
            "sh9_basis": "real orthonormal, order Y00 Y1-1(y) Y10(z) Y11(x) Y2-2(xy) Y2-1(yz) Y20(3z^2-1) Y21(xz) Y22(x^2-y^2); "
                         "radiance coefficients; E = sum A_l L_lm Y_lm with A = (pi, 2pi/3, pi/4)",
            "flux_top_0.1%": info["flux_top_0.1%"], "min": float(values.min()),
        }
        if "checks" in info:
            section["checks"] = info["checks"]
        if info["method"] == "sun+sh9":
            section["remainder_sh9"] = [[float(c) for c in row] for row in info["remainder_sh9"]]
            section["lights"] = [{"direction": [float(x) for x in d], "flux_rgb": [float(x) for x in f]}
                                 for d, f in zip(info["lights"]["dirs"], info["lights"]["flux"])]
        if "separation" in info:
            section["separation"] = info["separation"]
        if section["min"] < 0:
            report["warnings"].append(f"irradiance: negative values (min {section['min']:.4g}); method {info['method']} rings on this map")
        report["irradiance"] = section
        timed("irradiance", start)

    # 4. specular
    if job.specular is not None:
        start = time.perf_counter()
        step("specular")
        options = job.specular
        check_upsampling("specular", options.size)
        base = radiance_cube(options.size)
        mips, info = specular.prefilter_specular(
            env, size=options.size, mips=options.mips or None, mapping=options.roughness, method=options.method,
            samples=options.samples, seed=options.seed, base=base,
            progress=progress)
        count = len(mips)
        for m, faces in enumerate(mips):
            r = info["roughness"][m]
            meta = {**BASE_METADATA, "baker:content": "GGX-prefiltered radiance (split-sum, n = v = r)",
                    "baker:mip": m, "baker:mips": count, "baker:roughness": r, "baker:alpha": r * r,
                    "baker:roughness_mapping": options.roughness, "baker:method": options.method if m else "resample"}
            if options.layout in ("faces", "both"):
                for index, name in enumerate(proj.FACE_NAMES):
                    _write(out_dir, f"specular/m{m}_{name}", faces[index], options.format, {**meta, "baker:face": name}, outputs, "specular")
            if options.layout in ("cross", "both"):
                _write(out_dir, f"specular_m{m}_cross", proj.faces_to_cross(faces), options.format, meta, outputs, "specular")
        ktx_sources["specular"] = (mips, {"baker:content": "GGX-prefiltered radiance",
                                          "baker:roughness": " ".join(f"{r:.6g}" for r in info["roughness"])})
        section = {"method": options.method, "roughness_per_mip": info["roughness"], "alpha_per_mip": [r * r for r in info["roughness"]],
                   "mapping": options.roughness, "sizes": info["sizes"],
                   "energy_ratio_per_mip": _energy_ratios(source_energy, mips)}
        for key in ("band_limits", "kernel_tail", "source_grid", "samples"):
            if info.get(key) is not None:
                section[key] = info[key]
        timed("specular", start)
        if options.verify_samples:
            verify_start = time.perf_counter()
            section["verify"] = verify_specular(env, mips, info["roughness"], count=options.verify_samples)
            section["verify"]["samples"] = options.verify_samples
            timed("specular_verify", verify_start)
        convolved = [m for m, r in enumerate(info["roughness"]) if r > 0]
        for m, tail, band in zip(convolved, info.get("kernel_tail", []), info.get("band_limits", [])):
            if tail > 1e-5:
                report["warnings"].append(f"specular mip {m}: roughness {info['roughness'][m]:.3f} is sharper than the source "
                                          f"resolves (kernel spectral tail {tail:.1e} at band {band})")
        report["specular"] = section

    # 5. BRDF table
    if job.brdf_lut is not None:
        start = time.perf_counter()
        step("brdf_lut")
        options = job.brdf_lut
        table = brdf.split_sum_lut(options.size, samples=options.samples)
        pixels = np.concatenate([table, np.zeros(table.shape[:2] + (1,), np.float32)], axis=2) if options.format == "png16" else table
        meta = {"baker:content": "split-sum BRDF: R = scale, G = bias (to F0; F90 = 1)" + ("; B = 0" if options.format == "png16" else ""),
                "baker:axes": "u = n.v, v = roughness (perceptual, alpha = r^2), bottom-left origin",
                "baker:model": "GGX, height-correlated Smith visibility, Schlick Fresnel", "baker:samples": options.samples}
        _write(out_dir, "brdf_lut", pixels, options.format, meta, outputs, "brdf_lut")
        metrics["brdf_lut"] = {"max_scale_plus_bias": float((table[..., 0] + table[..., 1]).max())}
        timed("brdf_lut", start)

    # 6. KTX2
    if job.ktx2:
        start = time.perf_counter()
        step("ktx2")
        if not ktx_sources:
            report["warnings"].append("ktx2: true but no cube, specular or irradiance output to write")
        for name, (levels, meta) in ktx_sources.items():
            path = out_dir / f"{name}.ktx2"
            ktx2.write_cube_ktx2(path, levels, metadata=meta)
            outputs.setdefault("ktx2", []).append(str(path.relative_to(out_dir)))
        timed("ktx2", start)
    if progress:
        progress("done", len(stages) + 1, len(stages) + 1)
    return report


def verify_specular(env, mips, roughness, *, count=16, seed=0):
    """Spot check of every mip > 0 against the brute-force texel sum at ``count`` texels per mip.

    Texels are drawn with a fixed seed; the error is |out - ref|_1 / |ref|_1 (RGB) per texel.
    Returns {'mean_relative_error_per_mip': [...], 'max_relative_error_per_mip': [...]} (mip 0: None).
    """
    rng = np.random.default_rng(seed)
    means, maxima = [], []
    for m, faces in enumerate(mips):
        if roughness[m] <= 0:
            means.append(None)
            maxima.append(None)
            continue
        size = faces.shape[1]
        flat = rng.choice(6 * size * size, size=min(count, 6 * size * size), replace=False)
        dirs = proj.cube_texel_dirs(size).reshape(-1, 3)[flat]
        reference = specular.prefilter_reference(env, dirs, roughness[m], precise=False)
        error = budgets.relative_errors(faces.reshape(-1, 3)[flat], reference)
        means.append(float(error.mean()))
        maxima.append(float(error.max()))
    worst = max(e for e in means if e is not None) if any(e is not None for e in means) else 0.0
    return {"mean_relative_error_per_mip": means, "max_relative_error_per_mip": maxima,
            "budget_mean": budgets.TOLERANCES["specular_mean"], "within_budget": worst <= budgets.TOLERANCES["specular_mean"]}


def run(job, run):
    """The job's outputs, with its stages as progress events (baker.pipeline.JobRun)."""

    def progress(stage, done, total):
        if stage != run.stage_name:
            run.stage_name = stage
            run.events("stage", stage)
        run.events("progress", stage, done, total)

    result = run_envmap_job(job, base_dir=run.base_dir, out_dir=run.out_dir, progress=progress)
    run.timings.update(result.pop("timings_s"))
    run.metrics.update(result.pop("metrics"))
    run.outputs.update(result.pop("outputs"))
    for warning in result.pop("warnings"):
        run.warn(warning)
    run.metrics.update(result)  # the irradiance and specular sections


def check_input(key, path):
    """Every input is a source image, read as the read stage does (``baker validate``)."""
    read_image(path)


# ------------------------------------------------------------------------------------------- verify
def read_cube(out_dir, files, prefix):
    """(6, N, N, C) faces of one cube among an output list: '<prefix>px.exr'... or a '<...>cross' file."""
    by_name = {Path(f).stem.removeprefix(Path(prefix).name): f for f in files if f.startswith(prefix)}
    if all(name in by_name for name in proj.FACE_NAMES):
        return np.stack([read_image(out_dir / by_name[name]) for name in proj.FACE_NAMES])
    cross = [f for f in files if Path(f).stem == f"{prefix.rstrip('/_')}_cross" or Path(f).stem == f"{prefix}cross"]
    if not cross:
        raise BakerError(f"{out_dir}: no cube faces or cross for {prefix!r} among the outputs")
    return proj.cross_to_faces(read_image(out_dir / cross[0]))


def cube_edge_ratio(faces):
    """Worst face edge: mean relative jump across the edge / the mean step beside it inside both faces.

    faces : (6, N, N, C). The jump between each edge texel and its neighbour across the edge (found
    through the direction of the edge point, baker.envmap.projections) is compared with the mean
    step one texel inside each of the two faces; the 24 face edges are scored separately, so one bad
    edge is not averaged away. About 1 for a seamless map: the image changes across the edge as it
    does next to it; a seam is a jump the slopes beside it do not explain.
    """
    size = faces.shape[1]
    luminance = _luminance(faces)
    idx = np.arange(size)
    sides = ((idx, 0 * idx, -1, 0), (idx, 0 * idx + size - 1, 1, 0), (0 * idx, idx, 0, -1), (0 * idx + size - 1, idx, 0, 1))
    worst = 0.0
    for face in range(6):
        for rows, cols, ds, dt in sides:
            # a hair beyond the edge point: the neighbour's edge texel at the same place along the edge;
            # 1.5 texels beyond: the neighbour's next texel inward
            def across(offset):
                s = (cols + 0.5) / size if ds == 0 else np.full(size, 1.0 + offset if ds > 0 else -offset)
                t = (rows + 0.5) / size if dt == 0 else np.full(size, 1.0 + offset if dt > 0 else -offset)
                other, s2, t2 = proj.dir_to_face_st(proj.face_st_to_dir(np.full(size, face), s, t))
                i2 = np.clip((t2 * size).astype(np.int64), 0, size - 1)
                j2 = np.clip((s2 * size).astype(np.int64), 0, size - 1)
                return luminance[other, i2, j2]

            edge, beyond, beyond_inner = luminance[face, rows, cols], across(1e-9), across(1.5 / size)
            jump = np.mean(_relative_difference(edge, beyond))
            slope = 0.5 * (np.mean(_relative_difference(edge, luminance[face, rows - dt, cols - ds]))
                           + np.mean(_relative_difference(beyond, beyond_inner)))
            worst = max(worst, float(jump / max(slope, 1e-4)))
    return worst


def count_fireflies(faces, *, factor=4.0):
    """Texels (away from face borders) brighter than ``factor`` times each of their 8 neighbours."""
    lum = _luminance(faces)
    if lum.shape[1] < 3:
        return 0
    centre = lum[:, 1:-1, 1:-1]
    neighbours = np.max([lum[:, 1 + di:lum.shape[1] - 1 + di, 1 + dj:lum.shape[2] - 1 + dj]
                         for di in (-1, 0, 1) for dj in (-1, 0, 1) if di or dj], axis=0)
    floor = 1e-3 * float(lum.max())
    return int(np.count_nonzero((centre > factor * neighbours) & (centre > floor)))


def verify(job, ctx):
    """Energy, edge, negative-irradiance and firefly checks of the stored outputs; the white furnace."""
    out_dir, report = ctx.out_dir, ctx.report
    budgets, outputs, metrics = job.verify, report["outputs"], {}
    source_energy = float(np.asarray(report["metrics"]["source"]["energy_rgb"])[:3] @ LUMINANCE)
    mips = []
    if "specular" in outputs:
        folder = "specular/" if any(f.startswith("specular/") for f in outputs["specular"]) else "specular_"
        mips = [read_cube(out_dir, outputs["specular"], f"{folder}m{mip}_")
                for mip in range(len(report["metrics"]["specular"]["sizes"]))]
        errors = [abs(float((_luminance(f) * proj.cube_texel_solid_angles(f.shape[1])).sum()) / source_energy - 1.0)
                  for f in mips if f.shape[1] >= 4]
        metrics["energy_error"] = max(errors) if errors else 0.0
        metrics["edge_ratio"] = max(cube_edge_ratio(f) for f in mips if f.shape[1] >= 8)  # coarser: no slope to compare with
        metrics["fireflies"] = sum(count_fireflies(f) for f in mips[1:])
    elif "cube" in outputs:
        metrics["edge_ratio"] = cube_edge_ratio(read_cube(out_dir, outputs["cube"], "cube/"))
    if "irradiance" in outputs:
        irradiance = read_cube(out_dir, outputs["irradiance"], "irradiance/")
        metrics["irradiance_negative_fraction"] = float((irradiance[..., :3] < 0).any(axis=-1).mean())
        metrics["fireflies"] = metrics.get("fireflies", 0) + count_fireflies(irradiance)
        checks = report["metrics"]["irradiance"].get("checks", {})
        if checks.get("sh9_min", 0.0) < 0:
            ctx.note(
                f"SH9 would ring negative on this map (min {checks['sh9_min']:.3g}); irradiance used "
                f"'{report['metrics']['irradiance']['method']}'")

    # white furnace: the job's own settings on a constant environment L = 1
    if "specular" in outputs or "irradiance" in outputs:
        width, height = report["metrics"]["source"]["size"]
        with tempfile.TemporaryDirectory() as folder:
            folder = Path(folder)
            write_image(folder / "white.exr", np.ones((height, width, 3), np.float32), fmt="exr32")
            white = job.model_copy(update={"source": str(folder / "white.exr"), "source_layout": "auto", "ktx2": False,
                                           "cube": None, "sphere": None, "paraboloid": None, "equirect": None,
                                           "brdf_lut": None})
            if white.specular is not None:
                white = white.model_copy(update={"specular": white.specular.model_copy(update={"verify_samples": 0, "layout": "faces"})})
            if white.irradiance is not None:
                white = white.model_copy(update={"irradiance": white.irradiance.model_copy(update={"layout": "faces", "sphere_size": 0})})
            furnace = run_envmap_job(white, base_dir=folder, out_dir=folder / "out")
            worst = 0.0
            for mip in range(len(furnace["metrics"].get("specular", {}).get("sizes", []))):
                faces = read_cube(folder / "out", furnace["outputs"]["specular"], f"specular/m{mip}_")
                worst = max(worst, float(np.abs(faces[..., :3] - 1.0).max()))
            if "irradiance" in furnace["outputs"]:
                faces = read_cube(folder / "out", furnace["outputs"]["irradiance"], "irradiance/")
                worst = max(worst, float(np.abs(faces[..., :3] / np.pi - 1.0).max()))
            metrics["white_furnace"] = worst
    ctx.check("envmap", metrics, budgets)


def _luminance(pixels):
    return np.asarray(pixels[..., :3], np.float64) @ LUMINANCE


def _relative_difference(a, b):
    return np.abs(a - b) / np.maximum(0.5 * (np.abs(a) + np.abs(b)), 1e-12)


# ------------------------------------------------------------------------------------------- report viewer
VIEWER_HEIGHT = 128  # rows of the equirect the report's 3D viewer lights with (image-based lighting)


def environment(out_dir, report):
    """The job's radiance as a small equirect (VIEWER_HEIGHT x 2 VIEWER_HEIGHT, 3 channels, row 0 the
    zenith), area-resampled from its equirect output, else its cube; None when it wrote neither."""
    outputs, out_dir = report.get("outputs", {}), Path(out_dir)
    if outputs.get("equirect"):
        env = EquirectMap(read_image(out_dir / outputs["equirect"][0])[..., :3])
    elif outputs.get("cube"):
        env = CubeMap(read_cube(out_dir, outputs["cube"], "cube/")[..., :3])
    else:
        return None
    return resample(env, "equirect", VIEWER_HEIGHT, 2 * VIEWER_HEIGHT)[0][..., :3]


JOB_TYPE = JobType(name="envmap", config=EnvmapJob, run=run, verify=verify, check_input=check_input,
                   environment=environment)
