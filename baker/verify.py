"""Metrics on baked outputs and their budgets: shared by ``baker verify``, ``baker run --verify`` and tests.

Everything here works from the files on disk (mesh.glb, the maps, report.json) plus the job's input
meshes, so a bake can be checked without re-baking it.

Normal maps are checked three ways:
- re-render: orthographic cameras on the six axis directions ray-cast the high-poly and the baked
  low-poly; the low-poly is shaded with the normal map decoded through the GLB's own tangents
  (n = normalize(N), t = normalize(T - (T.n) n), b = w n x t, as an engine's pixel shader does), and
  each pixel where both surfaces are hit within the projection distance compares that normal with
  the high-poly's interpolated normal: mean, p95, max angle (degrees).
- texels: NaN, non-unit after decoding (beyond the format's quantisation), negative z in tangent space.
- seams: points along every UV seam edge (an edge whose two faces give it different UVs) are decoded
  from both sides; the object-space angle between the two is the seam discontinuity.
"""

import json
from pathlib import Path

import numpy as np

from baker.conventions import decode_normals
from baker.envmap.irradiance import LUMINANCE
from baker.errors import BakerError
from baker.mesh import corner_normals, face_normals, weld_index

VIEW_DIRECTIONS = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
VIEW_NAMES = ("px", "nx", "py", "ny", "pz", "nz")  # the camera looks along -direction, from the +direction side
# largest |length - 1| of a decoded normal that quantisation explains, per stored format
UNIT_TOLERANCE = {"png8": 0.02, "png16": 1e-3, "exr": 4e-3}
# pixels seen at a grazing angle (|n.view| below this) compare different surface points: skipped
GRAZING_COS = 0.25


# ---------------------------------------------------------------------------------------- sampling
def sample_bilinear(image, uv):
    """Bilinear texture lookup with clamp-to-edge; texel centres at +0.5 (baker.conventions).

    image : (H, W, C) float; uv : (N, 2) bottom-left origin. Returns (N, C) float64.
    """
    height, width = image.shape[:2]
    x = np.asarray(uv[:, 0], np.float64) * width - 0.5
    y = (1.0 - np.asarray(uv[:, 1], np.float64)) * height - 0.5
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    x0 = x0.astype(np.int64)
    y0 = y0.astype(np.int64)
    xs = np.clip([x0, x0 + 1], 0, width - 1)
    ys = np.clip([y0, y0 + 1], 0, height - 1)
    image = np.asarray(image, np.float64)
    return ((1 - fx) * (1 - fy) * image[ys[0], xs[0]] + fx * (1 - fy) * image[ys[0], xs[1]]
            + (1 - fx) * fy * image[ys[1], xs[0]] + fx * fy * image[ys[1], xs[1]])


def shading_normals(low, face, bary, normal_map, *, space, convention):
    """Object-space normals of the low-poly shaded with its normal map, at (face, barycentrics).

    low : dict positions, faces, normals, uv, tangents (V, 4); face (N,), bary (N, 2) = (b1, b2).
    normal_map : (H, W, 3) stored colours in [0, 1]. Returns (N, 3) unit normals.
    """
    weights = np.column_stack([1.0 - bary[:, 0] - bary[:, 1], bary[:, 0], bary[:, 1]])[:, :, None]
    corners = low["faces"][face]
    lerp = lambda values: (values[corners] * weights).sum(axis=1)  # noqa: E731
    decoded = decode_normals(sample_bilinear(normal_map, lerp(low["uv"]))[:, :3], convention=convention)
    if space == "object":
        return decoded
    n = _unit(lerp(low["normals"]))
    t = lerp(low["tangents"][:, :3])
    t = _unit(t - (t * n).sum(1, keepdims=True) * n)
    b = low["tangents"][corners[:, 0], 3:4] * np.cross(n, t)
    return _unit(decoded[:, :1] * t + decoded[:, 1:2] * b + decoded[:, 2:3] * n)


