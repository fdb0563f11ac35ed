"""The normal map (``maps.normal``): the high-poly's shading normal at each texel's projection hit, in
the low-poly's exported tangent frames (or object space), from the job's shared projection
(baker.projection); normal.png / normal.exr, the GLB material's normalTexture.

Verified three ways (``verify.normal``), from the files on disk:
- re-render: orthographic cameras on the six axis directions ray-cast the high-poly and the baked
  low-poly; the low-poly is shaded with the normal map decoded through the GLB's own tangents
  (n = normalize(N), t = normalize(T - (T.n) n), b = w n x t, as an engine's pixel shader does), and
  each pixel where both surfaces are hit within ``verify.rerender_gap`` compares that normal with
  the high-poly's interpolated normal: mean, p95, max angle (degrees).
- texels: NaN, non-unit after decoding (beyond the format's quantisation), negative z in tangent space.
- seams: points along every UV seam edge (an edge whose two faces give it different UVs) are decoded
  from both sides; the object-space angle between the two is the seam discontinuity.
"""

from typing import Literal

import numpy as np
from pydantic import Field, model_validator

from baker.conventions import decode_normals
from baker.errors import BakerError
from baker.mesh import SHARP_ANGLE, corner_normals, face_normals, weld_index
from baker.options import Strict
from baker.raycast import EmbreeCaster
from baker.registry import MapImage, MapResult, MapType
from baker.shading import lerp, shading_normals, unit

VIEW_DIRECTIONS = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
VIEW_NAMES = ("px", "nx", "py", "ny", "pz", "nz")  # the camera looks along -direction, from the +direction side
# largest |length - 1| of a decoded normal that quantisation explains, per stored format
UNIT_TOLERANCE = {"png8": 0.02, "png16": 1e-3, "exr": 4e-3}
# pixels seen at a grazing angle (|n.view| below this) compare different surface points: skipped
GRAZING_COS = 0.25


class NormalMap(Strict):
    """Normal map of the high-poly in the low-poly's tangent frames (or object space): normal.png/.exr."""

    space: Literal["tangent", "object"] = Field("tangent", description="tangent: in the exported TANGENT frames; object: mesh axes.")
    convention: Literal["opengl", "directx"] = Field("opengl", description="Green = +v (opengl, glTF, Blender) or -v (directx).")
    format: Literal["png8", "png16", "exr"] = Field("png16", description="Stored linear; exr is half float.")
    high_normals: Literal["smooth", "face"] = Field("smooth", description="High-poly shading normal: interpolated vertex normals, or face normals for faceted high-polys.")
    sharp_angle: float = Field(SHARP_ANGLE, gt=0, le=180, description=(
        "With smooth high_normals: high-poly edges whose faces' normals differ by more than this many degrees "
        "split the vertex normals (hard edges stay hard); 180 = never split."))

    @model_validator(mode="after")
    def _convention_needs_tangent_space(self):
        if self.space == "object" and self.convention == "directx":
            raise ValueError("convention: 'directx' flips the tangent-space green axis; with space: object leave it out")
        if self.high_normals == "face" and "sharp_angle" in self.model_fields_set:
            raise ValueError("sharp_angle: splits smooth high-poly normals; with high_normals: face leave it out")
        return self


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


def projection(options):
    """The shared projection's normal channel, and the high-poly shading the map is baked with."""
    return {"normal": {"space": options.space, "convention": options.convention},
            "high_normals": options.high_normals, "sharp_angle": options.sharp_angle}


def bake(options, state):
    """The projection's encoded normals as normal.<ext>; the GLB references a PNG as normalTexture."""
    metadata = {"baker:map": "normal", "baker:space": options.space, "baker:convention": options.convention,
                "baker:encoding": "rgb = (n + 1) / 2, linear", "baker:tangents": "mesh.glb TANGENT (MikkTSpace-compatible)"}
    return MapResult(MapImage("normal", state.projection.normal, options.format, metadata), slot="normalTexture")


def verify(options, budgets, ctx):
    """Re-render, texel and seam checks of the stored map; views for the report."""
    normal_map, stored = ctx.read_map("normal")
    space = stored.get("baker:space", options.space)
    convention = stored.get("baker:convention", options.convention)
    low, high_mesh = ctx.low, ctx.high_mesh
    high = {"positions": high_mesh.positions, "faces": high_mesh.faces}
    if options.high_normals == "face":
        high = _split_corners(high, None)
    else:  # the bake's shading normals: smooth, split at its sharp edges
        high = _split_corners(high, corner_normals(high_mesh.positions, high_mesh.faces, options.sharp_angle))

    metrics = dict(ctx.report["metrics"]["projection"])  # bake-time: miss and overlap fractions
    rerender, views = rerender_normal_check(low, high, normal_map, space=space, convention=convention,
                                            max_gap=ctx.job.verify.rerender_gap.resolve(high_mesh.diagonal),
                                            resolution=ctx.job.verify.rerender_resolution)
    metrics.update(rerender)
    metrics.update(normal_texel_check(normal_map, ctx.covered(normal_map.shape[:2]), space=space,
                                      convention=convention, fmt=options.format))
    metrics.update(seam_check(low, normal_map, space=space, convention=convention))

    # the views, for the HTML report: high-poly normals | baked low-poly normals | error heat map
    for view, images in views.items():
        for kind in ("high", "low", "error"):
            pixels = heat_map(images["error"], budgets.rerender_p95_deg) if kind == "error" else images[kind]
            ctx.add_view("normal", view, kind, pixels)
    return metrics


