"""Environment-map projections, each written once with its forward and inverse mapping.

Directions are unit vectors in the world frame: right-handed, +Y up (DESIGN.md).

Cube map (OpenGL order and orientation; the table cmft, Filament and glTF-IBL-Sampler share).
For direction d the face is the axis of largest |d| (``ma``), and the face coordinates are::

    face  name  ma   sc    tc          s = (sc/|ma| + 1)/2,  t = (tc/|ma| + 1)/2
     0    px    +x   -z    -y
     1    nx    -x   +z    -y          texel (row i, column j) of an N x N face has its
     2    py    +y   +x    +z          centre at s = (j + 0.5)/N, t = (i + 0.5)/N:
     3    ny    -y   +x    -z          row 0 is t = 0, the first row OpenGL uploads, so
     4    pz    +z   +x    -y          a side face stored with row 0 at the top looks
     5    nz    -z   -x    -y          upright (+Y up).

Horizontal cross (4N x 3N), faces as stored, no rotation, every shared edge continuous::

            +----+
            | py |
       +----+----+----+----+
       | nx | pz | px | nz |
       +----+----+----+----+
            | ny |
            +----+

Equirect (latitude-longitude), W x H: u = (pi + atan2(x, z)) / (2 pi), v = acos(y) / pi, texel
(row i, column j) at u = (j + 0.5)/W, v = (i + 0.5)/H. Row 0 is the zenith (+Y), the image centre
looks along +Z and +X sits at u = 0.75 (as cmft and Filament read them). Here v runs downward.

Sphere map (Blinn-Newell / GL_SPHERE_MAP, reflection vector r, viewer on +Z looking down -Z):
m = 2 sqrt(rx^2 + ry^2 + (rz + 1)^2), s = rx/m + 1/2, t = ry/m + 1/2. The centre is +Z, the rim
is -Z. Texel (row i, column j) at s = (j + 0.5)/W, t = 1 - (i + 0.5)/H (bottom-left UV origin),
so +Y is at the top of the stored image. Solid angle per unit (s, t) area is 16 sr everywhere.

Dual paraboloid (Heidrich-Seidel): hemisphere 0 ("front") holds z >= 0, hemisphere 1 ("back")
z < 0. Front: s = (x/(1 + z) + 1)/2, t = (y/(1 + z) + 1)/2. Back: s = (-x/(1 - z) + 1)/2,
t = (y/(1 - z) + 1)/2, i.e. the back image is seen looking down -Z with +Y up, so both images
are continuous across their rims. Texel centres as the sphere map (t up).
"""

import numpy as np

FACE_NAMES = ("px", "nx", "py", "ny", "pz", "nz")

# FACE_BASIS[f] = (major axis vector, s-axis vector, t-axis vector): an unnormalised direction on
# face f is ma + sc * s_axis + tc * t_axis with sc, tc in [-1, 1] (the table in the docstring).
FACE_BASIS = np.array(
    [
        [[+1, 0, 0], [0, 0, -1], [0, -1, 0]],  # px
        [[-1, 0, 0], [0, 0, +1], [0, -1, 0]],  # nx
        [[0, +1, 0], [+1, 0, 0], [0, 0, +1]],  # py
        [[0, -1, 0], [+1, 0, 0], [0, 0, -1]],  # ny
        [[0, 0, +1], [+1, 0, 0], [0, -1, 0]],  # pz
        [[0, 0, -1], [-1, 0, 0], [0, -1, 0]],  # nz
    ],
    dtype=np.float64,
)

# (row, column) of each face in the horizontal cross, in units of the face size
CROSS_CELLS = {"px": (1, 2), "nx": (1, 0), "py": (0, 1), "ny": (2, 1), "pz": (1, 1), "nz": (1, 3)}


def normalize(vectors):
    """(..., 3) float -> (..., 3) float64 unit vectors (zero vectors stay zero)."""
    vectors = np.asarray(vectors, dtype=np.float64)
    length = np.linalg.norm(vectors, axis=-1, keepdims=True)
    return vectors / np.maximum(length, 1e-300)


# --- cube ------------------------------------------------------------------------------------


def face_st_to_dir(face, s, t):
    """Cube face coordinates -> unit directions.

    face : (...) int in 0..5 (FACE_NAMES order); s, t : (...) float in [0, 1] (values outside
    extend the face plane, used for padding). Returns (..., 3) float64.
    """
    face = np.asarray(face)
    sc = (2.0 * np.asarray(s, dtype=np.float64) - 1.0)[..., None]
    tc = (2.0 * np.asarray(t, dtype=np.float64) - 1.0)[..., None]
    if face.ndim == 0:  # one face: broadcast its basis instead of gathering one per point
        basis = FACE_BASIS[int(face)]
        dirs = basis[0] + sc * basis[1] + tc * basis[2]
    else:
        basis = FACE_BASIS[face]
        dirs = basis[..., 0, :] + sc * basis[..., 1, :] + tc * basis[..., 2, :]
    return dirs / np.sqrt(np.einsum("...i,...i->...", dirs, dirs))[..., None]


