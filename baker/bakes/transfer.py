"""Texture transfer (``maps.transfer``): the high-poly's own textures (a scan's or a sculpt's
base colour, roughness, normal map ...) moved onto the low-poly's UVs, one file per input,
``transfer_<key>.png``.

At each texel's projection hit (baker.projection.project(hit_faces=True): the hit of the texel's
sub-sample nearest its centre) the high-poly's UV is interpolated with the hit's barycentrics
and the texture sampled there: trilinear, repeat addressing (baker.shading.sample_trilinear), in
the mip level whose texel matches the texel's footprint on the high-poly's texture:

    footprint (high-poly texture texels, per edge) L = sqrt( A_uv_low_texel * (A_ws / A_uv)_low face
                                                             * (A_uv / A_ws)_high face * Wt * Ht )
    level = log2(L), clipped to [0, levels - 1]

with A_uv_low_texel = 1 / (W H) the texel's UV area, the area ratios of the low-poly face under
the texel centre and of the hit high-poly face, Wt x Ht the texture's size (an isotropic
footprint: a texel stretched one way is filtered at the geometric mean of its two edges).

The textures: the files ``inputs`` names, one per key, for every face; and for each key not
given, a glTF high-poly's own material textures (baker.io.mesh.GLTF_TEXTURES: base_color,
metallic_roughness, normal, occlusion, emissive, when some material has that texture): each hit
samples its own face's material's texture, times its factor (baseColorFactor, roughness and
metallic factors on G and B, emissiveFactor), or takes the factor alone where its material has
no such texture (a flat normal for ``normal``); so the parts of a multi-part high-poly transfer
each its own textures. The metadata's baker:source names the file or the glTF materials.

Colour spaces (baker.conventions): ``base_color`` and ``emissive`` in an 8/16-bit file and in a
glTF are sRGB-encoded: decoded to linear, filtered, sampled and multiplied by their factor in
linear, encoded to sRGB again; in EXR/HDR they are linear (and the output sRGB). Every other input
is linear and stays so, except ``normal``: a tangent-space normal map of the high-poly (a file's
green axis ``convention``, a glTF's opengl), filtered as stored colours, decoded, turned
into object space through the high-poly's tangent frame at the hit (per face: T, B the gradients
of the position along its u, v; N its shading normal at the hit, interpolated like the
projection's; T and B Gram-Schmidt against N, B's sign kept), and re-expressed in the low-poly's
tangent frame at the texel centre (the frame the normal bake uses: n, T orthogonalised, B = w n x t).
The high-poly's per-face frames are not MikkTSpace's per-vertex ones: on a curved high-poly whose
normal map was baked against MikkTSpace, expect small differences.

Missed texels are filled from neighbours inside the UV islands, then ``padding`` rings
(baker.bakes.position.fill_at_hits); the count is in the report and a warning.
"""

from pathlib import Path
from typing import Annotated, Literal

import numpy as np
from pydantic import Field, StringConstraints

from baker.bakes.position import fill_at_hits
from baker.conventions import decode_normals, encode_normals, linear_to_srgb, srgb_to_linear
from baker.errors import BakerError
from baker.options import Strict
from baker.registry import MapImage, MapResult, MapType

LINEAR_FILES = (".exr", ".hdr")
COLOUR_KEYS = ("base_color", "emissive")  # sRGB-encoded (in 8/16-bit files and in glTF), the rest linear


class TransferMap(Strict):
    """The high-poly's textures sampled at each texel's hit, re-expressed on the low-poly's UVs:
    transfer_<key>.png per input."""

    inputs: dict[Annotated[str, StringConstraints(pattern=r"^[a-z][a-z0-9_]*$")], str] = Field(default_factory=dict, description=(
        "Textures of the high-poly (on its own UVs), relative to the YAML file, by key: base_color and emissive "
        "(sRGB), normal (tangent-space, see convention), any other key (roughness, metallic, ...) linear. Writes "
        "transfer_<key>.png. The keys not given come from a glTF high-poly's own material textures, each part's "
        "material's: base_color, metallic_roughness, normal, occlusion, emissive (when some material has one)."))
    convention: Literal["opengl", "directx"] = Field("opengl", description=(
        "Green axis of the input normal map file and of the transferred one (a glTF normal texture is opengl)."))
    format: Literal["png8", "png16"] = Field("png8", description="8- or 16-bit output files.")

    def input_files(self) -> dict[str, str]:
        return {f"inputs.{key}": path for key, path in self.inputs.items()}


class TransferBudgets(Strict):
    """Budgets for texture transfer."""

    missed_texel_fraction: float = Field(0.01, ge=0, le=1, description=(
        "Share of covered texels whose rays found no high-poly (filled from neighbours)."))


def projection(options):
    return {"hit_faces": True, "high_textures": True}