def angle_error(image, reference, covered):
    """Mean angle (degrees) between two stored normal maps' decoded normals over ``covered`` texels."""
    a, b = decode_normals(image[..., :3]), decode_normals(reference[..., :3])
    return float(np.degrees(np.arccos(np.clip((a * b).sum(-1), -1, 1)))[covered].mean())


def rerender_normal_check(low, high, normal_map, *, space, convention, max_gap, resolution=192):
    """Ray-cast both meshes from six cameras and compare the baked shading with the high-poly.

    low : dict from baker.io.gltf.read_glb; high : dict positions, faces, normals (V, 3).
    max_gap : largest |depth(low) - depth(high)| (mesh units) at which a pixel shows the same surface.
    Returns (metrics dict, views {name: dict(high=(R,R,3), low=(R,R,3), error=(R,R) degrees, NaN off-mesh)}).
    """
    everything = np.concatenate([low["positions"], high["positions"]])
    center = 0.5 * (everything.min(axis=0) + everything.max(axis=0))
    radius = 0.5 * float(np.linalg.norm(np.ptp(everything, axis=0)))
    low_caster = EmbreeCaster(low["positions"], low["faces"])
    high_caster = EmbreeCaster(high["positions"], high["faces"])
    ticks = ((np.arange(resolution) + 0.5) / resolution * 2.0 - 1.0) * radius
    errors, views, compared, pixels_on_mesh = [], {}, 0, 0
    for name, direction in zip(VIEW_NAMES, VIEW_DIRECTIONS):
        # an orthographic camera on the +direction side looking along -direction; image row 0 at the top
        look = -direction
        up = np.array([0.0, 0.0, -1.0]) if abs(direction[1]) == 1 else np.array([0.0, 1.0, 0.0])
        right = np.cross(look, up)
        x, y = np.meshgrid(ticks, ticks[::-1])
        origins = center - 2.0 * radius * look + x.reshape(-1, 1) * right + y.reshape(-1, 1) * up
        directions = np.broadcast_to(look, origins.shape)
        low_hit, low_t, low_face, low_bary = low_caster.intersect(origins, directions, 0.0, 4.0 * radius)
        high_hit, high_t, high_face, high_bary = high_caster.intersect(origins, directions, 0.0, 4.0 * radius)

        n_high = np.zeros(origins.shape)
        n_high[high_hit] = unit(lerp(high["normals"], high["faces"], high_face[high_hit], high_bary[high_hit]))
        n_low = np.zeros(origins.shape)
        n_low[low_hit] = shading_normals(low, low_face[low_hit], low_bary[low_hit], normal_map,
                                         space=space, convention=convention)
        # the same surface: both hit, at nearly the same depth, not at a grazing angle
        both = low_hit & high_hit
        gap = np.full(len(origins), np.inf)
        gap[both] = np.abs(low_t[both] - high_t[both])
        same_surface = (gap <= max_gap) & ((n_high @ look) < -GRAZING_COS)
        angle = np.full(len(origins), np.nan)
        angle[same_surface] = np.degrees(np.arccos(np.clip((n_low[same_surface] * n_high[same_surface]).sum(1), -1, 1)))
        errors.append(angle[same_surface])
        compared += int(same_surface.sum())
        pixels_on_mesh += int((low_hit | high_hit).sum())
        shape = (resolution, resolution)
        views[name] = {"high": (0.5 + 0.5 * n_high).reshape(shape + (3,)) * high_hit.reshape(shape + (1,)),
                       "low": (0.5 + 0.5 * n_low).reshape(shape + (3,)) * low_hit.reshape(shape + (1,)),
                       "error": angle.reshape(shape)}
    error = np.concatenate(errors)
    if not len(error):
        raise BakerError("re-render check: the low- and high-poly never show the same surface from any camera "
                         "(are they in the same place and scale?)")
    metrics = {"rerender_mean_deg": float(error.mean()), "rerender_p95_deg": float(np.percentile(error, 95)),
               "rerender_max_deg": float(error.max()), "rerender_pixels": compared,
               "rerender_compared_fraction": compared / max(pixels_on_mesh, 1)}
    return metrics, views