def dir_to_face_st(dirs):
    """Unit (or any non-zero) directions (..., 3) -> (face (...) int64, s (...) float64, t (...) float64).

    Ties between axes go to the lower face index of x, then y, then z (any choice is continuous).
    """
    dirs = np.asarray(dirs, dtype=np.float64)
    absd = np.abs(dirs)
    axis = np.argmax(absd, axis=-1)
    major = np.take_along_axis(dirs, axis[..., None], axis=-1)[..., 0]
    face = 2 * axis + (major < 0)
    basis = FACE_BASIS[face]
    inv = 1.0 / np.abs(major)
    s = 0.5 * (np.einsum("...i,...i->...", dirs, basis[..., 1, :]) * inv + 1.0)
    t = 0.5 * (np.einsum("...i,...i->...", dirs, basis[..., 2, :]) * inv + 1.0)
    return face, s, t


def cube_texel_st(size):
    """Texel-centre face coordinates of an N x N face: (s (N, N), t (N, N)), [i, j] = row i, column j."""
    centres = (np.arange(size) + 0.5) / size
    t, s = np.meshgrid(centres, centres, indexing="ij")
    return s, t


def cube_texel_dirs(size):
    """Directions of every cube texel centre: (6, N, N, 3) float64."""
    s, t = cube_texel_st(size)
    faces = np.arange(6)[:, None, None]
    return face_st_to_dir(faces, s[None], t[None])


def _cube_area_element(x, y):
    """Solid angle of the face rectangle [0, x] x [0, y] in face-plane coordinates (sc, tc)."""
    return np.arctan2(x * y, np.sqrt(x * x + y * y + 1.0))


def cube_texel_solid_angles(size):
    """Exact solid angle of each texel of an N x N face: (N, N) float64 (the same on all six faces)."""
    edges = np.linspace(-1.0, 1.0, size + 1)
    x0, x1 = edges[None, :-1], edges[None, 1:]
    y0, y1 = edges[:-1, None], edges[1:, None]
    return (
        _cube_area_element(x1, y1)
        - _cube_area_element(x0, y1)
        - _cube_area_element(x1, y0)
        + _cube_area_element(x0, y0)
    )


def cube_st_jacobian(s, t):
    """Solid angle per unit (s, t) area at face coordinates (s, t): (...) float64 (4 / (1+sc^2+tc^2)^1.5)."""
    sc = 2.0 * np.asarray(s) - 1.0
    tc = 2.0 * np.asarray(t) - 1.0
    return 4.0 / (1.0 + sc * sc + tc * tc) ** 1.5


def faces_to_cross(faces):
    """(6, N, N, C) faces -> (3N, 4N, C) horizontal cross (empty cells zero)."""
    faces = np.asarray(faces)
    size = faces.shape[1]
    cross = np.zeros((3 * size, 4 * size) + faces.shape[3:], dtype=faces.dtype)
    for index, name in enumerate(FACE_NAMES):
        row, col = CROSS_CELLS[name]
        cross[row * size : (row + 1) * size, col * size : (col + 1) * size] = faces[index]
    return cross


def cross_to_faces(cross):
    """(3N, 4N, C) horizontal cross -> (6, N, N, C) faces; inverse of faces_to_cross."""
    cross = np.asarray(cross)
    size = cross.shape[0] // 3
    if cross.shape[0] != 3 * size or cross.shape[1] != 4 * size:
        raise ValueError(f"a horizontal cross is 4N x 3N pixels (width x height), got {cross.shape[1]} x {cross.shape[0]}")
    return np.stack(
        [cross[r * size : (r + 1) * size, c * size : (c + 1) * size] for r, c in (CROSS_CELLS[n] for n in FACE_NAMES)]
    )


# --- equirect -------------------------------------------------------------------------------


def equirect_dir_to_uv(dirs, *, unit=False):
    """Directions (..., 3) -> (u, v) (...) float64 in [0, 1]; v = 0 at the zenith (+Y).

    unit : the directions are already unit length (skips normalising).
    """
    dirs = np.asarray(dirs, dtype=np.float64) if unit else normalize(dirs)
    u = (np.pi + np.arctan2(dirs[..., 0], dirs[..., 2])) / (2.0 * np.pi)
    v = np.arccos(np.clip(dirs[..., 1], -1.0, 1.0)) / np.pi
    return u, v


def equirect_uv_to_dir(u, v):
    """(u, v) (...) in [0, 1] -> unit directions (..., 3) float64; inverse of equirect_dir_to_uv."""
    u, v = np.broadcast_arrays(np.asarray(u, dtype=np.float64), np.asarray(v, dtype=np.float64))
    phi = 2.0 * np.pi * u - np.pi
    theta = np.pi * v
    sin_theta = np.sin(theta)
    return np.stack([sin_theta * np.sin(phi), np.cos(theta), sin_theta * np.cos(phi)], axis=-1)


