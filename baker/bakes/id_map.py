"""The ID map (``maps.id``): at each texel's projection hit, the high-poly's material, object (scene
node, OBJ ``o``/``g``) or bake group as a flat colour, or its interpolated vertex colour; id.png.
Texturing tools mask by these colours.

A name's colour is fixed by the name alone (`id_color`: a hash of its UTF-8 bytes picks a hue,
saturation and value), so the same material is the same colour in every bake and every asset;
the names and colours are listed in the report (metrics.id.colors) and in the file's metadata
(``baker:id_colors``, JSON {name: "#rrggbb"}). The colours are stored as they are (8-bit values,
no transfer curve), one exact colour per name: no anti-aliasing between names (a texel takes the
hit of its sub-sample nearest its centre, baker.projection.project(hit_faces=True)). Vertex
colours are the file's values (glTF COLOR_0 is linear; OBJ ``v x y z r g b`` as written),
interpolated at the hit with its barycentrics; RGB, alpha dropped.

Missed texels are filled from neighbours inside the UV islands, then ``padding`` rings
(baker.bakes.position.fill_at_hits).

Verified (``verify.id``, flat-colour sources) on the stored map: the share of covered texels whose
colour is not one of the listed names' colours.
"""

import colorsys
import hashlib
import json
from typing import Literal

import numpy as np
from pydantic import Field

from baker.bakes.position import fill_at_hits
from baker.errors import BakerError
from baker.options import Strict
from baker.registry import MapImage, MapResult, MapType

SOURCES = ("material", "object", "group", "vertex_color")


class IDMap(Strict):
    """A colour per high-poly material, object or bake group at each texel's hit, or its vertex
    colour: id.png."""

    source: Literal["material", "object", "group", "vertex_color"] = Field("material", description=(
        "material: a colour per material (OBJ usemtl, glTF material); object: per part (glTF node, OBJ o/g); "
        "group: per bake group (needs groups.match: name); vertex_color: the high-poly's vertex colours, interpolated."))
    format: Literal["png8", "png16"] = Field("png8", description="8- or 16-bit RGB; the colours are exact in both.")


class IDBudgets(Strict):
    """Budgets for the ID map."""

    unknown_color_fraction: float = Field(0.0, ge=0, le=1, description=(
        "Share of covered texels whose colour is none of the listed names' (material, object, group sources)."))


def projection(options):
    return {"hit_faces": True, "high_parts": options.source == "object"}


MIN_COLOR_DISTANCE = 64.0  # 8-bit RGB units: two names' colours closer than this are hard to mask apart


def id_color(name, salt=0) -> str:
    """The colour of a name, "#rrggbb": hue, saturation (0.55-0.95) and value (0.7-1.0) from the
    SHA-256 of its UTF-8 bytes (and ``salt`` > 0 after a '#'): stable across runs, machines and
    Python versions."""
    digest = hashlib.sha256((name if not salt else f"{name}#{salt}").encode("utf-8")).digest()
    hue = int.from_bytes(digest[:4], "little") / 2**32
    saturation = 0.55 + 0.4 * digest[4] / 255
    value = 0.7 + 0.3 * digest[5] / 255
    return "#" + "".join(f"{round(255 * c):02x}" for c in colorsys.hsv_to_rgb(hue, saturation, value))


def palette(names):
    """(K, 3) float32 the names' colours as stored values (8-bit / 255) and the {name: "#rrggbb"}
    table. Each name takes id_color(name); in sorted name order, one that falls within
    MIN_COLOR_DISTANCE of an earlier name's colour takes the next salt instead, so the colours of
    one map are apart and a name's colour changes only when another name crowds it."""
    def rgb(code):
        return np.array([int(code[k:k + 2], 16) for k in (1, 3, 5)], np.float64)

    table = {}
    for name in sorted(names):  # a loop over names: a handful
        for salt in range(64):
            code = id_color(name, salt)
            if all(np.linalg.norm(rgb(code) - rgb(other)) >= MIN_COLOR_DISTANCE for other in table.values()):
                break
        table[name] = code
    table = {name: table[name] for name in names}
    colors = np.array([rgb(code) for code in table.values()], np.float32).reshape(-1, 3)
    return colors / np.float32(255), table


def face_labels(options, state):
    """(F,) int64 each target face's label (an index into names; -1: none) and the names, for a
    flat-colour source."""
    target = state.target
    if options.source == "group":
        if state.groups is None:
            raise BakerError("maps.id.source: group colours the bake groups; set groups: {match: name}")
        return state.groups.high.astype(np.int64), state.groups.names
    if options.source == "object":
        if state.high is None or target.part is None:
            raise BakerError("maps.id.source: object colours the high-poly's parts; the job has no high:")
        return target.part, target.part_names
    return target.material, target.material_names


def bake(options, state):
    """id.png; metrics source, colors {name: "#rrggbb"}, texels {name: covered texels}, missed_texels."""
    p = state.projection
    face, b1, b2 = p.hit_face, p.hit_bary[..., 0:1], p.hit_bary[..., 1:2]
    valid = face >= 0
    hit = np.maximum(face, 0)
    metrics = {"source": options.source}
    if options.source == "vertex_color":
        corners = state.target.corner_values("colors")
        if corners is None:
            raise BakerError(f"maps.id.source: vertex_color: {state.target.source} has no vertex colours "
                             "(OBJ v x y z r g b, glTF COLOR_0)")
        c = corners[hit][..., :3].astype(np.float32)  # (H, W, 3 corners, 3)
        values = (1 - b1 - b2) * c[:, :, 0] + b1 * c[:, :, 1] + b2 * c[:, :, 2]
        metadata_colors = None
    else:
        labels, names = face_labels(options, state)
        colors, table = palette(names)
        label = np.where(valid, labels[hit], -1)
        values = colors[np.maximum(label, 0)] if len(names) else np.zeros(face.shape + (3,), np.float32)
        counts = np.bincount(label[p.covered & valid], minlength=len(names)) if len(names) else []
        metrics.update(colors=table, texels={name: int(k) for name, k in zip(names, counts)})
        metadata_colors = json.dumps(table, sort_keys=True)
    pixels = fill_at_hits(values, valid, p.covered, padding=state.job.padding, background=0.0)
    missed = int((p.covered & ~valid).sum())
    metrics["missed_texels"] = missed
    metadata = {"baker:map": "id", "baker:id_source": options.source,
                "baker:encoding": "flat colour per name, stored as is" if metadata_colors else "vertex colour as stored in the file"}
    if metadata_colors:
        metadata["baker:id_colors"] = metadata_colors
    warnings = (f"id: {missed} texels found no high-poly (filled from neighbours)",) if missed else ()
    return MapResult(MapImage("id", pixels, options.format, metadata), metrics=metrics, warnings=warnings)


def verify(options, budgets, ctx):
    """The share of covered texels whose stored colour is none of the metadata's names' colours."""
    if options.source == "vertex_color":
        return {}
    pixels, stored = ctx.read_map("id")
    covered = ctx.covered(pixels.shape[:2])
    codes = np.round(pixels[..., :3][covered] * 255).astype(np.int64) @ np.array([65536, 256, 1])
    known = [int(code[1:], 16) for code in json.loads(stored.get("baker:id_colors", "{}")).values()]
    return {"unknown_color_fraction": float((~np.isin(codes, known)).mean()) if len(codes) else 0.0}


MAP_TYPE = MapType(name="id", options=IDMap, budgets=IDBudgets, projection=projection, bake=bake, verify=verify)
