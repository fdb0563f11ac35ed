"""The height map (``maps.height``): the projection's signed distances normalised to [0, 1], with
the range in the file's metadata and the report; height.png / height.exr. Also the distance checks
that the height and the displacement map (baker.bakes.displacement) share.

The distances come from the job's shared projection (baker.projection.project(..., distance=True)),
from the same rays as the normal map: per texel, the signed distance d from the low-poly surface to
the chosen high-poly hit along the low-poly's interpolated normal, in mesh units, positive outward
(see the RAY RULES there for 'nearest', 'first' and cages), averaged over the texel's hitting
sub-samples, missed texels filled from neighbours and ``padding`` rings of dilation.

Height: pixel = (d - lo) / (hi - lo), with (lo, hi) in mesh units recorded next to the image so a
shader recovers d = lo + pixel (hi - lo). By default the range is the covered texels' own min and
max; a user-given range (shared by a set of assets so they use one scale) clips what falls outside
it, and the clipped texels are counted.
"""

from typing import Literal

import numpy as np
from pydantic import Field, field_validator

from baker.options import Strict
from baker.registry import MapImage, MapResult, MapType
from baker.shading import lerp, shading_normals, unit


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


class HeightBudgets(Strict):
    """Budgets for a height or a displacement map (``verify.height``, ``verify.displacement``)."""

    nan_fraction: float = Field(0.0, ge=0, le=1, description="Share of covered texels that are NaN/inf.")
    range_fraction_of_diagonal: float = Field(0.2, ge=0, description="(max - min) distance over the low-poly's diagonal: larger means rays found far-away surfaces.")
    height_normal_median_deg: float = Field(4.0, ge=0, description="Median angle between the normal the height map implies and the baked normal map (when both are baked), degrees.")


def projection(options):
    return {"distance": True}


def bake(options, state):
    """height.<ext>: the normalised distances; metrics min, max (mesh units), clipped_texels."""
    projection = state.projection
    pixels, (lo, hi), clipped = encode_height(projection.distance, projection.covered, range=options.range)
    metadata = {"baker:map": "height", "baker:height_min": lo, "baker:height_max": hi,
                "baker:encoding": "d = min + pixel * (max - min), mesh units, positive outward along the low-poly normal"}
    warnings = (f"height: {clipped} covered texels fall outside maps.height.range {[lo, hi]} and were clipped",) if clipped else ()
    return MapResult(MapImage("height", pixels, options.format, metadata),
                     metrics={"min": lo, "max": hi, "clipped_texels": clipped}, warnings=warnings)


def verify(options, budgets, ctx):
    pixels, stored = ctx.read_map("height")
    lo, hi = float(stored["baker:height_min"]), float(stored["baker:height_max"])
    return distance_checks(lo + pixels[..., 0].astype(np.float64) * (hi - lo), ctx)


def distance_checks(distance, ctx):
    """NaN share, range against the low-poly's diagonal, and (with a tangent-space normal map in the
    same job) the median angle between the normal the distances imply and the baked one.

    distance : (H, W) float64 signed distances in mesh units, as stored.
    """
    low = ctx.low
    values = distance[ctx.covered(distance.shape)]
    metrics = {"nan_texels": int((~np.isfinite(values)).sum())}
    finite = values[np.isfinite(values)]
    metrics["range_min"] = float(finite.min()) if len(finite) else float("nan")
    metrics["range_max"] = float(finite.max()) if len(finite) else float("nan")
    diagonal = float(np.linalg.norm(np.ptp(low["positions"], axis=0)))
    metrics["range_fraction_of_diagonal"] = (metrics["range_max"] - metrics["range_min"]) / diagonal
    metrics["nan_fraction"] = metrics["nan_texels"] / max(len(values), 1)
    normal = ctx.job.maps.normal
    if normal is not None and normal.space == "tangent":
        normal_map, _ = ctx.read_map("normal")
        metrics["height_normal_median_deg"], metrics["height_normal_texels"] = height_normal_angle(
            low, np.nan_to_num(distance), normal_map, convention=normal.convention)
    return metrics


def encode_height(distance, covered, *, range=None):
    """Normalise signed distances to [0, 1] for a height map.

    distance : (H, W) float, signed distances in mesh units (project's ``distance``).
    covered  : (H, W) bool, the texels whose distances define the range (the UV layout's texels;
               padding and background texels are clipped into it).
    range    : None (the covered texels' min and max) or (lo, hi) in mesh units, lo < hi.
    Returns pixels (H, W) float32 in [0, 1], (lo, hi) float mesh units with d = lo + pixel (hi - lo),
    and clipped_texels (int): covered texels whose distance lies outside (lo, hi) (0 for the
    default range). A flat map (lo == hi) encodes as 0.
    """
    distance = np.asarray(distance, dtype=np.float64)
    covered = np.asarray(covered, dtype=bool)
    if distance.shape != covered.shape or distance.ndim != 2:
        raise ValueError(f"encode_height: distance {distance.shape} and covered {covered.shape} "
                         f"must be the same (H, W)")
    values = distance[covered]
    if not np.all(np.isfinite(values)):
        raise ValueError("encode_height: covered distances must be finite")
    if range is None:
        lo, hi = (float(values.min()), float(values.max())) if len(values) else (0.0, 0.0)
        clipped = 0
    else:
        lo, hi = (float(x) for x in range)
        if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
            raise ValueError(f"encode_height: range must be finite (lo, hi) with lo < hi "
                             f"(got {range!r})")
        clipped = int(np.count_nonzero((values < lo) | (values > hi)))
    if hi > lo:
        pixels = np.clip((distance - lo) / (hi - lo), 0.0, 1.0)
    else:
        pixels = np.zeros_like(distance)
    return pixels.astype(np.float32), (lo, hi), clipped


