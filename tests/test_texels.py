"""UV rasterisation invariants (exact: counts, coverage, overlap) and dilation."""

import numpy as np
import pytest

from baker.texels import (dilate, interpolate, rasterize_uv, sample_offsets, sample_uvs,
                          tile_grid, uv_overlap_stats)
from fixtures import arrays, grid

SQUARE_UV = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
SQUARE_FACES = np.array([[0, 1, 2], [0, 2, 3]])


def assemble(uv, faces, height, width, **kwargs):
    """Whole-map arrays from the tiles: face (H, W, S*S), claims (H, W), coverage (H, W), bary."""
    tiles = list(rasterize_uv(uv, faces, height, width, **kwargs))
    s = tiles[0].supersample
    face = np.zeros((height, width, s * s), np.int32)
    claims = np.zeros((height, width), np.int16)
    coverage = np.zeros((height, width), np.float32)
    bary = np.zeros((height, width, s * s, 2))
    uvs = np.zeros((height, width, s * s, 2))
    for t in tiles:
        h, w = t.shape
        window = (slice(t.row0, t.row0 + h), slice(t.col0, t.col0 + w))
        face[window], claims[window], coverage[window] = t.face, t.claims, t.coverage
        bary[window] = t.bary
        uvs[window] = sample_uvs(t, height, width)
    return face, claims, coverage, bary, uvs


@pytest.mark.parametrize("supersample", [1, 2, 3])
@pytest.mark.parametrize("size", [(37, 53), (64, 64)])
def test_full_square_is_covered_exactly_once(supersample, size):
    height, width = size
    face, claims, coverage, _, _ = assemble(SQUARE_UV, SQUARE_FACES, height, width,
                                            supersample=supersample, tile=16)
    assert (face >= 0).all()
    assert (claims == 1).all()
    assert (coverage == 1).all()
    stats = uv_overlap_stats(SQUARE_UV, SQUARE_FACES, height, width)
    assert stats == dict(covered_texels=height * width, overlapping_texels=0, overlap_fraction=0.0)


def test_shared_edges_and_vertices_on_samples_are_claimed_once():
    """Grid vertices at k/8 land exactly on texel centres and edges at 4x4 texels, S = 2 and 4."""
    uv, faces = arrays(grid(8, diagonals="alternating", face_order="cells"), "uv faces")
    for s in (1, 2, 4):
        face, claims, _, _, _ = assemble(uv, faces, 4, 4, supersample=s, tile=3)
        assert (claims == 1).all(), s
        assert (face >= 0).all(), s
    # also with a mirrored copy (opposite winding) of the whole layout
    mirrored = uv * np.array([-1.0, 1.0]) + np.array([1.0, 0.0])
    _, claims, _, _, _ = assemble(mirrored, faces, 32, 32, supersample=2)
    assert (claims == 1).all()


def test_random_triangulation_is_watertight():
    scipy_spatial = pytest.importorskip("scipy.spatial")
    rng = np.random.default_rng(7)
    uv = np.concatenate([SQUARE_UV, rng.random((300, 2))])
    faces = scipy_spatial.Delaunay(uv).simplices
    _, claims, _, _, _ = assemble(uv, faces, 97, 61, supersample=2, tile=32)
    assert (claims == 1).all()


def test_overlapping_layout_reports_exact_fraction():
    """The square plus a second copy of its left half: texel centres with u < 0.5 are claimed twice."""
    uv = np.concatenate([SQUARE_UV, [[0.0, 0.0], [0.5, 0.0], [0.5, 1.0], [0.0, 1.0]]])
    faces = np.concatenate([SQUARE_FACES, SQUARE_FACES + 4])
    stats = uv_overlap_stats(uv, faces, 64, 64)
    assert stats == dict(covered_texels=4096, overlapping_texels=2048, overlap_fraction=0.5)
    # the lowest face index wins an overlapped sample
    face, claims, _, _, _ = assemble(uv, faces, 64, 64, supersample=1)
    assert (face[:, :32] <= 1).all() and (claims[:, :32] == 2).all() and (claims[:, 32:] == 1).all()


