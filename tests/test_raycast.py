"""Embree caster vs the brute-force numpy reference, watertightness, determinism."""

import numpy as np
import pytest
import trimesh

from baker.raycast import EmbreeCaster, ReferenceCaster
from fixtures import arrays, grid

# float32 at the Embree boundary: distances agree to a few float32 ulps of the scene scale (~2)
T_TOL = 2e-6
# float32 origins (|o| ~ 3, ulp ~ 2e-7) move a hit ~2e-7 in 3D: ~2e-6 in barycentrics on faces of
# edge ~0.1, and up to ~1e-4 for grazing rays
BARY_TOL = 3e-4


def frozen_rays(n=4000, seed=1234):
    """A frozen ray set around the unit sphere: origins ~N(0, 1.5), unnormalised directions."""
    rng = np.random.default_rng(seed)
    return rng.normal(size=(n, 3)) * 1.5, rng.normal(size=(n, 3))


@pytest.fixture(scope="module")
def sphere():
    mesh = trimesh.creation.icosphere(subdivisions=3)
    return mesh.vertices, mesh.faces


def decidable(bary, t, tnear, tfar, hit):
    """Rays whose reference hit is not within 1e-4 of a face edge or of the t-range ends."""
    b0 = 1 - bary.sum(axis=1)
    margin = np.minimum(np.minimum(bary[:, 0], bary[:, 1]), b0)
    with np.errstate(invalid="ignore"):
        near_end = np.minimum(np.abs(t - tnear), np.abs(t - tfar))
    return ~hit | ((margin > 1e-4) & (near_end > 1e-4))


@pytest.mark.parametrize("tnear,tfar", [(0.0, np.inf), (0.5, 2.0)])
def test_embree_matches_reference_on_frozen_rays(sphere, tnear, tfar):
    origins, directions = frozen_rays()
    ref = ReferenceCaster(*sphere).intersect(origins, directions, tnear, tfar)
    emb = EmbreeCaster(*sphere).intersect(origins, directions, tnear, tfar)
    keep = decidable(ref[3], ref[1], tnear, tfar, ref[0])
    assert keep.mean() > 0.99
    assert np.array_equal(emb[0][keep], ref[0][keep])
    both = emb[0] & ref[0] & keep
    assert both.sum() > 200
    assert np.array_equal(emb[2][both], ref[2][both])
    scale = np.linalg.norm(directions[both], axis=1)
    assert np.abs(emb[1][both] - ref[1][both]).max() * scale.max() < T_TOL * 4
    assert np.abs(emb[3][both] - ref[3][both]).max() < BARY_TOL
    # misses keep their rows with the documented fill values
    assert np.all(emb[1][~emb[0]] == np.inf) and np.all(emb[2][~emb[0]] == -1)


def test_occluded_matches_intersect(sphere):
    origins, directions = frozen_rays(seed=99)
    caster = EmbreeCaster(*sphere)
    hit = caster.intersect(origins, directions, 0.2, 1.5)[0]
    assert np.array_equal(caster.occluded(origins, directions, 0.2, 1.5), hit)


def test_tnear_and_tfar_bound_the_hit():
    vertices, faces = arrays(grid(1, face_order="cells"), "positions faces")
    caster = EmbreeCaster(vertices, faces)
    origins = np.tile([0.3, 0.4, 1.0], (4, 1))
    directions = np.tile([0.0, 0.0, -2.0], (4, 1))  # plane at t = 0.5
    hit, t, face, _ = caster.intersect(origins, directions, [0.0, 0.6, 0.0, 0.4], [1.0, 1.0, 0.4, 0.6])
    assert hit.tolist() == [True, False, False, True]
    assert np.allclose(t[hit], 0.5)


def test_rays_through_shared_edges_and_vertices_hit():
    """Embree is watertight: rays exactly through grid edges and vertices never fall through."""
    vertices, faces = arrays(grid(20, face_order="cells"), "positions faces")
    caster = EmbreeCaster(vertices, faces)
    k = np.arange(1, 40) / 40.0  # vertices, edge midpoints and quad centres (diagonals)
    x, y = np.meshgrid(k, k)
    targets = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=-1)
    for direction in ([0.0, 0.0, -1.0], [0.3, -0.2, -1.0]):
        d = np.tile(direction, (len(targets), 1))
        hit, t, _, _ = caster.intersect(targets - d, d, 0.0, 5.0)
        assert hit.all()
        assert np.allclose(t, 1.0, atol=1e-6)


def test_bit_identical_across_threads_and_chunks(sphere):
    origins, directions = frozen_rays(n=250_000, seed=5)
    one = EmbreeCaster(*sphere, threads=1, chunk=100_000).intersect(origins, directions, 0.0, 3.0)
    two = EmbreeCaster(*sphere, threads=2, chunk=7_777).intersect(origins, directions, 0.0, 3.0)
    inline = EmbreeCaster(*sphere, threads=2).intersect(origins, directions, 0.0, 3.0, threads=1)
    for a, b, c in zip(one, two, inline):
        assert np.array_equal(a, b) and np.array_equal(a, c)


