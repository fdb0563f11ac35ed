"""How an engine shades the baked low-poly: bilinear texture lookups and the normal map decoded
through the mesh's own tangents. Shared by the verify checks of every map type."""

import numpy as np

from baker.conventions import decode_normals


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
    blend = lambda values: (values[corners] * weights).sum(axis=1)  # noqa: E731
    decoded = decode_normals(sample_bilinear(normal_map, blend(low["uv"]))[:, :3], convention=convention)
    if space == "object":
        return decoded
    n = unit(blend(low["normals"]))
    t = blend(low["tangents"][:, :3])
    t = unit(t - (t * n).sum(1, keepdims=True) * n)
    b = low["tangents"][corners[:, 0], 3:4] * np.cross(n, t)
    return unit(decoded[:, :1] * t + decoded[:, 1:2] * b + decoded[:, 2:3] * n)


def lerp(values, faces, face, bary):
    """(N, C) per-vertex ``values`` (V, C) interpolated at (face (N,), barycentrics (N, 2) = (b1, b2))."""
    corners = values[faces[face]]
    return corners[:, 0] + bary[:, :1] * (corners[:, 1] - corners[:, 0]) + bary[:, 1:2] * (corners[:, 2] - corners[:, 0])


def unit(v):
    """Rows of (N, 3) normalised (zero rows stay ~0)."""
    return v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-300)