def test_matches_brute_force_point_in_triangle():
    """Random (overlapping) triangles: claims at texel centres equal a per-face brute-force count."""
    rng = np.random.default_rng(3)
    uv = rng.random((60, 2)) * 1.2 - 0.1
    faces = rng.integers(0, 60, (20, 3))
    faces = faces[(faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])]
    face, claims, _, _, uvs = assemble(uv, faces, 50, 70, supersample=1, tile=16)
    c = uvs[:, :, 0].reshape(-1, 2)
    count = np.zeros(len(c), int)
    for f in faces:
        a, b, d = uv[f]
        e = [(q - p)[0] * (c - p)[:, 1] - (q - p)[1] * (c - p)[:, 0] for p, q in ((a, b), (b, d), (d, a))]
        count += np.all(np.array(e) > 0, axis=0) | np.all(np.array(e) < 0, axis=0)
    assert np.array_equal(claims.ravel(), count)


def test_barycentrics_reproduce_sample_uvs():
    rng = np.random.default_rng(5)
    uv = np.concatenate([SQUARE_UV, rng.random((40, 2))])
    faces = pytest.importorskip("scipy.spatial").Delaunay(uv).simplices
    face, _, _, bary, uvs = assemble(uv, faces, 40, 48, supersample=2, tile=16)
    covered = face >= 0
    back = interpolate(uv, faces, face[covered], bary[covered])
    # barycentrics come from corners snapped to 1/4096 of a sample spacing (S = 2): the rebuilt
    # UVs may be off by a few snapping steps on slivers, here < 2e-4 texel
    assert np.abs(back - uvs[covered]).max() < 2e-4 / 48
    assert (bary[covered] >= -1e-9).all() and (bary[covered].sum(axis=-1) <= 1 + 1e-9).all()


def test_results_do_not_depend_on_tile_size():
    uv, faces = arrays(grid(5, diagonals="alternating", face_order="cells"), "uv faces")
    uv = uv ** 1.3  # non-uniform so faces straddle tiles
    a = assemble(uv, faces, 45, 39, supersample=2, tile=7)
    b = assemble(uv, faces, 45, 39, supersample=2, tile=256)
    for x, y in zip(a, b):
        assert np.array_equal(x, y)


def test_sample_pattern_and_tiles():
    assert np.allclose(sample_offsets(2), [[0.25, 0.25], [0.75, 0.25], [0.25, 0.75], [0.75, 0.75]])
    assert np.allclose(sample_offsets(1), [[0.5, 0.5]])
    tiles = tile_grid(10, 7, 4)
    assert sum(h * w for _, _, h, w in tiles) == 70 and tiles[0] == (0, 0, 4, 4) and tiles[-1] == (8, 4, 2, 3)


def test_uv_origin_is_bottom_left():
    """A triangle in the lower-left corner of UV space lands in the bottom rows of the image."""
    uv = np.array([[0.0, 0.0], [0.5, 0.0], [0.0, 0.5]])
    face, _, _, _, _ = assemble(uv, [[0, 1, 2]], 8, 8, supersample=1)
    covered = face[..., 0] >= 0
    assert covered[7, 0] and not covered[0, 0] and covered[4:, :4].sum() == covered.sum()


def test_dilate_grows_rings_from_nearest_values():
    image = np.zeros((9, 9, 2), np.float32)
    covered = np.zeros((9, 9), bool)
    covered[4, 4] = True
    image[4, 4] = [3.0, -1.0]
    out, filled = dilate(image, covered, pixels=2)
    # Chebyshev distance <= 2 is filled, with the only source value; the rest untouched
    rows, cols = np.indices((9, 9))
    ring = np.maximum(abs(rows - 4), abs(cols - 4)) <= 2
    assert np.array_equal(filled, ring)
    assert np.all(out[ring] == [3.0, -1.0]) and np.all(out[~ring] == 0)
    assert out.dtype == np.float32


