"""The compiled loops of baker.mesh and of baker.unwrap's face clustering (numba), in a module of
their own so that loading a config, which imports baker.mesh and baker.unwrap for their constants
and types, does not import numba; they import this on first use.
"""

import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def unique_rows(keys):
    """baker.mesh.unique_rows over (N, K) uint64 keys: open addressing on a splitmix64 hash of each
    row, the table holding the first row of each distinct key; O(N)."""
    n, k = keys.shape
    size = 16
    while size < 2 * n:
        size *= 2
    mask = np.uint64(size - 1)
    table = np.full(size, -1, np.int32)  # open addressing: the first row of each distinct key
    ids = np.empty(n, np.int64)
    first = np.empty(n, np.int64)
    count = 0
    for i in range(n):
        h = np.uint64(0x9E3779B97F4A7C15)
        for j in range(k):  # splitmix64 steps over the words
            h ^= keys[i, j] + np.uint64(0x9E3779B97F4A7C15) + (h << np.uint64(6)) + (h >> np.uint64(2))
            h = (h ^ (h >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
            h = (h ^ (h >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
            h ^= h >> np.uint64(31)
        slot = h & mask
        while True:
            row = table[slot]
            if row < 0:
                table[slot] = i
                ids[i] = count
                first[count] = i
                count += 1
                break
            same = True
            for j in range(k):
                if keys[row, j] != keys[i, j]:
                    same = False
                    break
            if same:
                ids[i] = ids[row]
                break
            slot = (slot + np.uint64(1)) & mask
    return ids, first[:count].copy()


@numba.njit(cache=True, nogil=True)
def renumber(ids):
    """ids (N,) >= 0 renumbered 0, 1, ... in the order they first occur."""
    new = np.full(ids.max() + 1 if len(ids) else 0, -1, np.int64)
    out = np.empty(len(ids), np.int64)
    count = 0
    for i in range(len(ids)):
        if new[ids[i]] < 0:
            new[ids[i]] = count
            count += 1
        out[i] = new[ids[i]]
    return out


@numba.njit(cache=True, nogil=True)
def face_areas(positions, faces):
    """Twice each face's area (F,), whether it repeats a vertex index (F,) bool, and the bounding
    box (lo, hi (3,)) of the vertices the faces use."""
    n = len(faces)
    area2 = np.empty(n)
    repeated = np.empty(n, np.bool_)
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    for f in range(n):
        a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
        repeated[f] = a == b or b == c or a == c
        x, y, z = _cross(positions, a, b, c)
        area2[f] = np.sqrt(x * x + y * y + z * z)
        for k in range(3):
            v = faces[f, k]
            for j in range(3):
                lo[j] = min(lo[j], positions[v, j])
                hi[j] = max(hi[j], positions[v, j])
    return area2, repeated, lo, hi


@numba.njit(cache=True, nogil=True)
def sorted_corners(ids, faces):
    """(F, 3) int64: ids[faces] with each row sorted (a face's key, whatever its winding)."""
    out = np.empty(faces.shape, np.int64)
    for f in range(len(faces)):
        a, b, c = ids[faces[f, 0]], ids[faces[f, 1]], ids[faces[f, 2]]
        if a > b:
            a, b = b, a
        if b > c:
            b, c = c, b
        if a > b:
            a, b = b, a
        out[f, 0], out[f, 1], out[f, 2] = a, b, c
    return out


@numba.njit(cache=True, nogil=True, inline="always")
def _cross(positions, a, b, c):
    """(p_b - p_a) x (p_c - p_a)."""
    e1x, e1y, e1z = positions[b, 0] - positions[a, 0], positions[b, 1] - positions[a, 1], positions[b, 2] - positions[a, 2]
    e2x, e2y, e2z = positions[c, 0] - positions[a, 0], positions[c, 1] - positions[a, 1], positions[c, 2] - positions[a, 2]
    return e1y * e2z - e1z * e2y, e1z * e2x - e1x * e2z, e1x * e2y - e1y * e2x


@numba.njit(cache=True, nogil=True)
def angle_weighted_sums(positions, faces, vertex, count):
    """Sum over the corners of each of ``count`` vertices (corner (f, k) belongs to
    vertex[faces[f, k]]) of the face's unit normal times the corner's angle: (count, 3)."""
    sums = np.zeros((count, 3))
    for f in range(len(faces)):
        x, y, z = _cross(positions, faces[f, 0], faces[f, 1], faces[f, 2])
        length = max(np.sqrt(x * x + y * y + z * z), 1e-300)
        x, y, z = x / length, y / length, z / length
        for k in range(3):
            p, q, r = faces[f, k], faces[f, (k + 1) % 3], faces[f, (k + 2) % 3]
            ax, ay, az = positions[q, 0] - positions[p, 0], positions[q, 1] - positions[p, 1], positions[q, 2] - positions[p, 2]
            bx, by, bz = positions[r, 0] - positions[p, 0], positions[r, 1] - positions[p, 1], positions[r, 2] - positions[p, 2]
            norms = max(np.sqrt(ax * ax + ay * ay + az * az) * np.sqrt(bx * bx + by * by + bz * bz), 1e-300)
            angle = np.arccos(min(max((ax * bx + ay * by + az * bz) / norms, -1.0), 1.0))
            v = vertex[p]
            sums[v, 0] += x * angle
            sums[v, 1] += y * angle
            sums[v, 2] += z * angle
    return sums


@numba.njit(cache=True, nogil=True)
def component_labels(count, a, b):
    """Connected components of the undirected graph on ``count`` nodes with edges a[e] - b[e]
    ((E,) int64 each): (number of components, (count,) int64 labels), components numbered in the
    order of their smallest node (as scipy.sparse.csgraph.connected_components numbers them).

    Union-find; each root is the smallest node of its set (the larger root is linked below the
    smaller), so one pass in node order labels every node after its root."""
    parent = np.arange(count)
    for e in range(len(a)):
        ra, rb = _root(parent, a[e]), _root(parent, b[e])
        if ra < rb:
            parent[rb] = ra
        elif rb < ra:
            parent[ra] = rb
    labels = np.empty(count, np.int64)
    n = 0
    for i in range(count):
        r = _root(parent, i)
        if r == i:
            labels[i] = n
            n += 1
        else:
            labels[i] = labels[r]
    return n, labels


@numba.njit(cache=True, nogil=True)
def _root(parent, i):
    """The root of node i's set, halving the path on the way."""
    while parent[i] != i:
        parent[i] = parent[parent[i]]
        i = parent[i]
    return i


@numba.njit(cache=True, nogil=True)
def nearest_centre(points, centres):
    """(P,) int64 index of the nearest of ``centres`` (K, 3) to each of ``points`` (P, 3) float64:
    the squared distance summed axis by axis, x then y then z, the first of equal distances (the
    sums and the choice of numpy's ``argmin`` over those sums, so the labels are the same)."""
    labels = np.empty(len(points), np.int64)
    for p in range(len(points)):
        best, label = np.inf, 0
        for k in range(len(centres)):
            dx, dy, dz = points[p, 0] - centres[k, 0], points[p, 1] - centres[k, 1], points[p, 2] - centres[k, 2]
            d = dx * dx
            d += dy * dy
            d += dz * dz
            if d < best or k == 0:
                best, label = d, k
        labels[p] = label
    return labels


@numba.njit(cache=True, nogil=True)
def farthest_points(points, first, count):
    """Farthest-point sampling: (count,) int64 indices into ``points`` (P, 3) float64, starting at
    ``first``, each next the point whose squared distance (summed x, y, z) to the chosen ones is
    largest (the first of equal ones, as numpy's ``argmax``)."""
    chosen = np.empty(count, np.int64)
    chosen[0] = first
    nearest = np.empty(len(points))
    for p in range(len(points)):
        nearest[p] = _squared(points, p, first)
    for c in range(1, count):
        far = 0
        for p in range(1, len(points)):
            if nearest[p] > nearest[far]:
                far = p
        chosen[c] = far
        for p in range(len(points)):
            nearest[p] = min(nearest[p], _squared(points, p, far))
    return chosen


@numba.njit(cache=True, nogil=True, inline="always")
def _squared(points, p, q):
    dx, dy, dz = points[p, 0] - points[q, 0], points[p, 1] - points[q, 1], points[p, 2] - points[q, 2]
    return dx * dx + dy * dy + dz * dz