# ---------------------------------------------------------------------------------------- re-render
def rerender_normal_check(low, high, normal_map, *, space, convention, max_gap, resolution=192):
    """Ray-cast both meshes from six cameras and compare the baked shading with the high-poly.

    low : dict from baker.io.gltf.read_glb; high : dict positions, faces, normals (V, 3).
    max_gap : largest |depth(low) - depth(high)| (mesh units) at which a pixel shows the same surface.
    Returns (metrics dict, views {name: dict(high=(R,R,3), low=(R,R,3), error=(R,R) degrees, NaN off-mesh)}).
    """
    from baker.raycast import EmbreeCaster

    everything = np.concatenate([low["positions"], high["positions"]])
    center = 0.5 * (everything.min(axis=0) + everything.max(axis=0))
    radius = 0.5 * float(np.linalg.norm(np.ptp(everything, axis=0)))
    low_caster = EmbreeCaster(low["positions"], low["faces"])
    high_caster = EmbreeCaster(high["positions"], high["faces"])
    ticks = ((np.arange(resolution) + 0.5) / resolution * 2.0 - 1.0) * radius
    errors, views, compared, pixels_on_mesh = [], {}, 0, 0
    try:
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
            n_high[high_hit] = _unit(_lerp(high["normals"], high["faces"], high_face[high_hit], high_bary[high_hit]))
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
    finally:
        low_caster.close()
        high_caster.close()
    error = np.concatenate(errors)
    if not len(error):
        raise BakerError("re-render check: the low- and high-poly never show the same surface from any camera "
                         "(are they in the same place and scale?)")
    metrics = {"rerender_mean_deg": float(error.mean()), "rerender_p95_deg": float(np.percentile(error, 95)),
               "rerender_max_deg": float(error.max()), "rerender_pixels": compared,
               "rerender_compared_fraction": compared / max(pixels_on_mesh, 1)}
    return metrics, views


# ---------------------------------------------------------------------------------------- texels
def coverage_mask(uv, faces, height, width):
    """(H, W) bool: texels whose centre some face covers."""
    from baker.texels import rasterize_uv

    covered = np.zeros((height, width), bool)
    for tile in rasterize_uv(uv, faces, height, width, supersample=1):
        h, w = tile.shape
        covered[tile.row0:tile.row0 + h, tile.col0:tile.col0 + w] = tile.covered
    return covered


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


# ---------------------------------------------------------------------------------------- budgets
def compare(metrics, budgets, *, map_name):
    """[{map, metric, value, budget, passed}] for every budget whose metric was measured."""
    checks = []
    for metric, budget in budgets.items():
        if metric in metrics:
            value = metrics[metric]
            checks.append({"map": map_name, "metric": metric, "value": value, "budget": budget,
                           "passed": bool(np.isfinite(value) and value <= budget)})
    return checks


def _lerp(values, faces, face, bary):
    corners = values[faces[face]]
    return corners[:, 0] + bary[:, :1] * (corners[:, 1] - corners[:, 0]) + bary[:, 1:2] * (corners[:, 2] - corners[:, 0])


def _unit(v):
    return v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-300)


