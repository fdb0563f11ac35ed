"""UV rasterisation: texel samples -> (face, barycentrics), coverage, overlap; and padding (dilation).

Conventions (see baker/conventions.py):
- Pixel coordinates: x = u*W (column), y = (1 - v)*H (row), so texel (i, j) spans
  x in [j, j+1), y in [i, i+1) and its centre (j+.5, i+.5) is u = (j+.5)/W, v = 1-(i+.5)/H.
- Sub-samples: an S x S stratified grid, the centres of the strata. Sample k = b*S + a of texel
  (i, j) sits at x = j + (a+.5)/S, y = i + (b+.5)/S (a across, b down; S = 1 is the texel centre).
- Barycentrics are (b1, b2), the weights of a face's vertices 1 and 2; vertex 0 gets 1 - b1 - b2
  (Embree's (u, v) convention, so texels and ray hits interpolate the same way, see `interpolate`).

Fill rule. A sample is inside a face when all three edge functions are > 0. A sample exactly on an
edge (edge function == 0) is decided by a symbolic perturbation of the sample by (-eps^2, +eps): the
edge owns it when its direction D, oriented so that the face's edge function is D x (sample - start),
has D.x > 0, or D.x == 0 and D.y > 0. Edge functions are evaluated from
the edge's end points in a canonical (lexicographic) order, so two faces that share an edge compute
bit-identical values of opposite sign: a sample on a shared edge or vertex belongs to exactly one
face of a consistent tessellation (the GPU "top-left" guarantee), and faces that only touch never
count as overlapping. Faces of zero UV area claim nothing.

Overlap. ``claims[texel]`` is the largest number of faces claiming any one sub-sample of the texel
(0 uncovered, 1 normal, >= 2 overlapping UVs). A sub-sample claimed by several faces takes the
lowest face index (deterministic).
"""

import contextlib

import numba
import numpy as np

from baker.conventions import uv_to_pixel
from baker.parallel import map_chunks

# the 8 neighbour offsets (row, col) used by `dilate`, in its order of preference
_NEIGHBOURS = [(-1, 0), (0, -1), (0, 1), (1, 0), (-1, -1), (-1, 1), (1, -1), (1, 1)]


class SampleSpans:
    """The covered sub-samples of one tile as runs ("spans") of consecutive samples of one sample
    row and one face: the layout the bakes evaluate per-face affine attributes on.

    face    : (P,) int64, the low-poly face of each span.
    row     : (P,) int64, the span's global sample row gy (sample centre y = (gy + 0.5) / S pixels).
    length  : (P,) int64 >= 1, samples in the span (sum = N).
    column  : (N,) int64, each sample's tile-local sample column (global gx = col0 * S + column).
    texel   : (N,) int64, each sample's texel in the tile, row-major (i * w + j).
    Samples are in the order of `TexelTile.covered_samples` (by face, then row, then column), so
    anything summed per texel in this order does not depend on the tiling. In a tile where UVs
    overlap (a sample claimed twice goes to the lowest face) the spans are single samples, in
    (row, column) order: again the same order for a texel whatever the tiling.
    """

    __slots__ = ("face", "row", "length", "column", "texel")

    def __init__(self, face, row, length, column, texel):
        self.face, self.row, self.length, self.column, self.texel = face, row, length, column, texel

    def __len__(self):
        return len(self.texel)