def test_counters_accumulate(sphere):
    caster = EmbreeCaster(*sphere, chunk=1000)
    origins, directions = frozen_rays(n=5000)
    caster.intersect(origins, directions)
    assert caster.rays_cast == 5000 and caster.embree_seconds > 0
    caster.reset_counters()
    assert caster.rays_cast == 0


def test_rejects_mismatched_shapes(sphere):
    with pytest.raises(ValueError, match="differ in shape"):
        EmbreeCaster(*sphere).intersect(np.zeros((3, 3)), np.zeros((2, 3)))


def test_intersect_raw_matches_intersect(sphere):
    """The bakes' lean path: same hits, faces, distances and barycentrics, in Embree's own
    types, whatever the chunk size; tfar is consumed (it holds t afterwards)."""
    origins, directions = frozen_rays(seed=5)
    o32, d32 = origins.astype(np.float32), directions.astype(np.float32)
    reference = EmbreeCaster(*sphere).intersect(o32, d32, 0.0, 2.0)
    for chunk in (100_000, 333):
        caster = EmbreeCaster(*sphere, chunk=chunk)
        tfar = np.full(len(o32), 2.0, np.float32)
        face, t, b1, b2 = caster.intersect_raw(o32, d32, tfar)
        hit = face >= 0
        assert face.dtype == np.int32 and t is tfar and b1.dtype == np.float32
        assert np.array_equal(hit, reference[0]) and np.array_equal(face[hit], reference[2][hit])
        assert np.array_equal(t[hit], reference[1][hit].astype(np.float32))
        assert np.array_equal(np.stack([b1, b2], 1)[hit], reference[3][hit].astype(np.float32))
        assert np.all(t[~hit] == 2.0)
        assert caster.rays_cast == len(o32) and caster.embree_cpu_seconds > 0
    with pytest.raises(TypeError):
        caster.intersect_raw(origins, d32, tfar)


def test_packets_give_the_hits_of_single_rays(sphere):
    """intersect_packets / occluded_packets (the light kernel's RTCRayHit16 calls) against the
    single-ray path on the same float32 rays (as (3, N) rows), bit for bit, with a ray count that leaves the last
    packet part-filled (its invalid lanes must not write) and per-ray tfar that stops some rays
    short of the sphere."""
    import numba

    from baker.raycast import intersect_packets, occluded_packets, packet_buffer

    @numba.njit
    def traced(rtc_intersect16, rtc_occluded16, scene, origins, directions, tfar):
        n = origins.shape[1]
        face, b1, b2 = np.full(n + 5, -7, np.int64), np.full(n + 5, 9, np.float32), np.zeros(n + 5, np.float32)
        blocked, back = np.zeros(n + 5, np.bool_), np.ones(n + 5, np.bool_)
        packet = packet_buffer()
        intersect_packets(rtc_intersect16, scene, packet, origins, directions, tfar, n, face, b1, b2, back)
        occluded_packets(rtc_occluded16, scene, packet, origins, directions, tfar, n, blocked)
        return face, b1, b2, blocked, back

    origins, directions = frozen_rays(n=1003, seed=9)
    o32, d32 = origins.astype(np.float32), directions.astype(np.float32)
    far = np.random.default_rng(2).uniform(0.5, 3.0, len(o32)).astype(np.float32)
    caster = EmbreeCaster(*sphere)
    face, b1, b2, blocked, back = traced(caster.intersect16, caster.occluded16, caster.scene, np.ascontiguousarray(o32.T),
                                   np.ascontiguousarray(d32.T), far)
    single_face, _, single_b1, single_b2 = caster.intersect_raw(o32, d32, far.copy())
    n = len(o32)
    assert 100 < np.sum(single_face >= 0) < n - 100  # hits and misses both
    assert np.array_equal(face[:n], single_face) and np.all(face[n:] == -7) and np.all(b1[n:] == 9)
    assert np.array_equal(b1[:n], single_b1) and np.array_equal(b2[:n], single_b2)
    assert np.array_equal(blocked[:n], caster.occluded_raw(o32, d32, far)) and not blocked[n:].any()
    # back: the hit face's normal (right-handed corners) points along the ray; False on a miss
    vertices, faces = sphere
    corners = np.asarray(vertices)[np.asarray(faces)[np.maximum(face[:n], 0)]]
    along = np.einsum("ij,ij->i", np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]), d32) > 0
    hit = face[:n] >= 0
    assert 10 < np.sum(back[:n] & hit) < np.sum(hit) - 10  # rays from inside and outside the sphere
    assert np.array_equal(back[:n], along & hit) and np.all(back[n:])
    assert np.array_equal(blocked[:n], single_face >= 0)
