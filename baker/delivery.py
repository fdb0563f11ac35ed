"""How a bake job's maps are delivered: their file names (``naming``), channel-packed PNGs
(``pack``), and the 8-bit PNGs the GLB embeds (made from the 16-bit / EXR masters).

File names. ``naming`` is a template over {job} (the job's name), {map} (the map's name, its key
under ``maps:``, or the pack's name) and {painter} (the name Substance Painter's mesh-map slots
auto-assign, ``MapType.painter``; the map's name where Painter has none); the extension is the
format's. ``painter`` is the preset "{job}_{painter}" (Painter matches "<texture set>_<identifier>"
file names: ambient_occlusion, normal_base, world_space_normals, position, thickness, curvature,
height_base, bent_normals_base). The default "{map}" gives normal.png, ao.png, ...
``output_stem`` is the one place a bake job's map file names are decided; report.json lists them
under ``outputs``, and verify, chart and the up-to-date check read them from there.

Packing. ``pack: {orm: {r: ao, g: 0.5, b: 0}}`` writes orm.png: each channel a single-channel map
(``ao``), one channel of a map (``normal.g``) or a constant in [0, 1] (``roughness`` and
``metallic`` are not baked: give numbers). Without ``a`` the PNG is RGB (missing r/g/b read 0),
with it RGBA. A pack whose ``r`` is the map the GLB uses as occlusionTexture and which gives ``g``
and ``b`` follows glTF's occlusion-roughness-metallic convention: the GLB references it as both
occlusionTexture (R) and metallicRoughnessTexture (G roughness, B metallic).

Deliverables. The GLB's textures are 8-bit PNGs: the master's own values when it is an 8-bit PNG,
else the master's values ordered-dithered to 8 bits (baker.io.images.dither_to_8bit); without
colour chunks (glTF says how each slot is encoded and viewers must ignore PNG colour information;
the Khronos validator warns of it), the master's text metadata kept.
"""

import string
from typing import Literal

import numpy as np
from pydantic import Field

from baker.io.images import dither_to_8bit, png_bytes, quantise
from baker.options import Strict

CHANNELS = "rgba"
NAMING_PRESETS = {"painter": "{job}_{painter}"}
NAMING_FIELDS = ("job", "map", "painter")
SAFE = set(string.ascii_letters + string.digits + "._-")


class Pack(Strict):
    """One channel-packed PNG: each channel a map this job bakes (``ao``; ``normal.g`` for one channel
    of a multi-channel map) or a constant in [0, 1]; absent r/g/b = 0, absent a = no alpha."""

    r: str | float | None = Field(None, description="Red: a map name, map.channel, or a number in [0, 1].")
    g: str | float | None = Field(None, description="Green: as r (glTF ORM: roughness).")
    b: str | float | None = Field(None, description="Blue: as r (glTF ORM: metallic).")
    a: str | float | None = Field(None, description="Alpha: as r; absent = an RGB PNG.")
    format: Literal["png8", "png16"] = Field("png16", description="8- or 16-bit PNG, linear.")

    def sources(self):
        """[(channel, value)] of the channels given, in r g b a order."""
        return [(c, getattr(self, c)) for c in CHANNELS if getattr(self, c) is not None]


def check_naming(naming: str) -> str:
    """``naming`` as given, when it is a preset or a template over NAMING_FIELDS that names each
    output apart ({map} or {painter}) with file-name-safe literal text; else ValueError."""
    template = NAMING_PRESETS.get(naming, naming)
    try:
        parts = list(string.Formatter().parse(template))
    except ValueError as exc:
        raise ValueError(f"{naming!r} is not a file name template ({exc})") from None
    fields = {name for _, name, _, _ in parts if name is not None}
    unknown = fields - set(NAMING_FIELDS)
    if unknown or any(spec or conversion for _, name, spec, conversion in parts if name is not None):
        raise ValueError(f"{naming!r}: a template's fields are {', '.join('{' + f + '}' for f in NAMING_FIELDS)}"
                         f" without format specs (or a preset: {', '.join(NAMING_PRESETS)})")
    if not fields & {"map", "painter"}:
        raise ValueError(f"{naming!r}: the template must contain {{map}} or {{painter}}, or every map gets one name")
    literal = "".join(text for text, *_ in parts)
    if set(literal) - SAFE:
        raise ValueError(f"{naming!r}: file names may hold letters, digits, '.', '_' and '-' only")
    return naming


def output_stem(job, name) -> str:
    """The file name, less its extension, of the bake job's output ``name`` (a map or a pack)."""
    from baker.bakes import MAP_TYPES

    map_type = MAP_TYPES.get(name)
    painter = map_type.painter if map_type is not None and map_type.painter else name
    return NAMING_PRESETS.get(job.naming, job.naming).format(job=job.name, map=name, painter=painter)