class TexelTile:
    """The rasterised samples of one tile of the map: rows row0:row0+h, columns col0:col0+w.

    count     : (h, w) int64, the texel's sub-samples that some face covers.
    coverage  : (h, w) float32, that as a fraction of the S*S sub-samples (computed when read).
    samples   : int, the covered sub-samples of the tile (all texels, skipped ones included).
    overlapping : bool, whether faces overlap in this tile.
    claims    : (h, w) int16, most faces claiming any one sub-sample (>= 2: overlapping UVs;
                computed on first use where they do not).
    face      : (h, w, S*S) int32, low-poly face of each sub-sample, -1 where uncovered (computed on
                first use, like bary: the bakes only need `spans`).
    bary      : (h, w, S*S, 2) float64, barycentrics (b1, b2) of each sub-sample in its face, 0 where
                uncovered (computed on first use).
    """

    def __init__(self, row0, col0, supersample, shape, count, claims, bary_maps, spans, samples):
        self.row0 = row0
        self.samples = samples
        self.col0 = col0
        self.supersample = supersample
        self._shape = shape
        self.count = count
        self.overlapping = claims is not None
        self._claims = claims
        self._bary_maps = bary_maps
        self._spans = spans
        self._index = None  # (N,) int64 into face.ravel(): texel * S*S + sub-sample, on first use
        self._samples = None
        self._face = None
        self._bary = None

    @property
    def shape(self):
        """(h, w) of the tile."""
        return self._shape

    @property
    def covered(self):
        """(h, w) bool: at least one sub-sample of the texel is covered."""
        return self.count > 0

    @property
    def coverage(self):
        return self.count.astype(np.float32) / (self.supersample ** 2)

    @property
    def claims(self):
        if self._claims is None:
            self._claims = (self.count > 0).astype(np.int16)
        return self._claims

    def spans(self):
        """The covered samples as SampleSpans (the bakes' fast path)."""
        return self._spans

    def _sample_index(self):
        """(N,) int64 index of each covered sample into face.ravel() (texel * S*S + sub-sample)."""
        if self._index is None:
            sp, s = self._spans, self.supersample
            sub_row = np.repeat((sp.row - self.row0 * s) % s, sp.length)
            self._index = sp.texel * (s * s) + sub_row * s + sp.column % s
        return self._index

    @property
    def face(self):
        if self._face is None:
            h, w = self._shape
            face = np.full(h * w * self.supersample ** 2, -1, dtype=np.int32)
            face[self._sample_index()] = np.repeat(self._spans.face, self._spans.length)
            self._face = face.reshape(h, w, -1)
        return self._face

    def sample_pixels(self):
        """(h, w, S*S, 2) float64 pixel coordinates (x, y) of every sub-sample.

        Computed as (g + 0.5) / S from the global integer sample index g = texel * S + a, the same
        arithmetic as covered_samples, so both give bit-identical coordinates.
        """
        h, w = self.shape
        s = self.supersample
        b, a = np.divmod(np.arange(s * s), s)
        x = ((self.col0 + np.arange(w))[None, :, None] * s + a[None, None, :] + 0.5) / s
        y = ((self.row0 + np.arange(h))[:, None, None] * s + b[None, None, :] + 0.5) / s
        return np.stack(np.broadcast_arrays(x, y), axis=-1)

    def covered_samples(self):
        """The covered sub-samples as flat arrays, in a deterministic order that does not depend on
        the tiling (by face, then row, then column: spatially coherent for ray casting; by row,
        then column in a tile with overlapping UVs).

        Returns index (N,) int64 into face.ravel() (texel = index // (S*S) in row-major tile order,
        sub-sample = index % (S*S)), face (N,) int64, px, py (N,) float64 sample pixel coordinates.
        """
        if self._samples is None:
            sp, s = self._spans, self.supersample
            face = np.repeat(sp.face, sp.length)
            px = (self.col0 * s + sp.column + 0.5) / s
            py = np.repeat((sp.row + 0.5) / s, sp.length)
            self._samples = (self._sample_index(), face, px, py)
        return self._samples

    @property
    def bary(self):
        if self._bary is None:
            bary = np.zeros(self.face.shape + (2,))
            covered = self.face >= 0
            xy = self.sample_pixels()[covered]  # (N, 2)
            m = self._bary_maps[self.face[covered]]  # (N, 2, 3)
            bary[covered] = m[:, :, 0] * xy[:, 0:1] + m[:, :, 1] * xy[:, 1:2] + m[:, :, 2]
            self._bary = bary
        return self._bary


def sample_offsets(supersample):
    """Sub-sample positions inside a texel, in pixels from its top-left corner.

    Returns (S*S, 2) float64 (x across, y down); sample k = b*S + a is at ((a+.5)/S, (b+.5)/S).
    """
    s = int(supersample)
    a, b = np.meshgrid(np.arange(s), np.arange(s))
    return np.stack([(a.ravel() + 0.5) / s, (b.ravel() + 0.5) / s], axis=-1)


def sample_uvs(tile, height, width):
    """UV coordinates (bottom-left origin) of every sub-sample of a TexelTile of an H x W map.

    Returns (h, w, S*S, 2) float64.
    """
    xy = tile.sample_pixels()
    return np.stack([xy[..., 0] / width, 1.0 - xy[..., 1] / height], axis=-1)


def interpolate(values, faces, face, bary):
    """Interpolate per-vertex values at (face, barycentrics) samples.

    values : (V, C) float, faces : (F, 3) int, face : (N,) int (>= 0), bary : (N, 2) float.
    Returns (N, C) float64: (1 - b1 - b2) * values[v0] + b1 * values[v1] + b2 * values[v2].
    """
    corners = np.asarray(values, dtype=np.float64)[np.asarray(faces)[face]]  # (N, 3, C)
    b1 = bary[:, 0:1]
    b2 = bary[:, 1:2]
    return corners[:, 0] + b1 * (corners[:, 1] - corners[:, 0]) + b2 * (corners[:, 2] - corners[:, 0])


def _snap_unit(pixels, supersample):
    """Fixed-point sub-units per sample spacing: 4096, fewer when the UVs reach far outside [0, 1].

    Keeps every snapped coordinate below 2^29 so the edge functions (products of two coordinate
    differences) stay exact in int64.
    """
    extent = max(1.0, float(np.abs(pixels).max(initial=0.0)) * supersample)
    unit = 4096
    while unit > 2 and extent * unit > 2.0 ** 29:
        unit //= 2
    return unit