def equirect_texel_dirs(height, width):
    """Directions of every equirect texel centre: (H, W, 3) float64."""
    u = (np.arange(width) + 0.5) / width
    v = (np.arange(height) + 0.5) / height
    return equirect_uv_to_dir(u[None, :], v[:, None])


def equirect_row_solid_angles(height, width):
    """Exact solid angle of one texel in each row: (H,) float64 ((2 pi / W)(cos theta_top - cos theta_bottom))."""
    edges = np.cos(np.pi * np.arange(height + 1) / height)
    return (2.0 * np.pi / width) * (edges[:-1] - edges[1:])


def equirect_uv_jacobian(v):
    """Solid angle per unit (u, v) area: (...) float64 (2 pi^2 sin(pi v))."""
    return 2.0 * np.pi * np.pi * np.sin(np.pi * np.asarray(v))


# --- sphere map (GL_SPHERE_MAP) --------------------------------------------------------------


def sphere_dir_to_st(dirs):
    """Reflection directions (..., 3) -> sphere-map (s, t) (...) float64 in [0, 1] (t up).

    r = -Z (the single rim direction) maps to the rim point (0.5, 0) by convention.
    """
    dirs = normalize(dirs)
    m = 2.0 * np.sqrt(dirs[..., 0] ** 2 + dirs[..., 1] ** 2 + (dirs[..., 2] + 1.0) ** 2)
    rim = m < 1e-12
    m = np.where(rim, 1.0, m)
    s = np.where(rim, 0.5, dirs[..., 0] / m + 0.5)
    t = np.where(rim, 0.0, dirs[..., 1] / m + 0.5)
    return s, t


def sphere_st_to_dir(s, t):
    """Sphere-map (s, t) -> (reflection directions (..., 3) float64, inside (...) bool).

    The sphere normal at (x, y) = (2s - 1, 2t - 1) is n = (x, y, sqrt(1 - x^2 - y^2)) and
    r = reflect((0, 0, -1), n) = (2 nz nx, 2 nz ny, 2 nz^2 - 1). Outside the unit disc ``inside``
    is False and the direction is that of the nearest rim point (-Z).
    """
    x = 2.0 * np.asarray(s, dtype=np.float64) - 1.0
    y = 2.0 * np.asarray(t, dtype=np.float64) - 1.0
    rho2 = x * x + y * y
    inside = rho2 <= 1.0
    nz = np.sqrt(np.clip(1.0 - rho2, 0.0, 1.0))
    dirs = np.stack([2.0 * nz * x, 2.0 * nz * y, 2.0 * nz * nz - 1.0], axis=-1)
    return normalize(dirs), inside


SPHERE_ST_JACOBIAN = 16.0  # sr per unit (s, t) area inside the disc (dw = 4 dx dy, x = 2s - 1)


# --- dual paraboloid -------------------------------------------------------------------------


def paraboloid_dir_to_st(dirs):
    """Directions (..., 3) -> (hemisphere (...) int64: 0 front z >= 0, 1 back z < 0, s, t (...) float64)."""
    dirs = normalize(dirs)
    back = dirs[..., 2] < 0.0
    denominator = 1.0 + np.abs(dirs[..., 2])
    x = np.where(back, -dirs[..., 0], dirs[..., 0]) / denominator
    y = dirs[..., 1] / denominator
    return back.astype(np.int64), 0.5 * (x + 1.0), 0.5 * (y + 1.0)


def paraboloid_st_to_dir(hemisphere, s, t):
    """(hemisphere, s, t) -> (directions (..., 3) float64, inside (...) bool); inverse of paraboloid_dir_to_st.

    With (x, y) = (2s - 1, 2t - 1), r^2 = x^2 + y^2: front d = (2x, 2y, 1 - r^2)/(1 + r^2),
    back d = (-2x, 2y, -(1 - r^2))/(1 + r^2). Outside the unit disc the point is clamped to the rim.
    """
    x = 2.0 * np.asarray(s, dtype=np.float64) - 1.0
    y = 2.0 * np.asarray(t, dtype=np.float64) - 1.0
    rho2 = x * x + y * y
    inside = rho2 <= 1.0
    scale = np.where(inside, 1.0, 1.0 / np.sqrt(np.maximum(rho2, 1e-300)))
    x, y, rho2 = x * scale, y * scale, np.minimum(rho2, 1.0)
    sign = np.where(np.asarray(hemisphere) == 1, -1.0, 1.0)
    dirs = np.stack([sign * 2.0 * x, 2.0 * y, sign * (1.0 - rho2)], axis=-1) / (1.0 + rho2)[..., None]
    return normalize(dirs), inside


def paraboloid_st_jacobian(s, t):
    """Solid angle per unit (s, t) area of a paraboloid image: (...) float64 (16 / (1 + r^2)^2)."""
    x = 2.0 * np.asarray(s) - 1.0
    y = 2.0 * np.asarray(t) - 1.0
    return 16.0 / (1.0 + x * x + y * y) ** 2