# ---------------------------------------------------------------------------------------- a job
def verify_job(job, *, base_dir: Path, out_dir: Path) -> dict:
    """Check a job's outputs on disk against its ``verify:`` budgets.

    Returns {"passed": bool, "checks": [...], "metrics": {...}, "images": {...}, "errors": [...]} and
    writes it into ``out_dir/report.json`` under "verify"; re-render views go to ``out_dir/verify/``.
    A missing or unreadable output is an error (a failed check), never an exception.
    """
    from baker.pipeline import write_report

    result = {"passed": False, "checks": [], "metrics": {}, "images": {}, "errors": []}
    report_path = out_dir / "report.json"
    try:
        report = json.loads(report_path.read_text())
    except (OSError, ValueError) as exc:
        result["errors"].append(f"{report_path}: no readable bake report ({type(exc).__name__}); run the job first")
        return result
    if report.get("status") != "ok":
        result["errors"].append(f"{job.name}: the bake failed: {report.get('error')}")
        return _store(report_path, report, result, write_report)
    try:
        if job.type == "bake":
            result["checks"] += compare(report["metrics"], job.verify.uv.model_dump(), map_name="uv")
        if job.type == "bake" and job.maps.normal is not None:
            _verify_normal(job, base_dir, out_dir, report, result)
        if job.type == "bake" and (job.maps.height is not None or job.maps.displacement is not None):
            _verify_height(job, out_dir, report, result)
        if job.type == "bake" and job.maps.ao is not None:
            _verify_ao(job, base_dir, out_dir, report, result)
        if job.type == "envmap":
            _verify_envmap(job, base_dir, out_dir, report, result)
    except BakerError as exc:
        result["errors"].append(str(exc))
    result["passed"] = not result["errors"] and all(check["passed"] for check in result["checks"])
    return _store(report_path, report, result, write_report)


def _store(report_path, report, result, write_report):
    report["verify"] = result
    write_report(report_path, report)
    return result


def _verify_normal(job, base_dir, out_dir, report, result):
    from baker.config import resolve_distance
    from baker.io.gltf import read_glb
    from baker.io.images import read_image, read_metadata, write_image
    from baker.io.mesh import load_mesh
    from baker.mesh import weld

    options, budgets = job.maps.normal, job.verify.normal
    name = report["outputs"].get("normal")
    if name is None:
        raise BakerError(f"{job.name}: report.json lists no normal map output")
    normal_map = read_image(out_dir / name)
    stored = read_metadata(out_dir / name)
    space = stored.get("baker:space", options.space)
    convention = stored.get("baker:convention", options.convention)
    low = read_glb(out_dir / "mesh.glb")
    high_mesh = weld(load_mesh(base_dir / (job.high or job.low)))
    high = {"positions": high_mesh.positions, "faces": high_mesh.faces}
    if options.high_normals == "face":
        high = _split_corners(high, None)
    else:  # the bake's shading normals: smooth, split at its sharp edges
        high = _split_corners(high, corner_normals(high_mesh.positions, high_mesh.faces, options.sharp_angle))

    metrics = dict(report["metrics"]["projection"])  # bake-time: miss and overlap fractions
    rerender, views = rerender_normal_check(low, high, normal_map, space=space, convention=convention,
                                            max_gap=resolve_distance(job.verify.rerender_gap, high_mesh.diagonal),
                                            resolution=job.verify.rerender_resolution)
    metrics.update(rerender)
    covered = coverage_mask(low["uv"], low["faces"], *normal_map.shape[:2])
    metrics.update(normal_texel_check(normal_map, covered, space=space, convention=convention, fmt=options.format))
    metrics.update(seam_check(low, normal_map, space=space, convention=convention))
    result["metrics"]["normal"] = metrics
    result["checks"] += compare(metrics, budgets.model_dump(), map_name="normal")

    # the views, for the HTML report: high-poly normals | baked low-poly normals | error heat map
    for view, images in views.items():
        for kind in ("high", "low", "error"):
            path = f"verify/normal_{view}_{kind}.png"
            pixels = heat_map(images["error"], budgets.rerender_p95_deg) if kind == "error" else images[kind]
            write_image(out_dir / path, pixels, fmt="png8")
            result["images"].setdefault("normal", {}).setdefault(view, {})[kind] = path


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


# ---------------------------------------------------------------------------------------- height, AO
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
    height, width = distance.shape
    face, bary = _texel_faces(low["uv"], low["faces"], height, width)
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
    m = _lerp(low["normals"], corners, f, b)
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
    expected = _unit(expected)
    baked = shading_normals(low, f, b, normal_map, space="tangent", convention=convention)
    angle = np.degrees(np.arccos(np.clip((expected * baked).sum(1), -1.0, 1.0)))
    return (float(np.median(angle)) if len(angle) else 0.0), int(len(angle))


