"""UV generation: keep authored UVs, unwrap with xatlas, or spherical projection.

Every method takes (positions (V, 3), faces (F, 3)) and returns an ``Unwrap``: new per-vertex UVs,
new faces into them, and ``vertex_map`` (V',) giving the input vertex each output vertex came from
(the xatlas ``xref``), so any per-vertex attribute can follow: ``normals[vertex_map]``.
UVs use baker's bottom-left origin.
"""

import multiprocessing
import signal
import time
from dataclasses import dataclass, field

import numpy as np

from baker.errors import UnwrapError

# spherical projection: |direction_xz| below this (relative) is "on the axis": u is undefined there
POLE_EPS = 1e-9


@dataclass
class Unwrap:
    """uv (V', 2) float64; faces (F, 3) int64 into uv; vertex_map (V',) int64 into the input vertices."""

    uv: np.ndarray
    faces: np.ndarray
    vertex_map: np.ndarray
    counts: dict = field(default_factory=dict)


def keep_uv(uv, faces, *, source="<mesh>"):
    """Authored UVs, unchanged. Raises UnwrapError if they are missing or not finite."""
    if uv is None:
        raise UnwrapError(f"{source}: uv.method is 'keep' but the mesh has no UVs "
                          "(use uv.method: xatlas or spherical to generate them)")
    if not np.all(np.isfinite(uv)):
        raise UnwrapError(f"{source}: authored UVs contain NaN/inf values")
    return Unwrap(np.asarray(uv, np.float64), faces, np.arange(len(uv)))


# ---------------------------------------------------------------------------------------------- xatlas
def unwrap_xatlas(positions, faces, *, chart, pack, timeout_s, source="<mesh>"):
    """Unwrap with xatlas in a child process, so a native crash or a hang becomes an UnwrapError.

    chart : dict of xatlas.ChartOptions fields; pack : dict of xatlas.PackOptions fields.
    timeout_s : seconds before the child is killed (0 = no limit).
    xatlas 0.0.11 segfaults in PackCharts on some meshes (e.g. an 82k-face icosphere); running it
    in-process would take the whole batch down.
    """
    context = multiprocessing.get_context("spawn")  # no fork: the parent may hold ray-casting threads
    receiver, sender = context.Pipe(duplex=False)
    child = context.Process(target=_xatlas_child, args=(sender, positions, faces, chart, pack), daemon=True)
    start = time.perf_counter()
    child.start()
    sender.close()
    result = None
    deadline = None if not timeout_s else start + timeout_s
    while result is None:
        remaining = None if deadline is None else max(0.0, deadline - time.perf_counter())
        if receiver.poll(remaining if remaining is not None else 1.0):
            try:
                result = receiver.recv()
            except EOFError:  # the child died before sending
                break
        elif deadline is not None and time.perf_counter() >= deadline:
            child.kill()
            child.join()
            raise UnwrapError(_xatlas_failure(source, faces, f"timed out after {timeout_s:g} s (uv.timeout_s)"))
        elif not child.is_alive() and not receiver.poll():
            break
    child.join()
    if result is None:
        code = child.exitcode
        how = f"crashed with {signal.Signals(-code).name}" if code is not None and code < 0 else f"exited with code {code}"
        raise UnwrapError(_xatlas_failure(source, faces, how))
    if isinstance(result, str):
        raise UnwrapError(_xatlas_failure(source, faces, f"failed: {result}"))
    vertex_map, new_faces, uv = result
    uv = uv.astype(np.float64)
    uv[:, 1] = 1.0 - uv[:, 1]  # xatlas lays atlases out top-down; keep charts upright in bottom-left UVs
    return Unwrap(uv, new_faces.astype(np.int64), vertex_map.astype(np.int64),
                  {"xatlas_s": round(time.perf_counter() - start, 3)})


def _xatlas_failure(source, faces, how):
    return (f"{source}: xatlas {how} while unwrapping {len(faces)} faces. Alternatives: uv.method: spherical, "
            "authored UVs with uv.method: keep, or a lighter mesh (xatlas 0.0.11 is known to crash in "
            "PackCharts on some meshes of ~80k faces)")


def _xatlas_child(sender, positions, faces, chart, pack):
    """Runs in the child process: unwrap and send (vertex_map, faces, uv) or an error string."""
    try:
        import xatlas

        atlas = xatlas.Atlas()
        atlas.add_mesh(np.ascontiguousarray(positions, np.float32), np.ascontiguousarray(faces, np.uint32))
        chart_options, pack_options = xatlas.ChartOptions(), xatlas.PackOptions()
        for options, values in ((chart_options, chart), (pack_options, pack)):
            for name, value in values.items():
                setattr(options, name, value)
        atlas.generate(chart_options=chart_options, pack_options=pack_options)
        vertex_map, new_faces, uv = atlas[0]
        sender.send((vertex_map, new_faces, uv))
    except Exception as exc:  # noqa: BLE001 - reported to the parent as text
        sender.send(f"{type(exc).__name__}: {exc}")
    finally:
        sender.close()