def bake(options, state):
    """One transfer_<key> image per input (the given files', then the high-poly's glTF textures');
    metrics levels {key: [min, median, max] mip level}, missed_texels, missed_texel_fraction."""
    from baker.texels import texel_samples  # numba: off the `baker schema` / `baker --help` path

    p, low, target = state.projection, state.low, state.target
    height, width = p.covered.shape
    sources = _sources(options, state)
    corner_uv = target.corner_values("uv")
    if corner_uv is None:
        raise BakerError(f"maps.transfer: {target.source} has no UVs to sample its textures at")
    # 1. the texels with a hit, their high-poly face, barycentrics, UV and material there
    low_face, low_bary, _ = texel_samples(low["uv"], low["faces"], height, width)
    valid = (p.hit_face >= 0) & (low_face >= 0)
    texels = np.flatnonzero(valid)
    face = p.hit_face.reshape(-1)[texels]
    b = p.hit_bary.reshape(-1, 2)[texels].astype(np.float64)
    weights = np.column_stack([1.0 - b[:, 0] - b[:, 1], b[:, 0], b[:, 1]])
    uv = np.einsum("nk,nkc->nc", weights, corner_uv[face])
    material = target.material[face] if target.material is not None else np.zeros(len(face), np.int64)
    # 2. the texel's footprint on the high-poly's UVs (UV area), for the mip level
    low_ratio = _area(low["positions"][low["faces"]]) / np.maximum(_area(low["uv"][low["faces"]]), 1e-300)
    high_corners = target.positions[target.faces[face]]
    high_ratio = _area(corner_uv[face]) / np.maximum(_area(high_corners), 1e-300)
    footprint_uv = low_ratio[low_face.reshape(-1)[texels]] * high_ratio / (width * height)

    images, levels = [], {}
    frames = None
    for key, (slots, srgb, convention, label) in sources.items():  # a loop over the input textures
        values, level = _sample(slots, uv, footprint_uv, material, srgb)
        levels[key] = [float(np.min(level)), float(np.median(level)), float(np.max(level))] if len(level) else []
        channels = values.shape[1]
        background = np.zeros(channels)
        if key == "normal":
            if channels < 3:
                raise BakerError(f"maps.transfer.inputs.normal: {label} has {channels} channel(s); a normal map has 3")
            if frames is None:
                frames = _frames(state, face, b, high_corners, corner_uv[face], low_face.reshape(-1)[texels],
                                 low_bary.reshape(-1, 2)[texels])
            high_t, high_b, high_n, low_t, low_b, low_n = frames
            m = decode_normals(values[:, :3], convention=convention)
            h = _unit(m[:, :1] * high_t + m[:, 1:2] * high_b + m[:, 2:3] * high_n)
            tangent_space = np.stack([(h * low_t).sum(1), (h * low_b).sum(1), (h * low_n).sum(1)], axis=1)
            values[:, :3] = encode_normals(_unit(tangent_space), convention=options.convention)
            background[:3] = encode_normals(np.array([0.0, 0.0, 1.0]), convention=options.convention)
        elif srgb:
            values[:, :3] = linear_to_srgb(values[:, :3])
        pixels = np.zeros((height * width, channels), np.float32)
        pixels[texels] = values
        pixels = fill_at_hits(pixels.reshape(height, width, channels), valid, p.covered, padding=state.job.padding,
                              background=background)
        encoding = ("sRGB" if srgb else f"tangent-space normal, RGB = (n + 1) / 2, {options.convention}"
                    if key == "normal" else "linear")
        metadata = {"baker:map": "transfer", "baker:transfer_input": key, "baker:source": label,
                    "baker:encoding": encoding}
        images.append(MapImage(f"transfer_{key}", pixels, options.format, metadata))

    covered = int(p.covered.sum())
    missed = int((p.covered & ~valid).sum())
    metrics = {"levels": levels, "missed_texels": missed, "missed_texel_fraction": missed / covered if covered else 0.0}
    warnings = (f"transfer: {missed} texels found no high-poly (filled from neighbours)",) if missed else ()
    return MapResult(tuple(images), metrics=metrics, warnings=warnings)


def _sources(options, state):
    """What each output samples: {key: (slots, srgb, convention of a normal map, label)}, the given
    files' keys first, then the glTF keys (GLTF_TEXTURES order) that some material of the high-poly
    has a texture for. slots: [(material index, or None = every face; pixels (H, W, C) float32 as
    stored, or None; factor (C,) or None)]: a file is one slot for every face; a glTF key one slot
    per material, its texture times its factor, or without that texture its factor alone (the
    normal's: flat)."""
    from baker.io.images import read_image
    from baker.io.mesh import GLTF_TEXTURES

    sources = {}
    for key, path in options.inputs.items():
        file = state.run.inputs[f"maps.transfer.inputs.{key}"]
        srgb = key in COLOUR_KEYS and Path(file).suffix.lower() not in LINEAR_FILES
        pixels = np.asarray(read_image(file), np.float32)
        sources[key] = ([(None, pixels, None)], srgb, options.convention, Path(path).name)
    target = state.target
    flat = encode_normals(np.array([0.0, 0.0, 1.0]), convention="opengl")
    for key in GLTF_TEXTURES:
        if key in sources or not any(t[key][0] is not None for t in target.textures):
            continue
        slots = [(m, pixels, factor if pixels is not None or key != "normal" else flat)
                 for m, (pixels, factor) in enumerate(t[key] for t in target.textures)]
        names = [name for name, t in zip(target.material_names, target.textures) if t[key][0] is not None]
        sources[key] = (slots, key in COLOUR_KEYS, "opengl", "glTF material " + ", ".join(sorted(names)))
    if not sources:
        raise BakerError(f"maps.transfer: no inputs given and {target.source} has no glTF material textures "
                         "(base colour, metallic-roughness, normal, occlusion, emissive) to transfer")
    return sources