def test_dilate_copies_nearest_and_respects_within():
    image = np.zeros((3, 5))
    covered = np.zeros((3, 5), bool)
    covered[1, 0] = covered[1, 4] = True
    image[1, 0], image[1, 4] = 1.0, 5.0
    within = np.ones((3, 5), bool)
    within[:, 2] = False
    out, filled = dilate(image, covered, pixels=None, within=within)
    assert not filled[:, 2].any() and filled[:, [0, 1, 3, 4]].all()
    assert np.all(out[:, :2] == 1.0) and np.all(out[:, 3:] == 5.0) and np.all(out[:, 2] == 0)
    # without the mask the middle column (ring 2 of both) copies its first filled neighbour: left
    out, filled = dilate(image, covered, pixels=None)
    assert filled.all() and np.all(out[:, 2] == 1.0)
    # pixels=0 changes nothing
    out, filled = dilate(image, covered, pixels=0)
    assert np.array_equal(out, image) and np.array_equal(filled, covered)


def test_dilate_rings_follow_the_island_shape():
    """A covered disc grown by k rings covers exactly the texels within Chebyshev distance k."""
    rows, cols = np.indices((40, 40))
    covered = (rows - 20) ** 2 + (cols - 17) ** 2 <= 36
    image = np.where(covered, rows * 100 + cols, -1).astype(np.float32)[..., None]
    out, filled = dilate(image, covered, pixels=3)
    cr, cc = np.nonzero(covered)
    dist = np.min(np.maximum(abs(rows[..., None] - cr), abs(cols[..., None] - cc)), axis=-1)
    assert np.array_equal(filled, dist <= 3)
    # every grown texel carries the value of a covered texel at its ring distance
    src = out[filled & ~covered, 0].astype(int)
    sr, sc = np.divmod(src, 100)
    gr, gc = rows[filled & ~covered], cols[filled & ~covered]
    assert covered[sr, sc].all()
    assert np.array_equal(np.maximum(abs(gr - sr), abs(gc - sc)), dist[filled & ~covered])


def test_covered_samples_match_the_dense_arrays():
    uv, faces = arrays(grid(3, diagonals="alternating", face_order="cells"), "uv faces")
    uv = uv * 0.8 + 0.05  # leave uncovered texels round the layout
    for tile in rasterize_uv(uv, faces, 21, 18, supersample=3, tile=8):
        index, face, px, py = tile.covered_samples()
        flat = tile.face.reshape(-1)
        assert np.array_equal(np.sort(index), np.flatnonzero(flat >= 0))
        assert np.array_equal(face, flat[index])
        xy = tile.sample_pixels().reshape(-1, 2)[index]
        assert np.array_equal(px, xy[:, 0]) and np.array_equal(py, xy[:, 1])


def reference_rings(covered, pixels, within=None):
    """Brute-force padding (a loop over texels, for tests): returns source (H, W) int, -1 = unfilled,
    the flat index of the covered texel whose value each texel carries."""
    h, w = covered.shape
    source = np.where(covered, np.arange(h * w).reshape(h, w), -1)
    allowed = np.ones((h, w), bool) if within is None else within
    for _ in range(pixels):
        ring = []
        for r in range(h):
            for c in range(w):
                if source[r, c] >= 0 or not allowed[r, c]:
                    continue
                for dr, dc in [(-1, 0), (0, -1), (0, 1), (1, 0), (-1, -1), (-1, 1), (1, -1), (1, 1)]:
                    rr, cc = r + dr, c + dc
                    if 0 <= rr < h and 0 <= cc < w and source[rr, cc] >= 0:
                        ring.append((r, c, source[rr, cc]))
                        break
        if not ring:
            break
        for r, c, src in ring:
            source[r, c] = src
    return source


def dilation_source_map(dilation, shape):
    source = np.where(dilation.filled, -2, -1)
    dst, src = dilation.sources()
    source.reshape(-1)[dst] = src
    covered = source == -2
    source[covered] = np.flatnonzero(covered.reshape(-1))
    return source