# ------------------------------------------------------------------------------------------- spherical
def unwrap_spherical(positions, faces, *, center=None, projection="longlat"):
    """Spherical projection about ``center`` (default: the bounding-box centre).

    projection "longlat" (the seed's Option B direction d = (p - c)/|p - c|, as longitude/latitude,
    matching baker's equirect convention):
        u = (pi + atan2(d_x, d_z)) / (2 pi),   v = 1 - acos(d_y) / pi   (v = 1 at +Y)
    Front and back never share UVs. Faces that cross the u wrap get their corners on the far side
    moved to u + 1 (new vertices), then all u are scaled by 1/max(u) so UVs stay inside [0, 1].
    A vertex on the axis (a pole) takes, per face, the mean u of the face's other corners; a face
    that encloses the pole (no representation spans less than half the u range) is collapsed to its
    circular mean u and counted in ``pole_faces`` (it then shows up as a degenerate-UV face).

    projection "asin" (the seed's sphere-normal formula u = asin(d_x)/pi + 0.5, v = asin(d_y)/pi + 0.5):
    front and back map onto the same UVs; offered only for comparison; its overlap is reported.
    """
    positions = np.asarray(positions, np.float64)
    if center is None:
        center = 0.5 * (positions.min(axis=0) + positions.max(axis=0))
    offsets = positions - np.asarray(center, np.float64)
    radius = np.linalg.norm(offsets, axis=1, keepdims=True)
    directions = np.where(radius > 0, offsets / np.maximum(radius, 1e-300), np.array([0.0, 1.0, 0.0]))
    if projection == "asin":
        uv = np.stack([np.arcsin(directions[:, 0]) / np.pi + 0.5, np.arcsin(directions[:, 1]) / np.pi + 0.5], axis=1)
        return Unwrap(uv, np.asarray(faces, np.int64), np.arange(len(positions)), {"pole_faces": 0, "wrap_faces": 0})

    # per-corner longitude in [0, 1); poles have none of their own
    u_vertex = (np.pi + np.arctan2(directions[:, 0], directions[:, 2])) / (2 * np.pi) % 1.0
    v_vertex = 1.0 - np.arccos(np.clip(directions[:, 1], -1.0, 1.0)) / np.pi
    on_axis = np.hypot(directions[:, 0], directions[:, 2]) < POLE_EPS
    u = u_vertex[faces]  # (F, 3)
    pole = on_axis[faces]

    # poles: circular mean of the face's other corners
    angle = 2 * np.pi * u
    weight = (~pole).astype(np.float64)
    mean_u = (np.arctan2((np.sin(angle) * weight).sum(1), (np.cos(angle) * weight).sum(1)) / (2 * np.pi)) % 1.0
    u = np.where(pole, mean_u[:, None], u)

    # unwrap each face: cut the circle at the largest gap between its corners' u
    ordered = np.sort(u, axis=1)
    gaps = np.concatenate([ordered[:, 1:] - ordered[:, :-1], (ordered[:, :1] + 1.0) - ordered[:, 2:]], axis=1)
    largest = gaps.argmax(axis=1)
    start = ordered[np.arange(len(u)), (largest + 1) % 3]  # first corner after the largest gap
    u = start[:, None] + (u - start[:, None]) % 1.0
    span = 1.0 - gaps.max(axis=1)
    encloses_pole = span > 0.5
    u = np.where(encloses_pole[:, None], mean_u[:, None], u)
    u = u - np.floor(u.min(axis=1, keepdims=True))  # each face starts in [0, 1)

    # one output vertex per distinct (input vertex, corner u): splits at the wrap and at poles
    corner_vertex = np.asarray(faces, np.int64).reshape(-1)
    keys = np.stack([corner_vertex.astype(np.float64), np.round(u.reshape(-1), 12)], axis=1)
    unique_keys, new_faces = np.unique(keys, axis=0, return_inverse=True)
    vertex_map = unique_keys[:, 0].astype(np.int64)
    uv = np.stack([unique_keys[:, 1], v_vertex[vertex_map]], axis=1)
    uv[:, 0] /= max(1.0, uv[:, 0].max())
    counts = {"pole_faces": int(encloses_pole.sum()), "wrap_faces": int((u.max(axis=1) > 1.0).sum())}
    return Unwrap(uv, new_faces.reshape(-1, 3).astype(np.int64), vertex_map, counts)


# ----------------------------------------------------------------------------------------------- metrics
def count_uv_charts(faces, uv):
    """Number of UV charts: connected components of faces sharing an edge with the same UVs."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    # weld vertices by UV as well as index, so a seam (same position, different UV) separates charts
    _, welded = np.unique(np.round(np.asarray(uv, np.float64), 9), axis=0, return_inverse=True)
    corners = welded.reshape(-1)[faces]
    edges = np.sort(np.concatenate([corners[:, [0, 1]], corners[:, [1, 2]], corners[:, [2, 0]]]), axis=1)
    face_of_edge = np.tile(np.arange(len(faces)), 3)
    _, edge_id = np.unique(edges, axis=0, return_inverse=True)
    edge_id = edge_id.reshape(-1)
    incidence = coo_matrix((np.ones(len(edge_id)), (face_of_edge, edge_id)))
    adjacency = incidence @ incidence.T
    n, _ = connected_components(adjacency, directed=False)
    return int(n)