def _texel_faces(uv, faces, height, width):
    """(H, W) int face at each texel centre (-1 where uncovered) and (H, W, 2) its barycentrics."""
    from baker.texels import rasterize_uv

    face = np.full((height, width), -1, np.int64)
    bary = np.zeros((height, width, 2))
    for tile in rasterize_uv(uv, faces, height, width, supersample=1):
        h, w = tile.shape
        face[tile.row0:tile.row0 + h, tile.col0:tile.col0 + w] = tile.face[:, :, 0]
        bary[tile.row0:tile.row0 + h, tile.col0:tile.col0 + w] = tile.bary[:, :, 0]
    return face, bary


def _verify_height(job, out_dir, report, result):
    from baker.io.gltf import read_glb
    from baker.io.images import read_image, read_metadata

    budgets = job.verify.height
    metrics = {}
    if job.maps.displacement is not None:
        distance = read_image(out_dir / report["outputs"]["displacement"])[..., 0].astype(np.float64)
    else:
        name = report["outputs"]["height"]
        stored = read_metadata(out_dir / name)
        lo, hi = float(stored["baker:height_min"]), float(stored["baker:height_max"])
        distance = lo + read_image(out_dir / name)[..., 0].astype(np.float64) * (hi - lo)
    low = read_glb(out_dir / "mesh.glb")
    covered = coverage_mask(low["uv"], low["faces"], *distance.shape)
    values = distance[covered]
    metrics["nan_texels"] = int((~np.isfinite(values)).sum())
    finite = values[np.isfinite(values)]
    metrics["range_min"] = float(finite.min()) if len(finite) else float("nan")
    metrics["range_max"] = float(finite.max()) if len(finite) else float("nan")
    diagonal = float(np.linalg.norm(np.ptp(low["positions"], axis=0)))
    metrics["range_fraction_of_diagonal"] = (metrics["range_max"] - metrics["range_min"]) / diagonal
    metrics["nan_fraction"] = metrics["nan_texels"] / max(len(values), 1)
    if job.maps.normal is not None and job.maps.normal.space == "tangent":
        normal_map = read_image(out_dir / report["outputs"]["normal"])
        metrics["height_normal_median_deg"], metrics["height_normal_texels"] = height_normal_angle(
            low, np.nan_to_num(distance), normal_map, convention=job.maps.normal.convention)
    result["metrics"]["height"] = metrics
    result["checks"] += compare(metrics, budgets.model_dump(), map_name="height")


def _verify_ao(job, base_dir, out_dir, report, result):
    """Range and NaN of the stored AO, and its noise: the same bake with seed + 1, RMS difference / sqrt 2."""
    from baker.config import resolve_distance
    from baker.io.gltf import read_glb
    from baker.io.images import read_image
    from baker.io.mesh import load_mesh
    from baker.mesh import weld
    from baker.pipeline import bake_ao_texels
    from baker.raycast import EmbreeCaster

    options, budgets = job.maps.ao, job.verify.ao
    ao = read_image(out_dir / report["outputs"]["ao"])[..., 0].astype(np.float64)
    low = read_glb(out_dir / "mesh.glb")
    covered = coverage_mask(low["uv"], low["faces"], *ao.shape)
    values = ao[covered]
    metrics = {"nan_fraction": float((~np.isfinite(values)).mean()) if len(values) else 0.0,
               "out_of_range_fraction": float(((values < 0) | (values > 1)).mean()) if len(values) else 0.0}
    high = weld(load_mesh(base_dir / job.high)) if job.high else None
    positions = high.positions if high is not None else low["positions"]
    faces = high.faces if high is not None else low["faces"]
    diagonal = float(np.linalg.norm(np.ptp(positions, axis=0)))
    front, back = (resolve_distance(d, diagonal) for d in (job.ray.front, job.ray.back))
    if job.cage:  # the GLB does not keep the map back to the cage's vertices
        result.setdefault("notes", []).append("ao noise: the seed + 1 re-bake projects by ray.rule, not the cage")
    caster = EmbreeCaster(positions, faces)
    try:
        other, _ = bake_ao_texels(job, low, high, None, front, back, caster, seed=job.seed + 1)
    finally:
        caster.close()
    step = 1.0 / (255.0 if options.format == "png8" else 65535.0)
    difference = (ao - np.round(other / step) * step)[covered]
    metrics["noise_rmse"] = float(np.sqrt(np.mean(difference ** 2) / 2.0)) if len(difference) else 0.0
    result["metrics"]["ao"] = metrics
    result["checks"] += compare(metrics, budgets.model_dump(), map_name="ao")


