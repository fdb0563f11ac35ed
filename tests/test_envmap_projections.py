"""Projection conventions and round trips (exact invariants; tolerances are float64 rounding)."""

import numpy as np
import pytest

from baker.envmap import projections as proj
from baker.envmap.resample import CubeMap, pad_cube

ROUND = 1e-12  # float64 round trip through trig / division


def random_dirs(count, seed=0):
    return proj.normalize(np.random.default_rng(seed).standard_normal((count, 3)))


def test_face_table_matches_opengl():
    """The OpenGL table: each face centre is its axis; row 0 (t = 0) of a side face is +Y; s runs as the spec says."""
    axes = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
    assert np.allclose(proj.face_st_to_dir(np.arange(6), 0.5, 0.5), axes)
    # (sc, tc) = (+1, 0) direction per face, straight from the OpenGL 4.6 spec table 8.19
    s_plus = np.array([[0, 0, -1], [0, 0, 1], [1, 0, 0], [1, 0, 0], [1, 0, 0], [-1, 0, 0]], float)
    t_plus = np.array([[0, -1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1], [0, -1, 0], [0, -1, 0]], float)
    assert np.allclose(proj.face_st_to_dir(np.arange(6), 1.0, 0.5), proj.normalize(axes + s_plus))
    assert np.allclose(proj.face_st_to_dir(np.arange(6), 0.5, 1.0), proj.normalize(axes + t_plus))
    # a side face stored with row 0 at the top looks upright: its first row points up
    for face in (0, 1, 4, 5):
        assert proj.face_st_to_dir(face, 0.5, 0.0)[1] > 0.7
    assert proj.FACE_NAMES == ("px", "nx", "py", "ny", "pz", "nz")