def normal_texel_check(normal_map, covered, *, space, convention, fmt):
    """Invalid texels among the covered ones: NaN, non-unit after decoding, negative tangent-space z."""
    colors = np.asarray(normal_map[..., :3], np.float64)[covered]
    nan = ~np.isfinite(colors).all(axis=1)
    vectors = np.where(nan[:, None], 0.5, colors) * 2.0 - 1.0
    if convention == "directx":
        vectors[:, 1] = -vectors[:, 1]
    non_unit = np.abs(np.linalg.norm(vectors, axis=1) - 1.0) > UNIT_TOLERANCE[fmt]
    negative_z = (vectors[:, 2] < 0) if space == "tangent" else np.zeros(len(vectors), bool)
    invalid = nan | non_unit | negative_z
    count = max(len(colors), 1)
    return {"nan_texels": int(nan.sum()), "non_unit_texels": int(non_unit.sum()),
            "negative_z_texels": int(negative_z.sum()), "invalid_fraction": float(invalid.sum() / count),
            "covered_texels": int(len(colors))}


def seam_check(low, normal_map, *, space, convention, points_per_edge=8):
    """Object-space angle between the two sides of every UV seam edge (degrees): mean, p95, max."""
    faces, uv = low["faces"], low["uv"]
    welded = weld_index(low["positions"])
    # every edge of every face, keyed by its welded endpoints (smaller first)
    local = np.array([[0, 1], [1, 2], [2, 0]])
    face_of = np.repeat(np.arange(len(faces)), 3)
    corners = local[np.tile(np.arange(3), len(faces))]  # (3F, 2) corner indices within the face
    ends = faces[face_of[:, None], corners]  # (3F, 2) vertex indices
    keys = welded[ends]
    swap = keys[:, 0] > keys[:, 1]
    ends = np.where(swap[:, None], ends[:, ::-1], ends)
    corners = np.where(swap[:, None], corners[:, ::-1], corners)
    keys = np.sort(keys, axis=1)
    order = np.lexsort((keys[:, 1], keys[:, 0]))
    keys, ends, corners, face_of = keys[order], ends[order], corners[order], face_of[order]
    # edges shared by exactly two faces, whose UVs differ across the edge: seams
    same_as_next = (keys[1:] == keys[:-1]).all(axis=1)
    first = np.flatnonzero(same_as_next)
    first = first[~np.isin(first, first + 1) & ~np.isin(first + 1, first)]  # drop edges of 3+ faces
    second = first + 1
    seam = ~np.isclose(uv[ends[first]], uv[ends[second]], atol=1e-7).all(axis=(1, 2))
    first, second = first[seam], second[seam]
    if not len(first):
        return {"seam_edges": 0, "seam_mean_deg": 0.0, "seam_p95_deg": 0.0, "seam_max_deg": 0.0}
    t = (np.arange(points_per_edge) + 0.5) / points_per_edge

    def side(rows):
        # barycentrics of the points along the edge within that face
        bary3 = np.zeros((len(rows), points_per_edge, 3))
        r = np.arange(len(rows))[:, None]
        bary3[r, :, corners[rows, 0][:, None]] = 1.0 - t
        bary3[r, :, corners[rows, 1][:, None]] = t
        face = np.repeat(face_of[rows], points_per_edge)
        bary3 = bary3.reshape(-1, 3)
        return shading_normals(low, face, bary3[:, 1:], normal_map, space=space, convention=convention)

    angle = np.degrees(np.arccos(np.clip((side(first) * side(second)).sum(1), -1.0, 1.0)))
    return {"seam_edges": int(len(first)), "seam_mean_deg": float(angle.mean()),
            "seam_p95_deg": float(np.percentile(angle, 95)), "seam_max_deg": float(angle.max())}


def heat_map(error_deg, scale_deg):
    """(R, R) angles (NaN = not compared) -> (R, R, 3) colours: black 0 -> red -> yellow at ``scale_deg``; grey NaN."""
    x = np.clip(np.nan_to_num(error_deg, nan=0.0) / max(scale_deg, 1e-9), 0.0, 1.0)
    rgb = np.stack([np.clip(2 * x, 0, 1), np.clip(2 * x - 1, 0, 1), np.zeros_like(x)], axis=-1)
    return np.where(np.isnan(error_deg)[..., None], 0.25, rgb)


def _split_corners(high, normals):
    """The mesh with every face corner its own vertex, carrying ``normals`` (F, 3, 3) corner
    normals, or the face normals (faceted) when None."""
    corners = high["positions"][high["faces"]]
    if normals is None:
        normals = np.repeat(face_normals(high["positions"], high["faces"])[:, None], 3, axis=1)
    return {"positions": corners.reshape(-1, 3), "faces": np.arange(corners.shape[0] * 3).reshape(-1, 3),
            "normals": np.asarray(normals).reshape(-1, 3)}


MAP_TYPE = MapType(name="normal", options=NormalMap, budgets=NormalBudgets, projection=projection, bake=bake,
                   verify=verify, error=angle_error, error_units="mean angle (deg)")