def _sample(slots, uv, footprint_uv, material, srgb):
    """The N hits' values of one output: (N, C) float32 linear (C: the widest slot's; a narrower
    one is padded with 1: an opaque alpha) and the mip levels sampled at (M,), the hits that read a
    texture. uv (N, 2), footprint_uv (N,) the texel's footprint in the high-poly's UV area,
    material (N,) each hit's material; srgb: the textures' RGB is sRGB-encoded (decoded here)."""
    from baker.shading import mip_chain, sample_trilinear

    channels = max(len(c) if pixels is None else pixels.shape[2] for _, pixels, c in slots)
    values = np.ones((len(uv), channels), np.float32)
    levels = []
    for m, pixels, factor in slots:  # a loop over materials: a handful
        at = slice(None) if m is None else np.flatnonzero(material == m)
        if pixels is None:
            n = min(len(factor), channels)
            values[at, :n] = factor[:n]
            continue
        texture = pixels.copy()
        if srgb:
            texture[..., :3] = srgb_to_linear(texture[..., :3])
        level = 0.5 * np.log2(np.maximum(footprint_uv[at] * texture.shape[0] * texture.shape[1], 1e-300))
        sampled = sample_trilinear(mip_chain(texture), uv[at], level)
        if factor is not None:
            sampled = sampled * factor
        values[at, :sampled.shape[1]] = sampled
        levels.append(level)
    return values, np.concatenate(levels) if levels else np.zeros(0)


def verify(options, budgets, ctx):
    """The share of covered texels that found no high-poly, from the bake's report."""
    return {"missed_texel_fraction": ctx.report["metrics"]["transfer"]["missed_texel_fraction"]}


def _frames(state, face, b, high_corners, high_uv, low_face, low_bary):
    """Unit (N, 3) tangent frames at N hits: the high-poly's (t, b, n) at the hit (see the module
    docstring) and the low-poly's at the texel centre (low face, barycentrics)."""
    # the high-poly: position gradients along u and v per face, its shading normal at the hit
    e1, e2 = high_corners[:, 1] - high_corners[:, 0], high_corners[:, 2] - high_corners[:, 0]
    d1, d2 = high_uv[:, 1] - high_uv[:, 0], high_uv[:, 2] - high_uv[:, 0]
    det = d1[:, 0] * d2[:, 1] - d2[:, 0] * d1[:, 1]
    det = np.where(np.abs(det) > 1e-300, det, 1e-300)[:, None]
    along_u = (e1 * d2[:, 1:2] - e2 * d1[:, 1:2]) / det
    along_v = (e2 * d1[:, 0:1] - e1 * d2[:, 0:1]) / det
    shading = state.shading
    if shading.normals is None:
        n = _unit(np.cross(e1, e2))
    else:
        corners = np.asarray(shading.normals, np.float64)[shading.faces[face]]
        n = _unit(corners[:, 0] + b[:, :1] * (corners[:, 1] - corners[:, 0]) + b[:, 1:] * (corners[:, 2] - corners[:, 0]))
    t = _unit(along_u - (along_u * n).sum(1, keepdims=True) * n)
    bitangent = np.cross(n, t)
    bitangent *= np.where((bitangent * along_v).sum(1, keepdims=True) < 0, -1.0, 1.0)
    # the low-poly at the texel centre, as the normal bake builds its frame
    low = state.low
    corners = low["faces"][low_face]
    weights = np.column_stack([1.0 - low_bary[:, 0] - low_bary[:, 1], low_bary[:, 0], low_bary[:, 1]])[:, :, None]
    low_n = _unit((low["normals"][corners] * weights).sum(1))
    tangent = (low["tangents"][corners][:, :, :3] * weights).sum(1)
    low_t = _unit(tangent - (tangent * low_n).sum(1, keepdims=True) * low_n)
    w = np.where(low["tangents"][corners][:, :, 3].mean(axis=1) < 0, -1.0, 1.0)[:, None]
    return t, bitangent, n, low_t, w * np.cross(low_n, low_t), low_n


def _area(triangles):
    """(F,) areas of triangles (F, 3, 2 or 3)."""
    e1, e2 = triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0]
    if triangles.shape[2] == 2:
        return 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    return 0.5 * np.linalg.norm(np.cross(e1, e2), axis=1)


def _unit(v):
    return v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-300)


MAP_TYPE = MapType(name="transfer", options=TransferMap, budgets=TransferBudgets, projection=projection, bake=bake,
                   verify=verify)