# ---------------------------------------------------------------------------------------- envmaps
def read_cube(out_dir, files, prefix):
    """(6, N, N, C) faces of one cube among an output list: '<prefix>px.exr'... or a '<...>cross' file."""
    from baker.envmap.projections import FACE_NAMES, cross_to_faces
    from baker.io.images import read_image

    by_name = {Path(f).stem.removeprefix(Path(prefix).name): f for f in files if f.startswith(prefix)}
    if all(name in by_name for name in FACE_NAMES):
        return np.stack([read_image(out_dir / by_name[name]) for name in FACE_NAMES])
    cross = [f for f in files if Path(f).stem == f"{prefix.rstrip('/_')}_cross" or Path(f).stem == f"{prefix}cross"]
    if not cross:
        raise BakerError(f"{out_dir}: no cube faces or cross for {prefix!r} among the outputs")
    return cross_to_faces(read_image(out_dir / cross[0]))


def cube_edge_ratio(faces):
    """Worst face edge: mean relative jump across the edge / the mean step beside it inside both faces.

    faces : (6, N, N, C). The jump between each edge texel and its neighbour across the edge (found
    through the direction of the edge point, baker.envmap.projections) is compared with the mean
    step one texel inside each of the two faces; the 24 face edges are scored separately, so one bad
    edge is not averaged away. About 1 for a seamless map: the image changes across the edge as it
    does next to it; a seam is a jump the slopes beside it do not explain.
    """
    from baker.envmap.projections import dir_to_face_st, face_st_to_dir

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
                other, s2, t2 = dir_to_face_st(face_st_to_dir(np.full(size, face), s, t))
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


def _verify_envmap(job, base_dir, out_dir, report, result):
    import tempfile

    from baker.envmap.job import run_envmap_job
    from baker.envmap.projections import cube_texel_solid_angles
    from baker.io.images import write_image

    budgets, outputs, metrics = job.verify, report["outputs"], {}
    source_energy = float(np.asarray(report["metrics"]["source"]["energy_rgb"])[:3] @ LUMINANCE)
    mips = []
    if "specular" in outputs:
        folder = "specular/" if any(f.startswith("specular/") for f in outputs["specular"]) else "specular_"
        mips = [read_cube(out_dir, outputs["specular"], f"{folder}m{mip}_")
                for mip in range(len(report["metrics"]["specular"]["sizes"]))]
        errors = [abs(float((_luminance(f) * cube_texel_solid_angles(f.shape[1])).sum()) / source_energy - 1.0)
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
            result.setdefault("notes", []).append(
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
    result["metrics"]["envmap"] = metrics
    result["checks"] += compare(metrics, budgets.model_dump(), map_name="envmap")


def _luminance(pixels):
    return np.asarray(pixels[..., :3], np.float64) @ LUMINANCE


def _relative_difference(a, b):
    return np.abs(a - b) / np.maximum(0.5 * (np.abs(a) + np.abs(b)), 1e-12)