def height_normal_angle(low, distance, normal_map, *, convention):
    """Median angle (degrees) between the normal implied by the height map and the baked normal map.

    The projection puts the high-poly at H(u, v) = P + d N, with N the low-poly's interpolated unit
    normal and d the signed distance; so H_u = P_u + d_u N + d N_u (likewise for v), and the high-poly
    normal is ~ normalize(H_u x H_v), oriented like N. P_u, P_v and the unnormalised normal's
    derivatives are constant per face (affine in UV); d_u, d_v are central differences over interior
    texels (all four neighbours covered). The baked normal map is decoded through the GLB's tangents
    (``shading_normals``). A height map with the wrong sign or scale disagrees by tens of degrees.
    distance : (H, W) signed distances in mesh units; normal_map : (H, W, 3) stored tangent-space colours.
    Returns (median angle in degrees: robust to the few texels where the rays jump between surfaces,
    texels compared). Measured: correct bakes 1.4 deg (bunny, spot), a zero height 6.6-7.3, inverted 12-14.
    """
    from baker.texels import texel_faces  # numba: off the `baker schema` / `baker --help` path

    height, width = distance.shape
    face, bary = texel_faces(low["uv"], low["faces"], height, width)
    interior = face >= 0
    inner = interior[1:-1, 1:-1] & interior[:-2, 1:-1] & interior[2:, 1:-1] & interior[1:-1, :-2] & interior[1:-1, 2:]
    interior[:] = False
    interior[1:-1, 1:-1] = inner
    d_u = np.zeros_like(distance)
    d_v = np.zeros_like(distance)
    d_u[:, 1:-1] = (distance[:, 2:] - distance[:, :-2]) * (width / 2.0)  # one texel = 1/W in u
    d_v[1:-1, :] = (distance[:-2, :] - distance[2:, :]) * (height / 2.0)  # rows go down in v
    rows, cols = np.nonzero(interior)
    f, b = face[rows, cols], bary[rows, cols]

    # per face: d(position)/d(uv) and d(unnormalised normal)/d(uv), from the 2x2 UV system
    corners = low["faces"]
    duv = np.stack([low["uv"][corners[:, 1]] - low["uv"][corners[:, 0]], low["uv"][corners[:, 2]] - low["uv"][corners[:, 0]]], axis=2)
    usable = np.abs(np.linalg.det(duv)) > 1e-14
    inverse = np.zeros_like(duv)
    inverse[usable] = np.linalg.inv(duv[usable])

    def derivative(values):
        edges = np.stack([values[corners[:, 1]] - values[corners[:, 0]], values[corners[:, 2]] - values[corners[:, 0]]], axis=2)
        return edges @ inverse  # (F, 3, 2): columns d/du, d/dv

    p_uv, m_uv = derivative(low["positions"]), derivative(low["normals"])
    keep = usable[f]
    f, b, rows, cols = f[keep], b[keep], rows[keep], cols[keep]
    m = lerp(low["normals"], corners, f, b)
    length = np.linalg.norm(m, axis=1, keepdims=True)
    n = m / length
    d = distance[rows, cols][:, None]
    tangents = []
    for k, d_k in ((0, d_u), (1, d_v)):
        m_k = m_uv[f, :, k]
        n_k = (m_k - (m_k * n).sum(1, keepdims=True) * n) / length  # derivative of the unit normal
        tangents.append(p_uv[f, :, k] + d_k[rows, cols][:, None] * n + d * n_k)
    expected = np.cross(tangents[0], tangents[1])
    expected *= np.sign((np.cross(p_uv[f, :, 0], p_uv[f, :, 1]) * n).sum(1, keepdims=True))
    expected = unit(expected)
    baked = shading_normals(low, f, b, normal_map, space="tangent", convention=convention)
    angle = np.degrees(np.arccos(np.clip((expected * baked).sum(1), -1.0, 1.0)))
    return (float(np.median(angle)) if len(angle) else 0.0), int(len(angle))


MAP_TYPE = MapType(name="height", options=HeightMap, budgets=HeightBudgets, projection=projection, bake=bake,
                   verify=verify, relief="height", painter="height_base")
