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
  from both sides; the jump between the two, less the high-poly's own jump there (found by the
  bake's ray rule), is the seam error, so hard edges of the low-poly (UV seams by rule) pass
  when the bake is right.
"""

from typing import Literal

import numpy as np
from pydantic import Field, model_validator

from baker.conventions import decode_normals
from baker.errors import BakerError
from baker.mesh import face_normals
from baker.options import Strict
from baker.registry import MapImage, MapResult, MapType
from baker.shading import lerp, shading_normals, unit

VIEW_DIRECTIONS = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
VIEW_NAMES = ("px", "nx", "py", "ny", "pz", "nz")  # the camera looks along -direction, from the +direction side
# largest |length - 1| of a decoded normal that quantisation explains, per stored format
UNIT_TOLERANCE = {"png8": 0.02, "png16": 1e-3, "exr": 4e-3}
# texel offsets of seam_check's reference samples: a 3 x 3 grid over the texel around each point
FOOTPRINT = [(x, y) for y in (-1 / 3, 0.0, 1 / 3) for x in (-1 / 3, 0.0, 1 / 3)]
# pixels seen at a grazing angle (|n.view| below this) compare different surface points: skipped
GRAZING_COS = 0.25


class NormalMap(Strict):
    """Normal map of the high-poly in the low-poly's tangent frames (or object space): normal.png/.exr."""

    space: Literal["tangent", "object"] = Field("tangent", description="tangent: in the exported TANGENT frames; object: mesh axes.")
    convention: Literal["opengl", "directx"] = Field("opengl", description="Green = +v (opengl, glTF, Blender) or -v (directx).")
    format: Literal["png8", "png16", "exr"] = Field("png16", description="Stored linear; exr is half float.")
    high_normals: Literal["file", "smooth", "face"] | None = Field(None, description=(
        "High-poly shading normal: file = the file's own (OBJ vn or smoothing groups, glTF NORMAL), as Blender, "
        "xNormal and Substance shade it; smooth = angle-weighted vertex normals (split only at sharp_angle); "
        "face = faceted. Default: file when the high-poly has normals, else smooth. The report says which was used."))
    sharp_angle: float | None = Field(None, gt=0, le=180, description=(
        "With smooth high_normals: high-poly edges whose faces' normals differ by more than this many degrees "
        "split the vertex normals; default: no split. Given alone, it implies high_normals: smooth."))

    @model_validator(mode="after")
    def _convention_needs_tangent_space(self):
        if self.space == "object" and self.convention == "directx":
            raise ValueError("convention: 'directx' flips the tangent-space green axis; with space: object leave it out")
        if self.high_normals in ("face", "file") and self.sharp_angle is not None:
            raise ValueError(f"sharp_angle: splits smooth high-poly normals; with high_normals: {self.high_normals} leave it out")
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
    high = _split_corners({"positions": high_mesh.positions, "faces": high_mesh.faces}, ctx.shading.corners)

    metrics = dict(ctx.report["metrics"]["projection"])  # bake-time: miss and overlap fractions
    rerender, views = rerender_normal_check(low, high, normal_map, space=space, convention=convention,
                                            max_gap=ctx.job.verify.rerender_gap.resolve(high_mesh.diagonal),
                                            resolution=ctx.job.verify.rerender_resolution)
    metrics.update(rerender)
    metrics.update(normal_texel_check(normal_map, ctx.covered(normal_map.shape[:2]), space=space,
                                      convention=convention, fmt=options.format))
    if ctx.job.casts_from_cage:
        ctx.note("normal seams: the high-poly's jump is found by ray.rule, not the cage")
    front, back = ctx.ray_distances
    reference = seam_reference(high_mesh, ctx.shading, front=front, back=back,
                               rule=ctx.job.ray.rule, groups=ctx.groups, caster=ctx.group_caster)
    metrics.update(seam_check(low, normal_map, space=space, convention=convention, reference=reference))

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
    from baker.raycast import EmbreeCaster  # numba kernels: off the config-loading path

    center, radius = rerender_frame(low["positions"], high["positions"])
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


def rerender_frame(low_positions, high_positions):
    """(centre (3,), radius): the re-render cameras' frame, the bounding box of both meshes; each
    camera is orthographic over [-radius, radius]^2 around the centre (the report's 3D viewer takes
    the same frame to look from the same cameras)."""
    everything = np.concatenate([low_positions, high_positions])
    return 0.5 * (everything.min(axis=0) + everything.max(axis=0)), 0.5 * float(np.linalg.norm(np.ptp(everything, axis=0)))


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