def _face_table(pixels, faces, supersample):
    """Everything the rasteriser needs per face, computed once for the whole map.

    pixels : (V, 2) float64 pixel coordinates; faces : (F, 3) int.
    Returns a dict of
      unit  : int, fixed-point sub-units per sample spacing (sample gx has X = gx*unit + unit/2),
      start : (F, 3, 2) int64, canonical start point of edge k (edge k is opposite vertex k),
      delta : (F, 3, 2) int64, canonical end minus start,
      sign  : (F, 3) int64, +-1 turning the canonical edge function into the face's (0: degenerate),
      owns  : (F, 3) bool, the edge owns samples exactly on it (tie rule),
      box   : (F, 4) int64, inclusive sample-index range gx_lo, gx_hi, gy_lo, gy_hi of the bbox,
      bary  : (F, 2, 3) float64, affine maps (px, py, 1) -> (b1, b2) from the snapped corners.
    """
    unit = _snap_unit(pixels, supersample)
    snapped = np.rint(pixels * (supersample * unit)).astype(np.int64)  # (V, 2)
    # edge k runs from vertex k+1 to vertex k+2, so its function is proportional to barycentric k
    a = snapped[faces[:, [1, 2, 0]]]  # (F, 3, 2)
    b = snapped[faces[:, [2, 0, 1]]]
    # canonical order: lexicographically smaller end first, so shared edges give identical numbers
    swap = (a[..., 0] > b[..., 0]) | ((a[..., 0] == b[..., 0]) & (a[..., 1] > b[..., 1]))
    start = np.where(swap[..., None], b, a)
    delta = np.where(swap[..., None], a, b) - start
    # orientation: the face-order edge function of edge 2 at vertex 2 (twice the signed area)
    corner = snapped[faces]  # (F, 3, 2)
    e1 = corner[:, 1] - corner[:, 0]
    e2 = corner[:, 2] - corner[:, 0]
    area2 = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    sign = np.where(swap, -1, 1) * np.sign(area2)[:, None]
    # tie rule: perturb samples by (-eps^2, +eps); face-oriented edge direction D = sign * delta
    dx = sign * delta[..., 0]
    dy = sign * delta[..., 1]
    owns = (dx > 0) | ((dx == 0) & (dy > 0))
    # bounding box in sample indices (sample g sits at g*unit + unit/2)
    lo = corner.min(axis=1)
    hi = corner.max(axis=1)
    half = unit // 2
    g_lo = -((half - lo) // unit)  # ceil((lo - half)/unit)
    g_hi = (hi - half) // unit
    box = np.stack([g_lo[:, 0], g_hi[:, 0], g_lo[:, 1], g_hi[:, 1]], axis=-1)
    # barycentric affine maps from the snapped corners, in pixel units
    scale = 1.0 / (supersample * unit)
    q = corner.astype(np.float64) * scale  # (F, 3, 2)
    m = np.zeros((len(faces), 3, 3))
    m[:, :, :2] = q
    m[:, :, 2] = 1.0
    good = area2 != 0
    inv = np.zeros_like(m)
    inv[good] = np.linalg.inv(m[good])  # rows of inv^T map (px, py, 1) -> barycentrics
    bary = np.ascontiguousarray(np.swapaxes(inv, 1, 2)[:, 1:3, :])  # (F, 2, 3): b1, b2
    return dict(unit=unit, start=start, delta=delta, sign=sign, owns=owns, box=box, bary=bary)


def _rasterize_tile(row0, col0, h, w, s, table, skip=None):
    """Rasterise the faces overlapping one tile. Returns a TexelTile (see rasterize_uv).

    The spans and their samples come from compiled loops (`_row_spans`, `_expand_spans`: the
    tile's many small numpy passes cost as much as the bakes' arithmetic); a tile where UVs
    overlap, which `_expand_spans` detects, is redone by `_rasterize_overlapping`."""
    nsx, nsy = w * s, h * s
    row, lo, hi, face = _row_spans(table["box"], table["sign"], table["start"], table["delta"],
                                   table["owns"], table["unit"], row0 * s, col0 * s, nsy, nsx)
    keep_all = np.zeros(h * w, bool) if skip is None else skip
    overlap, span_face, span_row, length, column, texel, count = _expand_spans(
        row, lo, hi, face, row0 * s, s, h, w, keep_all)
    if overlap:
        return _rasterize_overlapping(row0, col0, h, w, s, table, skip, row, lo, hi, face)
    return TexelTile(row0=row0, col0=col0, supersample=s, shape=(h, w), count=count.reshape(h, w), claims=None,
                     bary_maps=table["bary"], spans=SampleSpans(span_face, span_row, length, column, texel),
                     samples=int(count.sum()))


def _rasterize_overlapping(row0, col0, h, w, s, table, skip, row, lo, hi, face):
    """A tile where UVs overlap: claims per sample; a sample claimed by several faces takes the
    lowest face index, and the tile's samples become single-sample spans in sample-grid order
    (then ``skip`` drops them sample by sample)."""
    nsx, nsy = w * s, h * s
    length = hi - lo + 1
    start = np.cumsum(length) - length
    column = np.arange(int(length.sum())) + np.repeat(lo - start, length)
    slot = np.repeat(row * nsx, length) + column
    claims = np.bincount(slot, minlength=nsx * nsy)
    best = np.full(nsx * nsy, np.iinfo(np.int32).max, dtype=np.int32)
    np.minimum.at(best, slot, np.repeat(face, length).astype(np.int32))
    slot = np.flatnonzero(claims > 0)
    face = best[slot].astype(np.int64)
    row, column = np.divmod(slot, nsx)
    length = np.ones(len(slot), np.int64)
    texel = row // s * w + column // s
    count = np.bincount(texel, minlength=h * w).reshape(h, w)
    keep = slice(None) if skip is None else ~skip[texel]
    spans = SampleSpans(face=face[keep], row=(row + row0 * s)[keep], length=length[keep], column=column[keep],
                        texel=texel[keep])
    return TexelTile(row0=row0, col0=col0, supersample=s, shape=(h, w), count=count,
                     claims=claims.reshape(h, s, w, s).max(axis=(1, 3)).astype(np.int16),
                     bary_maps=table["bary"], spans=spans, samples=int(count.sum()))


@numba.njit(nogil=True, cache=True)
def _row_spans(box, sign, start, delta, owns, unit, gy0, gx0, nsy, nsx):
    """Spans of samples each face covers in each sample row of a tile (the fill rule of the module
    doc in exact integers; see _face_table for the arrays).

    Per (face, sample row) whose bbox meets the tile, edge k's function along the row is
    alpha gx + rho; alpha > 0 bounds gx from below, alpha < 0 from above, alpha = 0 keeps the row
    whole or empties it. Returns row (P,) int64 tile-local sample row, lo, hi (P,) int64
    tile-local inclusive columns, face (P,) int64; only non-empty spans, in (face, row) order.
    """
    big = np.int64(1) << 40
    half = unit // 2
    faces = box.shape[0]
    pairs = 0
    for f in range(faces):
        y_lo, y_hi = max(box[f, 2], gy0), min(box[f, 3], gy0 + nsy - 1)
        if y_hi >= y_lo and box[f, 1] >= gx0 and box[f, 0] <= gx0 + nsx - 1 and sign[f, 0] != 0:
            pairs += y_hi - y_lo + 1
    row = np.empty(pairs, np.int64)
    lo = np.empty(pairs, np.int64)
    hi = np.empty(pairs, np.int64)
    face = np.empty(pairs, np.int64)
    p = 0
    for f in range(faces):
        y_lo, y_hi = max(box[f, 2], gy0), min(box[f, 3], gy0 + nsy - 1)
        if not (y_hi >= y_lo and box[f, 1] >= gx0 and box[f, 0] <= gx0 + nsx - 1 and sign[f, 0] != 0):
            continue
        for gy in range(y_lo, y_hi + 1):
            y = gy * unit + half
            lower, upper = -big, big
            for k in range(3):
                alpha = -sign[f, k] * delta[f, k, 1] * unit
                rho = sign[f, k] * (delta[f, k, 0] * (y - start[f, k, 1]) - delta[f, k, 1] * (half - start[f, k, 0]))
                if alpha > 0:  # gx >= ceil(-rho / alpha) (owns the edge) or floor(-rho / alpha) + 1
                    lower = max(lower, -(rho // alpha) if owns[f, k] else (-rho) // alpha + 1)
                elif alpha < 0:
                    upper = min(upper, rho // -alpha if owns[f, k] else -((-rho) // -alpha) - 1)
                elif not (rho >= 0 if owns[f, k] else rho > 0):
                    lower, upper = big, -big
            first, last = max(lower, gx0) - gx0, min(upper, gx0 + nsx - 1) - gx0
            if first <= last:
                row[p], lo[p], hi[p], face[p] = gy - gy0, first, last, f
                p += 1
    return row[:p], lo[:p], hi[:p], face[:p]


@numba.njit(nogil=True, cache=True)
def _spans_overlap(row, lo, hi, rows):
    """Whether two spans of one sample row intersect (overlapping UVs): the spans bucketed by
    row (rows sample rows), each row's sorted by start as they are placed, then neighbours
    compared."""
    spans = row.shape[0]
    start = np.zeros(rows + 1, np.int64)
    for p in range(spans):
        start[row[p] + 1] += 1
    for r in range(rows):
        start[r + 1] += start[r]
    fill = start[:rows].copy()
    lows, highs = np.empty(spans, np.int64), np.empty(spans, np.int64)
    for p in range(spans):
        q = fill[row[p]]
        fill[row[p]] += 1
        while q > start[row[p]] and lows[q - 1] > lo[p]:  # insertion into the row's sorted run
            lows[q], highs[q] = lows[q - 1], highs[q - 1]
            q -= 1
        lows[q], highs[q] = lo[p], hi[p]
    for r in range(rows):
        for q in range(start[r] + 1, start[r + 1]):
            if lows[q] <= highs[q - 1]:
                return True
    return False


@numba.njit(nogil=True, cache=True)
def _expand_spans(row, lo, hi, face, gy0, s, h, w, skip):
    """The samples of a tile's spans (`_row_spans`), leaving out those of the texels in ``skip``
    (h*w,) bool, and each texel's count of covered samples (skipped texels included).

    A span keeps its face and row and the samples of its kept texels (it may then have gaps),
    and spans left empty are dropped, so the kept samples are those of the full tile in its
    order. Returns overlap (True when two spans claim one sample: overlapping UVs, and the rest
    is empty), then SampleSpans' face, row (global sample row), length, column, texel, and count
    (h*w,) int64.
    """
    spans = row.shape[0]
    if _spans_overlap(row, lo, hi, h * s):
        return True, row[:0], row[:0], row[:0], row[:0], row[:0], np.zeros(h * w, np.int64)
    total = 0
    for p in range(spans):
        total += hi[p] - lo[p] + 1
    texel_of = np.empty(w * s, np.int64)  # each sample column's texel column
    for c in range(w * s):
        texel_of[c] = c // s
    count = np.zeros(h * w, np.int64)
    column, texel = np.empty(total, np.int64), np.empty(total, np.int64)
    span_face, span_row, length = np.empty(spans, np.int64), np.empty(spans, np.int64), np.empty(spans, np.int64)
    n = q = 0
    for p in range(spans):
        # slices: indices from a range need no wraparound test, so the loops vectorise
        first, m, texel_row = lo[p], hi[p] - lo[p] + 1, row[p] // s * w
        counts, skips, of = count[texel_row:texel_row + w], skip[texel_row:texel_row + w], texel_of[first:first + m]
        skipped = 0
        for k in range(m):
            counts[of[k]] += 1
            skipped += skips[of[k]]
        kept = 0
        if skipped == 0:
            columns, texels = column[n:n + m], texel[n:n + m]
            for k in range(m):
                columns[k], texels[k] = first + k, texel_row + of[k]
            kept = m
        elif skipped < m:
            for k in range(m):
                if not skips[of[k]]:
                    column[n + kept], texel[n + kept] = first + k, texel_row + of[k]
                    kept += 1
        n += kept
        if kept:
            span_face[q], span_row[q], length[q] = face[p], row[p] + gy0, kept
            q += 1
    return False, span_face[:q], span_row[:q], length[:q], column[:n], texel[:n], count


@numba.njit(nogil=True, cache=True)
def _mark_spans(row, first, last, out):
    """out[row[p], first[p]:last[p] + 1] = True for every p."""
    for p in range(row.shape[0]):
        out[row[p], first[p]:last[p] + 1] = True


def tile_grid(height, width, tile):
    """Tiles of a H x W map in row-major order: list of (row0, col0, h, w)."""
    return [(r, c, min(tile, height - r), min(tile, width - c))
            for r in range(0, height, tile) for c in range(0, width, tile)]


def run_tiles(work, tiles, context, store, *, threads, progress=None):
    """Run ``work(tile, context)`` for every tile (``baker.parallel.map_chunks`` on ``threads``
    threads, at most 2 * threads tiles in flight, so memory stays at a few tiles whatever the map
    size) and hand each result to ``store(result)`` in tile order, from this thread (so outputs
    never depend on the thread count).

    threads : worker threads (None: one per core; 1, or a single tile: all in this thread).
    progress : optional callable(done_tiles, total_tiles), called from this thread after each store.
    """
    total = len(tiles)
    with contextlib.closing(map_chunks(lambda tile: work(tile, context), tiles, threads=threads)) as results:
        for done, result in enumerate(results, 1):  # closing: a failing store stops the pool too
            store(result)
            if progress:
                progress(done, total)


class UVRasterizer:
    """A UV layout prepared for rasterisation at one map size; tiles can be rasterised in any order
    (and from several threads: the prepared tables are read-only).

    uv : (V, 2) float, bottom-left origin; faces : (F, 3) int; height, width : map size in texels.
    supersample : S, sub-samples per texel are an S x S stratified grid (see sample_offsets).
    """

    def __init__(self, uv, faces, height, width, *, supersample=2):
        s = int(supersample)
        if s < 1 or height < 1 or width < 1:
            raise ValueError(f"rasterize_uv: supersample, height and width must be >= 1 "
                             f"(got {supersample}, {height}, {width})")
        self.height, self.width, self.supersample = int(height), int(width), s
        faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
        self._table = _face_table(uv_to_pixel(uv, height, width), faces, s)

    @property
    def bary_maps(self):
        """(F, 2, 3) float64 per-face affine maps: (b1, b2) = maps[f] @ (px, py, 1) in pixel units
        (from the snapped corners; zero for faces of zero UV area)."""
        return self._table["bary"]

    def tile(self, row0, col0, h, w, skip=None):
        """Rasterise rows row0:row0+h, columns col0:col0+w. Returns a TexelTile.

        skip : optional (h*w,) bool, texels whose samples the tile's spans leave out (their coverage
        and claims are still counted): the kept samples are those of the full tile, in its order."""
        return _rasterize_tile(row0, col0, h, w, self.supersample, self._table, skip)

    def covered(self, rows=256):
        """(H, W) bool: the texels some sub-sample of which a face covers (the tiles' coverage > 0),
        from the spans alone (no samples), ``rows`` texel rows at a time."""
        s, t = self.supersample, self._table
        covered = np.zeros((self.height, self.width), bool)
        for row0 in range(0, self.height, rows):
            h = min(rows, self.height - row0)
            row, lo, hi, _ = _row_spans(t["box"], t["sign"], t["start"], t["delta"], t["owns"], t["unit"],
                                        row0 * s, 0, h * s, self.width * s)
            _mark_spans(row // s, lo // s, hi // s, covered[row0:row0 + h])
        return covered


def rasterize_uv(uv, faces, height, width, *, supersample=2, tile=256):
    """Rasterise a UV layout tile by tile (generator).

    uv : (V, 2) float, bottom-left origin; faces : (F, 3) int; height, width : map size in texels.
    supersample : S, sub-samples per texel are an S x S stratified grid (see sample_offsets).
    tile : tile edge in texels; each tile holds tile^2 * S^2 samples.

    Yields one TexelTile per tile, in the row-major order of `tile_grid(height, width, tile)`.
    Memory is bounded by the tile (and the faces meeting it), not by the map size.
    """
    if tile < 1:
        raise ValueError(f"rasterize_uv: tile must be >= 1 (got {tile})")
    raster = UVRasterizer(uv, faces, height, width, supersample=supersample)
    for row0, col0, h, w in tile_grid(height, width, tile):
        yield raster.tile(row0, col0, h, w)


def uv_overlap_stats(uv, faces, height, width, *, supersample=1):
    """How much of a UV layout overlaps itself, measured at texel sub-samples.

    With the default supersample=1 the samples are the texel centres. A texel is covered when a face
    covers one of its samples, and overlapping when one of its samples is claimed by 2+ faces
    (faces that only share an edge or a vertex never overlap: see the fill rule in the module doc).
    Returns dict(covered_texels=int, overlapping_texels=int, overlap_fraction=float), the fraction
    being overlapping / covered texels (0.0 when nothing is covered).
    """
    raster = UVRasterizer(uv, faces, height, width, supersample=supersample)

    def counts(window, _):
        t = raster.tile(*window)
        return int(np.count_nonzero(t.coverage > 0)), int(np.count_nonzero(t.claims >= 2))

    totals = []
    run_tiles(counts, tile_grid(height, width, 256), None, totals.append, threads=None)
    covered, overlapping = (sum(column) for column in zip(*totals)) if totals else (0, 0)
    return dict(covered_texels=covered, overlapping_texels=overlapping,
                overlap_fraction=overlapping / covered if covered else 0.0)


class Dilation:
    """Padding as a map: which texel each grown texel copies, computed once from masks and applied
    to any number of images (the normal and height maps of one bake share it).

        d = Dilation(valid).grow(None, within=covered).grow(16)   # fill misses, then pad
        normals, heights = d.apply(normals), d.apply(heights)

    covered : (H, W) bool, the texels holding valid values.
    `grow(pixels, within)` adds rings: ring k holds the fillable texels at Chebyshev distance k from
    the filled ones; each copies the value of its first filled 8-neighbour in the fixed order up,
    left, right, down, then the diagonals (so a ring texel carries the value of a texel k steps
    away, as Blender's "extend" margin does). pixels None grows until nothing more can be reached;
    within (H, W) bool restricts which texels may be filled. All texels of a ring are decided
    together, so the result does not depend on visiting order. Successive grows chain (texels an
    earlier grow filled are sources for later ones); every grown texel records the originally
    covered texel its value comes from, so `apply` copies each value once.

    Rings grow in a compiled loop over the front (`_grow_rings`: one scan of the image, then a
    cost ~ the grown texels: 2048², 1.1 M texels in 16 rings, 34 ms).
    """

    def __init__(self, covered):
        covered = np.asarray(covered, dtype=bool)
        h, w = covered.shape
        self.shape = (h, w)
        # padded state, one row/column of border (frozen) round the image (see _grow_rings)
        self._stride = w + 2
        self._state = np.full((h + 2, self._stride), FROZEN, dtype=np.int8)
        self._state[1:h + 1, 1:w + 1] = covered  # COVERED = 1, FILLABLE = 0
        # (padded size,) the source (unpadded flat index) of each grown texel; written only there.
        # Positions as int32 while they fit (they are most of a whole-map dilation's memory)
        self._index_type = np.int32 if self._state.size < 2**31 else np.int64
        self._source = np.empty(self._state.size, self._index_type)
        self._grown = []  # (padded, unpadded) positions of the texels of each grow

    @property
    def filled(self):
        """(H, W) bool: covered plus every ring grown so far."""
        h, w = self.shape
        return (self._state[1:h + 1, 1:w + 1] & 1).astype(bool)

    def grow(self, pixels=16, within=None):
        """Grow `pixels` rings (None: until nothing more is reachable) into `within` (default: any
        texel). Returns self."""
        if pixels is not None and int(pixels) <= 0:
            return self
        h, w = self.shape
        within = (np.zeros(0, bool) if within is None
                  else np.ascontiguousarray(within, dtype=bool).reshape(-1))
        if len(within) not in (0, h * w):
            raise ValueError(f"Dilation.grow: within has {len(within)} texels, the masks {h * w}")
        offsets = np.array([[dr * self._stride + dc, dr * w + dc] for dr, dc in _NEIGHBOURS], dtype=np.int64)
        grown = _grow_rings(self._state.reshape(-1), self._source, offsets, w, within,
                            -1 if pixels is None else int(pixels))
        if len(grown[0]):
            self._grown.append(grown)
        return self

    def sources(self):
        """dst, src : (G,) int32 (int64 for maps of 2^31 texels or more) flat (row-major H*W)
        indices: grown texel dst copies texel src."""
        if not self._grown:
            empty = np.zeros(0, dtype=self._index_type)
            return empty, empty
        padded = np.concatenate([p for p, _ in self._grown])
        return np.concatenate([u for _, u in self._grown]), self._source[padded]

    def apply(self, image, *, out=None):
        """Copy each grown texel's value from its source. image : (H, W) or (H, W, C).

        Returns a new array (same shape and dtype), or fills `out` (which may be `image` itself:
        sources are never grown texels, so the copy can run in place)."""
        image = np.asarray(image)
        if image.shape[:2] != self.shape:
            raise ValueError(f"Dilation.apply: image {image.shape} does not match the masks {self.shape}")
        out = np.array(image, copy=True, order="C") if out is None else out
        copy_texels(out, *self.sources())
        return out


def copy_texels(image, dst, src):
    """In place: texel dst[k] of image (H, W) or (H, W, C), C-contiguous, takes texel src[k]'s
    value (flat row-major texel indices; no dst may be a src)."""
    if len(dst):
        h, w = image.shape[:2]
        _copy_rows(image.reshape(h * w, -1), dst, src)


@numba.njit(nogil=True, cache=True)
def _copy_rows(values, dst, src):
    """values[dst[k]] = values[src[k]] for the rows of a (N, C) array (copy_texels)."""
    for k in range(dst.shape[0]):
        for c in range(values.shape[1]):
            values[dst[k], c] = values[src[k], c]


def dilate(image, covered, *, pixels=16, within=None):
    """Pad an image: grow the covered texels outward ring by ring, copying values (pure numpy).

    image : (H, W, C) or (H, W) float; covered : (H, W) bool, the texels holding valid values.
    pixels : number of rings to grow (None: until nothing more can be reached).
    within : optional (H, W) bool; only these texels may be filled (e.g. misses inside the UV islands).
    The rings and the value each texel copies are as in `Dilation` (Blender's "extend" margin).
    Returns (padded image (same shape and dtype), filled (H, W) bool = covered plus the rings).
    """
    dilation = Dilation(covered).grow(pixels, within=within)
    return dilation.apply(image), dilation.filled


FILLABLE, COVERED, FROZEN, GROWN, QUEUED = 0, 1, 2, 3, 4  # Dilation's texel states (odd: filled)


@numba.njit(nogil=True, cache=True)
def _grow_rings(state, source, offsets, width, within, pixels):
    """`pixels` rings (-1: until nothing is reachable) of `Dilation` on its flat padded state
    (rows of width + 2; COVERED and GROWN texels are filled, FILLABLE ones may be grown, FROZEN
    never: the frozen border means no bounds checks). ``within`` (H*W,) bool, or empty for all:
    the fillable texels this grow may fill. offsets (8, 2): each neighbour's step in the padded
    and in the unpadded image, in the order of preference.

    A ring is the fillable texels next to a filled one; every ring texel copies the source of
    its first filled neighbour (a covered texel is its own source), all chosen before any is
    marked, so the ring is decided together. A queue of the rings holds each texel's padded and
    unpadded position (steps keep both, so no index map and no division): the first ring is found
    by one scan of the image (row by row: a fillable texel with a filled texel in the 3-row
    columns either side of it), then only the front is visited, each texel's neighbours read
    once (its source, and the next ring's texels in offsets order). Writes ``source`` at the
    grown texels. Returns their padded and unpadded positions (G,) (of source's dtype), ring by
    ring."""
    stride = width + 2
    bounded = within.shape[0] > 0
    queue = np.empty(state.shape[0], source.dtype)  # pages are touched only as the queue fills
    texel = np.empty(state.shape[0], source.dtype)
    end = 0
    near = np.zeros(stride, np.uint8)  # a filled texel in this column, in the row or either side
    for r in range(1, state.shape[0] // stride - 1):
        # row views: indices from a range need no negative-index wraparound, so these loops vectorise
        up, mid = state[(r - 1) * stride:r * stride], state[r * stride:(r + 1) * stride]
        down = state[(r + 1) * stride:(r + 2) * stride]
        for j in range(stride):
            near[j] = (up[j] | mid[j] | down[j]) & 1
        for j in range(1, stride - 1):
            if mid[j] == FILLABLE and (near[j - 1] | near[j] | near[j + 1]):
                u = (r - 1) * width + j - 1
                if not bounded or within[u]:
                    queue[end], texel[end] = r * stride + j, u
                    end += 1
    for k in range(end):
        state[queue[k]] = QUEUED
    start = ring = 0
    while start < end and ring != pixels:
        ring_end = end
        for k in range(start, ring_end):
            p, u = queue[k], texel[k]
            found = False
            for d in range(8):
                q = np.uint64(p + offsets[d, 0])  # unsigned: no wraparound test
                v = state[q]
                if v == COVERED or v == GROWN:  # filled before this ring
                    if not found:
                        source[p] = u + offsets[d, 1] if v == COVERED else source[q]
                        found = True
                elif v == FILLABLE and (not bounded or within[u + offsets[d, 1]]):  # the next ring
                    state[q] = QUEUED
                    queue[end], texel[end] = q, u + offsets[d, 1]
                    end += 1
        for k in range(start, ring_end):
            state[queue[k]] = GROWN
        start = ring_end
        ring += 1
    for k in range(start, end):  # a ring left over when `pixels` rings are done stays fillable
        state[queue[k]] = FILLABLE
    return queue[:start], texel[:start]


def coverage_mask(uv, faces, height, width):
    """(H, W) bool: texels whose centre some face covers."""
    covered = np.zeros((height, width), bool)
    for tile in rasterize_uv(uv, faces, height, width, supersample=1):
        h, w = tile.shape
        covered[tile.row0:tile.row0 + h, tile.col0:tile.col0 + w] = tile.covered
    return covered


def texel_faces(uv, faces, height, width):
    """(H, W) int face at each texel centre (-1 where uncovered) and (H, W, 2) its barycentrics."""
    face = np.full((height, width), -1, np.int64)
    bary = np.zeros((height, width, 2))
    for tile in rasterize_uv(uv, faces, height, width, supersample=1):
        h, w = tile.shape
        face[tile.row0:tile.row0 + h, tile.col0:tile.col0 + w] = tile.face[:, :, 0]
        bary[tile.row0:tile.row0 + h, tile.col0:tile.col0 + w] = tile.bary[:, :, 0]
    return face, bary


def texel_samples(uv, faces, height, width, *, supersample=3):
    """Each texel's sample point, with conservative coverage: (face (H, W) int64, -1 where no face
    touches the texel; barycentrics (H, W, 2); at_centre (H, W) bool). A texel whose centre a face
    covers samples its centre; one whose centre no face covers but one of its S x S sub-samples
    does (a chart thinner than a texel) samples the first such sub-sample. S odd, so the middle
    sub-sample is the centre."""
    if supersample % 2 == 0:
        raise ValueError(f"texel_samples: supersample must be odd (got {supersample})")
    face = np.full((height, width), -1, np.int64)
    bary = np.zeros((height, width, 2))
    at_centre = np.zeros((height, width), bool)
    for tile in rasterize_uv(uv, faces, height, width, supersample=supersample):
        h, w = tile.shape
        window = np.s_[tile.row0:tile.row0 + h, tile.col0:tile.col0 + w]
        face[window], bary[window], at_centre[window] = _pick_samples(tile.face, tile._bary_maps, tile.row0, tile.col0,
                                                                      supersample)
    return face, bary, at_centre


@numba.njit(nogil=True, cache=True)
def _pick_samples(sub_face, bary_maps, row0, col0, s):
    """texel_samples' choice in one tile: per texel the middle sub-sample if a face covers it, else
    the first covered one; its face, barycentrics (TexelTile.bary's arithmetic, so bit-identical)
    and whether it is the centre."""
    h, w = sub_face.shape[0], sub_face.shape[1]
    middle = s * s // 2
    face = np.full((h, w), -1, np.int64)
    bary = np.zeros((h, w, 2))
    at_centre = np.zeros((h, w), np.bool_)
    for r in range(h):
        for c in range(w):
            k = middle
            if sub_face[r, c, middle] < 0:
                k = -1
                for j in range(s * s):
                    if sub_face[r, c, j] >= 0:
                        k = j
                        break
                if k < 0:
                    continue
            f = sub_face[r, c, k]
            b, a = k // s, k % s
            x = ((col0 + c) * s + a + 0.5) / s
            y = ((row0 + r) * s + b + 0.5) / s
            face[r, c] = f
            for d in range(2):
                bary[r, c, d] = bary_maps[f, d, 0] * x + bary_maps[f, d, 1] * y + bary_maps[f, d, 2]
            at_centre[r, c] = k == middle
    return face, bary, at_centre


def seam_edges(positions, faces, uv):
    """Every UV seam edge: two faces share it (by welded position) and give it different UVs.
    Returns (corners_a, corners_b), each (E, 2), as baker.mesh.interior_edges gives them."""
    from baker.mesh import interior_edges, weld_index

    faces = np.asarray(faces, np.int64)
    corners_a, corners_b = interior_edges(weld_index(positions)[faces])
    flat_uv = np.asarray(uv, np.float64)[faces.reshape(-1)]
    seam = ~np.isclose(flat_uv[corners_a], flat_uv[corners_b], atol=1e-7).all(axis=(1, 2))
    return corners_a[seam], corners_b[seam]


def seam_points(faces, uv, corners, height, width, *, points_per_edge=8, inset=0.5, offset=(0.0, 0.0)):
    """Points along one side of seam edges (``corners``, one of ``seam_edges``' pair), moved
    ``inset`` texels into that side's UV triangle (and by ``offset`` texels): (face (E * points,),
    barycentrics (E * points, 3)); point k of both sides lies at the same place along the edge.
    Barycentrics are clamped into the face (faces under a texel wide)."""
    faces = np.asarray(faces, np.int64)
    t = (np.arange(points_per_edge) + 0.5) / points_per_edge
    pixels = np.array([width, height], np.float64)
    face, k0, k1 = corners[:, 0] // 3, corners[:, 0] % 3, corners[:, 1] % 3
    k2 = 3 - k0 - k1
    tri = np.asarray(uv, np.float64)[faces[face]] * pixels  # (E, 3, 2) in texels
    r = np.arange(len(face))
    p0, p1, p2 = tri[r, k0], tri[r, k1], tri[r, k2]
    along = p1 - p0
    inward = np.stack([-along[:, 1], along[:, 0]], axis=1)
    inward *= np.sign(((p2 - p0) * inward).sum(1, keepdims=True)) / np.maximum(np.linalg.norm(inward, axis=1, keepdims=True), 1e-300)
    q = p0[:, None] + t[None, :, None] * along[:, None] + inset * inward[:, None] + np.asarray(offset)  # (E, T, 2)
    e1, e2 = p1 - p0, p2 - p0
    det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    det = np.where(np.abs(det) > 1e-300, det, 1e-300)
    d = q - p0[:, None]
    w1 = (d[..., 0] * e2[:, None, 1] - d[..., 1] * e2[:, None, 0]) / det[:, None]
    w2 = (e1[:, None, 0] * d[..., 1] - e1[:, None, 1] * d[..., 0]) / det[:, None]
    local = np.zeros((len(face), 3, points_per_edge))
    local[r, k1], local[r, k2] = np.maximum(w1, 0.0), np.maximum(w2, 0.0)
    local[r, k0] = np.maximum(1.0 - w1 - w2, 0.0)
    local /= local.sum(axis=1, keepdims=True)
    return np.repeat(face, points_per_edge), local.transpose(0, 2, 1).reshape(-1, 3)
