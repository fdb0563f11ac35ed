"""How an engine shades the baked low-poly: bilinear (and trilinear, mip-mapped) texture lookups
and the normal map decoded through the mesh's own tangents. Shared by the verify checks of every
map type and by texture transfer."""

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


def mip_chain(image):
    """The mip levels of a texture: [(H, W, C) float32 level 0 = the image, then each the 2 x 2
    box mean of the one before (an odd edge repeats its last row or column), down to 1 x 1];
    float32, so a 4k RGBA texture's chain takes 0.34 GB."""
    levels = [np.asarray(image, np.float32)]
    while max(levels[-1].shape[:2]) > 1:
        a = levels[-1]
        a = np.concatenate([a, a[-1:]], axis=0) if a.shape[0] % 2 and a.shape[0] > 1 else a
        a = np.concatenate([a, a[:, -1:]], axis=1) if a.shape[1] % 2 and a.shape[1] > 1 else a
        rows, cols = (max(1, n // 2) for n in a.shape[:2])
        a = a.reshape(rows, a.shape[0] // rows, cols, a.shape[1] // cols, -1).mean(axis=(1, 3), dtype=np.float32)
        levels.append(a)
    return levels


def sample_trilinear(levels, uv, level):
    """Trilinear texture lookup with repeat addressing (glTF's default wrap): bilinear in mip levels
    floor(level) and the next, blended by the fraction; texel centres at +0.5 (baker.conventions).

    levels : mip_chain's list; uv : (N, 2) bottom-left origin; level : (N,) float, clipped to the
    chain. Returns (N, C) float64.
    """
    level = np.clip(np.asarray(level, np.float64), 0.0, len(levels) - 1)
    lower = np.floor(level).astype(np.int64)
    blend = level - lower
    out = np.zeros((len(uv), levels[0].shape[2]))
    for k, image in enumerate(levels):  # a loop over mip levels
        weight = np.where(lower == k, 1.0 - blend, 0.0) + np.where(lower + 1 == k, blend, 0.0)
        chosen = np.flatnonzero(weight > 0)
        if len(chosen):
            out[chosen] += weight[chosen, None] * _bilinear_repeat(image, uv[chosen])
    return out


def _bilinear_repeat(image, uv):
    height, width = image.shape[:2]
    x = np.asarray(uv[:, 0], np.float64) * width - 0.5
    y = (1.0 - np.asarray(uv[:, 1], np.float64)) * height - 0.5
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    xs = np.mod([x0, x0 + 1], width).astype(np.int64)
    ys = np.mod([y0, y0 + 1], height).astype(np.int64)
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