def test_dilation_matches_brute_force():
    """Rings grown `pixels` at a time, until nothing is reachable, within a mask and chained
    give the brute-force rule's source for every texel, on random masks and shapes."""
    from baker.texels import Dilation

    rng = np.random.default_rng(11)
    for h, w in [(9, 7), (20, 62), (17, 63), (13, 64), (31, 65), (5, 130)]:
        covered = rng.random((h, w)) < 0.08
        within = rng.random((h, w)) < 0.85
        for pixels in (1, 3, 9):
            got = dilation_source_map(Dilation(covered).grow(pixels), (h, w))
            assert np.array_equal(got, reference_rings(covered, pixels)), (h, w, pixels)
        got = dilation_source_map(Dilation(covered).grow(None, within=within), (h, w))
        assert np.array_equal(got, reference_rings(covered, h + w, within)), (h, w)
        # chained grows: the second starts from everything the first filled
        chained = Dilation(covered).grow(None, within=within).grow(2)
        first = reference_rings(covered, h + w, within)
        expected = reference_rings(first >= 0, 2)
        expected = np.where(expected >= 0, first.reshape(-1)[np.maximum(expected, 0)], -1)
        expected[first >= 0] = first[first >= 0]
        assert np.array_equal(dilation_source_map(chained, (h, w)), expected), (h, w)


def test_covered_from_spans_matches_the_tiles():
    from baker.texels import UVRasterizer

    rng = np.random.default_rng(3)
    uv = rng.random((60, 2))
    faces = rng.integers(0, 60, (40, 3))  # overlapping, some degenerate
    for s in (1, 2, 3):
        raster = UVRasterizer(uv, faces, 37, 53, supersample=s)
        tiles = np.zeros((37, 53), bool)
        for r in range(0, 37, 16):
            for c in range(0, 53, 16):
                tile = raster.tile(r, c, min(16, 37 - r), min(16, 53 - c))
                tiles[r:r + 16, c:c + 16] = tile.coverage > 0
        assert tiles.any() and np.array_equal(raster.covered(rows=7), tiles), s


def test_one_dilation_pads_several_images():
    from baker.texels import Dilation

    rng = np.random.default_rng(4)
    covered = rng.random((40, 50)) < 0.05
    a = rng.random((40, 50, 3)).astype(np.float32)
    b = rng.random((40, 50))
    d = Dilation(covered).grow(4)
    assert np.array_equal(d.apply(a), dilate(a, covered, pixels=4)[0])
    assert np.array_equal(d.apply(b), dilate(b, covered, pixels=4)[0])
    out = a.copy()
    assert d.apply(out, out=out) is out and np.array_equal(out, d.apply(a))
    with pytest.raises(ValueError, match="within"):
        Dilation(covered).grow(2, within=np.ones((3, 3), bool))


@pytest.mark.parametrize("overlap", [False, True])
def test_skipped_texels_leave_exactly_their_samples_out(overlap):
    """UVRasterizer.tile(skip=...) (adaptive supersampling): the spans hold the full tile's samples
    of the other texels, in the same order, with the same face and row; coverage, claims and the
    sample count are the full tile's."""
    from baker.texels import UVRasterizer

    uv, faces = arrays(grid(3, diagonals="alternating", face_order="cells"), "uv faces")
    uv = uv * 0.8 + 0.05  # uncovered texels round the layout, faces meeting inside texels
    if overlap:  # a second copy of the lower-left face over the layout
        uv = np.concatenate([uv, uv[faces[0]] + 0.01])
        faces = np.concatenate([faces, [[len(uv) - 3, len(uv) - 2, len(uv) - 1]]])
    rng = np.random.default_rng(3)
    for s in (1, 2, 3):
        raster = UVRasterizer(uv, faces, 21, 18, supersample=s)
        for window in [(0, 0, 21, 18), (5, 4, 9, 7)]:
            full = raster.tile(*window)
            skip = rng.random(window[2] * window[3]) < 0.6
            part = raster.tile(*window, skip=skip)
            assert np.array_equal(part.coverage, full.coverage) and np.array_equal(part.claims, full.claims)
            assert part.samples == full.samples == len(full.spans())
            a, b = full.spans(), part.spans()
            keep = ~skip[a.texel]
            assert np.array_equal(b.column, a.column[keep]) and np.array_equal(b.texel, a.texel[keep])
            # each kept sample keeps its span's face and row
            assert np.array_equal(np.repeat(b.face, b.length), np.repeat(a.face, a.length)[keep])
            assert np.array_equal(np.repeat(b.row, b.length), np.repeat(a.row, a.length)[keep])
            assert (b.length > 0).all() and 0 < len(b) < len(a)