def check_packs(job, map_types) -> None:
    """The job's ``pack`` entries name maps it bakes, channels those maps have, and file names no
    other output has; ValueError naming the YAML field otherwise."""
    baked = {name: t for name, t in map_types.items() if getattr(job.maps, name) is not None}
    for pack_name, pack in job.pack.items():
        where = f"pack.{pack_name}"
        if not pack_name or set(pack_name) - SAFE or pack_name in map_types or pack_name == "mesh":
            raise ValueError(f"{where}: a pack's name is its output's name: letters, digits, . _ - and not a map "
                             "type or 'mesh'")
        if not pack.sources():
            raise ValueError(f"{where}: give at least one of r, g, b, a")
        for channel, value in pack.sources():
            if isinstance(value, float):
                if not 0.0 <= value <= 1.0:
                    raise ValueError(f"{where}.{channel}: {value:g} is outside [0, 1]")
                continue
            map_name, _, picked = value.partition(".")
            if map_name not in baked:
                hint = " (roughness and metallic are not baked: give a number in [0, 1])" \
                    if map_name in ("roughness", "metallic") else ""
                raise ValueError(f"{where}.{channel}: {value!r} is not a map this job bakes "
                                 f"(maps: {', '.join(baked) or 'none'}) nor a number in [0, 1]{hint}")
            count = baked[map_name].channels
            if picked and (picked not in CHANNELS[:count]):
                raise ValueError(f"{where}.{channel}: {value!r}: {map_name} has the channels "
                                 f"{', '.join(CHANNELS[:count])}")
            if not picked and count > 1:
                raise ValueError(f"{where}.{channel}: {map_name} has {count} channels: pick one, e.g. "
                                 f"{map_name}.{CHANNELS[0]}")
    stems = [output_stem(job, name) for name in [*baked, *job.pack]]
    twice = sorted({stem for stem in stems if stems.count(stem) > 1})
    if twice:
        raise ValueError(f"naming: {job.naming!r} gives two outputs the file name {twice[0]!r}; rename the pack")


def packed_maps(job) -> set[str]:
    """The names of the maps the job's packs read."""
    return {value.partition(".")[0] for pack in job.pack.values() for _, value in pack.sources()
            if isinstance(value, str)}


def pack_pixels(pack, images, *, height, width):
    """(pixels (H, W, 3 or 4) float32, clipped {channel: texels}) of ``pack``: images {map name:
    (H, W) or (H, W, C) float pixels} of the maps it reads (the job's size), constants broadcast;
    values outside [0, 1] (a map in mesh units, such as displacement) are clipped and counted."""
    out = np.zeros((height, width, 4 if pack.a is not None else 3), np.float32)
    for channel, value in pack.sources():
        if isinstance(value, float):
            out[..., CHANNELS.index(channel)] = value
            continue
        map_name, _, picked = value.partition(".")
        pixels = images[map_name]
        pixels = pixels[..., None] if pixels.ndim == 2 else pixels
        out[..., CHANNELS.index(channel)] = pixels[..., CHANNELS.index(picked) if picked else 0]
    outside = (out < 0.0) | (out > 1.0)
    clipped = {c: int(outside[..., k].sum()) for k, c in enumerate(CHANNELS[:out.shape[2]]) if outside[..., k].any()}
    return np.clip(out, 0.0, 1.0), clipped


def orm_slots(pack, slot_of) -> tuple[str, ...]:
    """The glTF slots a pack fills: occlusionTexture and metallicRoughnessTexture when its r is the
    map (slot_of: {map name: its MapResult.slot}) in occlusionTexture and it gives g and b; else none."""
    if isinstance(pack.r, str) and slot_of.get(pack.r) == "occlusionTexture" and pack.g is not None \
            and pack.b is not None:
        return ("occlusionTexture", "metallicRoughnessTexture")
    return ()


def glb_png(stem, pixels, fmt, metadata):
    """(name, 8-bit PNG bytes) the GLB embeds for a map stored as ``fmt``: an 8-bit master's values
    as they are, else the master's values dithered to 8 bits; untagged, the master's metadata kept."""
    if fmt == "png8":
        pixels = np.asarray(pixels, np.float32)
        data = quantise(pixels[..., None] if pixels.ndim == 2 else pixels, np.uint8)
        return stem, png_bytes(data, metadata=metadata, colour=None)
    data = dither_to_8bit(pixels)
    return stem, png_bytes(data, metadata={**metadata, "baker:dither": "16x16 Bayer, from the master"}, colour=None)