def seam_check(low, normal_map, *, space, convention, reference=None, points_per_edge=8):
    """How far the normal map's jump across every UV seam edge is from the high-poly's own jump
    there (degrees): mean, p95, max over points along the seams.

    A seam edge: two faces share it (welded positions) and give it different UVs. At each of
    ``points_per_edge`` points along it, on each side s, the point q_s half a texel inside that
    face's UV triangle is decoded through the mesh's tangents (d_s, what an engine shades there).
    With ``reference`` (points, normals, low faces -> (hit (N,), high-poly normal (N, 3)): the
    bake's own ray rule, see ``seam_reference``) the expected h_s at the same q_s (the mean over a 3 x 3 grid
    across the texel around it, as the bake averages its samples); the error is the angle
    whose chord is |(d_a - d_b) - (h_a - h_b)|. Across a smooth seam h_a ~ h_b and this is the
    angle between the two sides; across a hard edge of the low-poly (a normal jump, which must be
    a UV seam) the high-poly's jump is the right one, so a correct bake of a hard-edged asset
    passes and a chart whose tangents disagree with the bake's (rotated, flipped) still fails.
    Without ``reference``, h_a = h_b (the jump itself). Points where a side's ray missed are left
    out (``seam_points_missed``).
    """
    from baker.texels import seam_edges, seam_points  # numba: off the `baker schema` / `baker --help` path

    height, width = normal_map.shape[:2]
    faces, uv = low["faces"], low["uv"]
    sides = seam_edges(low["positions"], faces, uv)
    seams = len(sides[0])
    if not seams:
        return {"seam_edges": 0, "seam_mean_deg": 0.0, "seam_p95_deg": 0.0, "seam_max_deg": 0.0}

    decoded, expected, valid = [], [], np.ones(seams * points_per_edge, bool)
    for corners in sides:
        face, bary = seam_points(faces, uv, corners, height, width, points_per_edge=points_per_edge)
        decoded.append(shading_normals(low, face, bary[:, 1:], normal_map, space=space, convention=convention))
        if reference is not None:  # the high-poly averaged over the texel around q_s, as the bake's samples are
            total = np.zeros((len(face), 3))
            for offset in FOOTPRINT:
                face, bary = seam_points(faces, uv, corners, height, width, points_per_edge=points_per_edge,
                                         offset=offset)
                points = lerp(low["positions"], faces, face, bary[:, 1:])
                hit, normals = reference(points, unit(lerp(low["normals"], faces, face, bary[:, 1:])), face)
                valid &= hit
                total += normals
            expected.append(unit(total))
    jump = decoded[0] - decoded[1]
    if reference is not None:
        jump = jump - (expected[0] - expected[1])
    angle = np.degrees(2.0 * np.arcsin(np.clip(0.5 * np.linalg.norm(jump, axis=1), 0.0, 1.0)))[valid]
    if not len(angle):
        angle = np.zeros(1)
    return {"seam_edges": int(seams), "seam_mean_deg": float(angle.mean()),
            "seam_p95_deg": float(np.percentile(angle, 95)), "seam_max_deg": float(angle.max()),
            "seam_points_missed": int((~valid).sum())}


def seam_reference(high_mesh, shading, *, front, back, rule, groups=None, caster=None):
    """``seam_check``'s reference: the high-poly's shading normal (baker.mesh.Shading of
    ``high_mesh``, welded) at the hit the bake's ray rule finds from each point along its normal;
    with bake groups (baker.groups.GroupMatch, and ``caster`` its GroupedCaster) in the group of
    the point's low-poly face, as the bake's rays; front, back : numbers, or (F,) per low face."""
    from baker.projection import project_points  # numba kernels: off the `baker schema` / `baker --help` path
    from baker.raycast import EmbreeCaster

    if groups is None:
        caster = EmbreeCaster(high_mesh.positions, high_mesh.faces)
    corners = shading.corners
    if corners is None:
        corners = np.repeat(face_normals(high_mesh.positions, high_mesh.faces)[:, None], 3, axis=1)

    def reference(points, normals, low_face):
        at = (lambda d: d[low_face] if np.ndim(d) else d)  # noqa: E731
        hit, face, b1, b2, _ = project_points(caster, points, normals, front=at(front), back=at(back), rule=rule,
                                              groups=None if groups is None else groups.low[low_face])
        normals = np.zeros(points.shape)
        normals[hit] = unit(lerp(corners.reshape(-1, 3), np.arange(3 * len(corners)).reshape(-1, 3), face[hit],
                                 np.column_stack([b1[hit], b2[hit]]).astype(np.float64)))
        return hit, normals

    return reference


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
                   verify=verify, error=angle_error, error_units="mean angle (deg)", channels=3,
                   painter="normal_base")
