"""Conventions every module shares, written once (see docs and DESIGN.md).

- Right-handed, +Y up. Units are the mesh's own.
- UV origin bottom-left (OBJ/OpenGL). glTF stores top-left UVs: ``v_gltf = 1 - v``.
- Texel (row i, column j) of an H x W image has its centre at u = (j + 0.5)/W, v = 1 - (i + 0.5)/H.
- Tangent frames: T along +u, B along +v, N the interpolated normal, B = w * (N x T), w = +-1.
- Normal maps linear, RGB = (n + 1)/2, green = +v ("opengl"); "directx" flips green.
- A local frame about a normal (hemisphere sampling: AO, GGX importance sampling): Duff et al. 2017.
- Colour textures (base colour) in 8/16-bit files are sRGB-encoded (IEC 61966-2-1, as glTF reads a
  baseColorTexture); EXR/HDR and every other map are linear.
"""

import numpy as np


def flip_v(uv):
    """Convert UVs between bottom-left (baker, OBJ) and top-left (glTF) origin.

    uv : (V, 2) float. Returns a new (V, 2) array with v -> 1 - v (its own inverse).
    """
    uv = np.array(uv, dtype=np.float64, copy=True)
    uv[:, 1] = 1.0 - uv[:, 1]
    return uv


def texel_centers_uv(height, width):
    """UV coordinates of every texel centre.

    Returns (H, W, 2) float64: [..., 0] = u = (j + 0.5)/W, [..., 1] = v = 1 - (i + 0.5)/H.
    """
    u = (np.arange(width) + 0.5) / width
    v = 1.0 - (np.arange(height) + 0.5) / height
    return np.stack(np.broadcast_arrays(u[None, :], v[:, None]), axis=-1)


def uv_to_pixel(uv, height, width):
    """Continuous pixel coordinates (x = column, y = row; texel centres at +0.5) of UVs.

    uv : (..., 2) float. Returns (..., 2) float64 with x = u*W, y = (1 - v)*H.
    """
    uv = np.asarray(uv, dtype=np.float64)
    return np.stack([uv[..., 0] * width, (1.0 - uv[..., 1]) * height], axis=-1)


def srgb_to_linear(encoded):
    """sRGB-encoded values (any shape) in [0, 1] -> linear (IEC 61966-2-1), float64."""
    x = np.asarray(encoded, np.float64)
    return np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4)


def linear_to_srgb(linear):
    """Linear values (any shape) -> sRGB-encoded in [0, 1] (clipped first), float64; inverse of srgb_to_linear."""
    x = np.clip(linear, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055)


def encode_normals(normals, *, convention="opengl"):
    """Unit normals (..., 3) in [-1, 1] -> stored colours (..., 3) in [0, 1]; 'directx' flips green."""
    n = np.array(normals, dtype=np.float64, copy=True)
    if convention == "directx":
        n[..., 1] = -n[..., 1]
    return (n + 1.0) * 0.5


def decode_normals(colors, *, convention="opengl"):
    """Stored colours (..., 3) in [0, 1] -> renormalised normals (..., 3); inverse of encode_normals."""
    n = np.asarray(colors, dtype=np.float64) * 2.0 - 1.0
    if convention == "directx":
        n = n * np.array([1.0, -1.0, 1.0])
    length = np.linalg.norm(n, axis=-1, keepdims=True)
    return n / np.maximum(length, 1e-12)


def orthonormal_basis(normals):
    """Tangent frames about unit normals (Duff et al. 2017, branchless, continuous except at z = -1).

    normals : (P, 3) float unit. Returns t, b : (P, 3) same dtype, with (t, b, n) right-handed
    orthonormal (t x b = n).
    """
    n = np.asarray(normals)
    x, y, z = n[:, 0], n[:, 1], n[:, 2]
    sign = np.where(z >= 0, 1.0, -1.0).astype(n.dtype)
    a = -1.0 / (sign + z)
    c = x * y * a
    t = np.stack([1.0 + sign * x * x * a, sign * c, -sign * x], axis=-1)
    b = np.stack([c, sign + y * y * a, -y], axis=-1)
    return t, b