def test_direction_face_st_round_trip():
    dirs = random_dirs(20000)
    face, s, t = proj.dir_to_face_st(dirs)
    assert np.abs(proj.face_st_to_dir(face, s, t) - dirs).max() < ROUND
    assert ((s >= 0) & (s <= 1) & (t >= 0) & (t <= 1)).all()
    # the major axis of each direction picks its face
    major = np.argmax(np.abs(dirs), axis=1)
    assert np.array_equal(face // 2, major)


@pytest.mark.parametrize("size", [1, 2, 7, 64])
def test_texel_centres_map_back_to_their_texel(size):
    dirs = proj.cube_texel_dirs(size)
    face, s, t = proj.dir_to_face_st(dirs.reshape(-1, 3))
    rows, cols = np.floor(t * size).astype(int), np.floor(s * size).astype(int)
    expected_face, expected_row, expected_col = np.meshgrid(np.arange(6), np.arange(size), np.arange(size), indexing="ij")
    assert np.array_equal(face, expected_face.ravel())
    assert np.array_equal(rows, expected_row.ravel())
    assert np.array_equal(cols, expected_col.ravel())


def test_solid_angles_cover_the_sphere():
    for size in (1, 3, 32):
        assert abs(6 * proj.cube_texel_solid_angles(size).sum() - 4 * np.pi) < 1e-12
    assert abs(64 * proj.equirect_row_solid_angles(32, 64).sum() - 4 * np.pi) < 1e-12
    # the Jacobian integrates to the exact texel solid angle (midpoint rule, 400^2 points, error ~1e-6)
    n = 400
    c = (np.arange(n) + 0.5) / n
    s, t = np.meshgrid(c / 4, c / 4)  # texel (0, 0) of a 4 x 4 face
    assert abs(proj.cube_st_jacobian(s, t).mean() / 16 - proj.cube_texel_solid_angles(4)[0, 0]) < 1e-6


def test_equirect_conventions_and_round_trip():
    """Row 0 is the zenith, the centre looks along +Z, +X is at u = 0.75 (DESIGN.md)."""
    u, v = proj.equirect_dir_to_uv(np.array([[0, 0, 1.0], [1.0, 0, 0], [0, 1.0, 0], [0, -1.0, 0], [-1.0, 0, 0]]))
    assert np.allclose(u[:2], [0.5, 0.75]) and np.allclose(v, [0.5, 0.5, 0, 1, 0.5])
    assert np.allclose(u[4], 0.25)
    dirs = random_dirs(20000)
    assert np.abs(proj.equirect_uv_to_dir(*proj.equirect_dir_to_uv(dirs)) - dirs).max() < 1e-12


def test_sphere_map_round_trip_and_landmarks():
    """GL_SPHERE_MAP: centre = +Z (towards the viewer), +Y up, rim = -Z; (s, t) -> r -> (s, t) exact."""
    s, t = proj.sphere_dir_to_st(np.array([[0, 0, 1.0], [0, 1.0, 0], [1.0, 0, 0]]))
    assert np.allclose(s, [0.5, 0.5, 0.5 + 0.5 / np.sqrt(2)]) and np.allclose(t, [0.5, 0.5 + 0.5 / np.sqrt(2), 0.5])
    dirs = random_dirs(20000)
    back, inside = proj.sphere_st_to_dir(*proj.sphere_dir_to_st(dirs))
    assert inside.all()
    # near r = -Z the map is singular (the rim is one direction): 1e-9 covers rounding there
    assert np.abs(back - dirs).max() < 1e-9
    rim, _ = proj.sphere_st_to_dir(np.array([1.0]), np.array([0.5]))
    assert np.allclose(rim, [[0, 0, -1]])


def test_paraboloid_round_trip_and_rim_continuity():
    dirs = random_dirs(20000)
    hemisphere, s, t = proj.paraboloid_dir_to_st(dirs)
    back, inside = proj.paraboloid_st_to_dir(hemisphere, s, t)
    assert inside.all() and np.abs(back - dirs).max() < ROUND
    assert np.array_equal(hemisphere, (dirs[:, 2] < 0).astype(int))
    # a direction on the z = 0 rim has the same (s, t) in both images: they join without a seam
    rim = proj.normalize(np.array([[1.0, 0.3, 0.0], [-0.2, -1.0, 0.0]]))
    front, _ = proj.paraboloid_st_to_dir(np.zeros(2, int), *proj.paraboloid_dir_to_st(rim)[1:])
    rear, _ = proj.paraboloid_st_to_dir(np.ones(2, int), *proj.paraboloid_dir_to_st(rim)[1:])
    assert np.allclose(front[:, :2] * [1, 1], rim[:, :2]) and np.allclose(rear[:, :2] * [-1, 1], rim[:, :2])


def test_cross_round_trip_and_continuity():
    """faces <-> cross is exact, and texels facing each other across every cross edge are neighbours on the sphere."""
    size = 8
    faces = np.random.default_rng(1).random((6, size, size, 3))
    assert np.array_equal(proj.cross_to_faces(proj.faces_to_cross(faces)), faces)
    dirs = proj.faces_to_cross(proj.cube_texel_dirs(size))
    filled = np.linalg.norm(dirs, axis=-1) > 0
    # every pair of horizontally or vertically adjacent filled cross texels is at most ~1.5 texels apart in angle
    limit = 1.5 * 2.0 / size
    for axis in (0, 1):
        a = np.take(dirs, np.arange(dirs.shape[axis] - 1), axis=axis)
        b = np.take(dirs, np.arange(1, dirs.shape[axis]), axis=axis)
        both = np.take(filled, np.arange(dirs.shape[axis] - 1), axis=axis) & np.take(filled, np.arange(1, dirs.shape[axis]), axis=axis)
        angles = np.arccos(np.clip((a * b).sum(-1), -1, 1))[both]
        assert angles.max() < limit


def test_padding_copies_the_neighbour_across_each_edge():
    """The border texel of a padded face is the adjacent face's edge texel: its direction is one texel away."""
    size = 16
    dirs = proj.cube_texel_dirs(size)
    padded = pad_cube(dirs)
    inner = padded[:, 1:-1, 1:-1]
    assert np.array_equal(inner, dirs)
    # edge borders (not corners): angle to the face's own edge texel is one texel width (<= 2/N rad)
    for border, edge in ((padded[:, 0, 1:-1], dirs[:, 0]), (padded[:, -1, 1:-1], dirs[:, -1]),
                         (padded[:, 1:-1, 0], dirs[:, :, 0]), (padded[:, 1:-1, -1], dirs[:, :, -1])):
        angle = np.arccos(np.clip((border * edge).sum(-1), -1, 1))
        assert angle.max() <= 2.0 / size + 1e-9 and angle.min() > 0.25 / size
    # bilinear sampling is continuous across an edge: both faces give the same value on the edge itself
    cube = CubeMap(np.random.default_rng(2).random((6, size, size, 3)).astype(np.float32))
    along = (np.arange(size) + 0.5) / size
    on_edge = proj.face_st_to_dir(np.full(size, 4), np.ones(size), along)  # +Z face, s = 1 edge (shared with +X)
    inside_pz = proj.face_st_to_dir(np.full(size, 4), np.full(size, 1 - 1e-9), along)
    inside_px = proj.face_st_to_dir(np.full(size, 0), np.full(size, 1e-9), along)
    assert np.allclose(cube.sample_level(inside_pz, 0), cube.sample_level(inside_px, 0), atol=1e-5)
    assert np.allclose(cube.sample_level(on_edge, 0), cube.sample_level(inside_px, 0), atol=1e-5)
