"""xatlas on face clusters (uv.clusters): the crash case unwraps, clusters map back to the input,
reruns are identical, one cluster is the one-mesh unwrap; the UV distortion measures' closed forms."""

import numpy as np
import pytest
import trimesh
from pydantic import ValidationError

from baker.io.mesh import load_mesh
from baker.lowpoly import low_normals
from baker.mesh import interior_edges, smooth_patches
from baker.texels import uv_overlap_stats
from baker.unwrap import (UVXatlas, auto_clusters, cluster_faces, count_uv_charts, folded_uv_faces, unwrap_xatlas,
                          uv_distortion)
from fixtures import SAMPLES, arrays, grid

PACK = {"resolution": 512, "padding": 2}


def test_the_crashing_icosphere_unwraps_in_clusters():
    """icosphere(6), 81,920 faces, segfaults in PackCharts as one xatlas mesh (DESIGN.md); with
    clusters: auto it unwraps: no texel claimed twice, every UV in [0, 1], every face its own."""
    sphere = trimesh.creation.icosphere(subdivisions=6)
    result = unwrap_xatlas(sphere.vertices, sphere.faces, chart={}, pack={"resolution": 1024, "padding": 4},
                           timeout_s=300, clusters="auto")
    assert result.counts["xatlas_clusters"] == auto_clusters(81920) > 1
    assert "xatlas_crashed_clusters" not in result.counts
    np.testing.assert_array_equal(result.vertex_map[result.faces], sphere.faces)
    assert result.uv.min() >= 0.0 and result.uv.max() <= 1.0
    assert uv_overlap_stats(result.uv, result.faces, 1024, 1024)["overlap_fraction"] == 0.0
    assert result.counts["xatlas_charts"] >= result.counts["xatlas_clusters"]


def test_a_crash_retries_with_twice_the_clusters_and_folds_with_twice_again():
    """The same icosphere as one mesh (clusters: 1) crashes the child; the caller survives and
    retries with 2 clusters, whose hemispheres xatlas folds over themselves (thousands of UV
    triangles wound backwards; 4 and 8 clusters fold too); that retries with auto's count, which
    unwraps cleanly: no folded face, no texel claimed twice; the counts say both."""
    sphere = trimesh.creation.icosphere(subdivisions=6)
    result = unwrap_xatlas(sphere.vertices, sphere.faces, chart={}, pack={"resolution": 1024, "padding": 4},
                           timeout_s=300, clusters=1)
    assert result.counts["xatlas_crashed_clusters"] == 1 and result.counts["xatlas_folded_clusters"] == 2
    assert result.counts["xatlas_clusters"] == auto_clusters(81920) and "uv_folded_faces" not in result.counts
    np.testing.assert_array_equal(result.vertex_map[result.faces], sphere.faces)
    assert folded_uv_faces(result.faces, result.uv) == 0
    assert uv_overlap_stats(result.uv, result.faces, 1024, 1024)["overlap_fraction"] == 0.0


def test_a_child_that_cannot_start_fails_at_once_without_a_retry():
    """From a script on standard input the xatlas child cannot start (it imports the main script):
    the unwrap fails with that reason, and does not retry as after a crash (other clusters would
    give another atlas)."""
    import subprocess
    import sys

    script = ("import numpy as np\nfrom baker.unwrap import unwrap_xatlas\n"
              "from baker.errors import UnwrapError\n"
              "p = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0.]]); f = np.array([[0, 1, 2], [1, 3, 2]])\n"
              "try:\n    unwrap_xatlas(p, f, chart={}, pack={}, timeout_s=60)\n"
              "except UnwrapError as e:\n    print(e)\n")
    done = subprocess.run([sys.executable, "-"], input=script, capture_output=True, text=True, timeout=120)
    assert "xatlas could not start a child process" in done.stdout and "in 1 cluster." in done.stdout, done
    assert "after a crash" not in done.stdout


def test_folded_faces_are_those_wound_against_their_chart():
    """A 4x4 grid as one chart (0 folded); its top row's v mirrored about the row's lower edge makes
    those 8 triangles overlap the row beneath while still sharing its edge (8 folded); a second,
    separate chart wound the other way as a whole is not folded; zero-area triangles are not counted."""
    mesh = grid(4)
    faces, uv = mesh["faces"], mesh["positions"][:, :2].copy()
    assert folded_uv_faces(faces, uv) == 0
    top = uv[:, 1].max()
    below = np.unique(uv[:, 1])[-2]
    folded = uv.copy()
    folded[np.isclose(uv[:, 1], top), 1] = 2 * below - top
    assert folded_uv_faces(faces, folded) == 8
    mirrored = np.vstack([uv, uv * [-1, 1] + [3, 0]])  # the same grid again, mirrored in u: its own chart
    assert folded_uv_faces(np.vstack([faces, faces + len(uv)]), mirrored) == 0
    flat = uv.copy()
    flat[:, 1] = 0.0
    assert folded_uv_faces(faces, flat) == 0


def test_cluster_uvs_reproduce_the_mesh_faces():
    """Clusters of a hard-surface part (its hard-edge patches moved apart as well): every output face
    is its input face through vertex_map, in input order; no chart crosses a cluster or a hard edge."""
    mesh, normals, _, _ = low_normals(load_mesh(SAMPLES / "featuretype" / "featuretype.STL"), "auto_sharp")
    patches = smooth_patches(mesh.positions, mesh.faces, normals)
    assert patches.max() > 10
    result = unwrap_xatlas(mesh.positions, mesh.faces, chart={}, pack=PACK, timeout_s=300, patches=patches, clusters=6)
    assert result.counts["xatlas_clusters"] == 6
    np.testing.assert_array_equal(result.vertex_map[result.faces], mesh.faces)
    assert result.uv.min() >= 0.0 and result.uv.max() <= 1.0
    labels = cluster_faces(mesh.positions, mesh.faces, 6)
    # no output vertex is shared by two clusters or two patches: charts never cross them
    for label in (labels, patches):
        owner = np.full(len(result.uv), -1)
        owner[result.faces.reshape(-1)] = np.repeat(label, 3)
        assert np.array_equal(owner[result.faces], np.repeat(label[:, None], 3, axis=1))
    assert count_uv_charts(result.faces, result.uv) == result.counts["xatlas_charts"]


def test_cluster_reruns_are_bit_identical():
    sphere = trimesh.creation.icosphere(subdivisions=4)
    first, second = (unwrap_xatlas(sphere.vertices, sphere.faces, chart={}, pack=PACK, timeout_s=300, clusters=4)
                     for _ in range(2))
    assert first.uv.tobytes() == second.uv.tobytes()
    np.testing.assert_array_equal(first.faces, second.faces)
    np.testing.assert_array_equal(first.vertex_map, second.vertex_map)


def test_one_cluster_is_the_one_mesh_unwrap():
    """clusters: 1 gives exactly what one xatlas mesh gives (xatlas called here, in-process, on a
    mesh too small to crash it), v flipped to baker's bottom-left origin. The sphere is scaled to a
    mean edge length near 1, where unwrap_xatlas hands xatlas the positions unscaled."""
    import xatlas

    sphere = trimesh.creation.icosphere(subdivisions=3)
    sphere.vertices *= 8.0  # mean edge 0.15 x 8 = 1.2: unwrap_xatlas scales by 1
    atlas = xatlas.Atlas()
    atlas.add_mesh(sphere.vertices.astype(np.float32), sphere.faces.astype(np.uint32))
    pack = xatlas.PackOptions()
    pack.resolution, pack.padding = PACK["resolution"], PACK["padding"]
    atlas.generate(chart_options=xatlas.ChartOptions(), pack_options=pack)
    xref, faces, uv = atlas[0]
    result = unwrap_xatlas(sphere.vertices, sphere.faces, chart={}, pack=PACK, timeout_s=300, clusters=1)
    np.testing.assert_array_equal(result.vertex_map, xref)
    np.testing.assert_array_equal(result.faces, faces)
    np.testing.assert_array_equal(result.uv, np.column_stack([uv[:, 0], 1.0 - uv[:, 1].astype(np.float64)]))
    assert result.counts["xatlas_clusters"] == 1 and result.counts["xatlas_charts"] == atlas.chart_count


def test_cluster_faces_are_compact_balanced_and_smoothed():
    """On a uniform sphere: N non-empty clusters of about equal area, each connected; the boundary
    smoothing never lengthens the cluster boundaries (the seams clusters add)."""
    sphere = trimesh.creation.icosphere(subdivisions=4)
    positions, faces = sphere.vertices, sphere.faces
    corners_a, corners_b = interior_edges(faces)
    flat = positions[faces.reshape(-1)]
    length = np.linalg.norm(flat[corners_a[:, 0]] - flat[corners_a[:, 1]], axis=1)

    def boundary(labels):
        return length[labels[corners_a[:, 0] // 3] != labels[corners_b[:, 0] // 3]].sum()

    smoothed, raw = cluster_faces(positions, faces, 8), cluster_faces(positions, faces, 8, smoothing=0)
    for labels in (smoothed, raw):
        sizes = np.bincount(labels)
        assert len(sizes) == 8 and sizes.max() < 2 * sizes.min()  # about equal area (uniform faces)
    assert boundary(smoothed) <= boundary(raw)
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    same = smoothed[corners_a[:, 0] // 3] == smoothed[corners_b[:, 0] // 3]
    a, b = corners_a[same, 0] // 3, corners_b[same, 0] // 3
    graph = coo_matrix((np.ones(len(a)), (a, b)), shape=(len(faces),) * 2)
    assert connected_components(graph, directed=False)[0] == 8  # each cluster one piece
    np.testing.assert_array_equal(cluster_faces(positions, faces, 1), 0)
    # two coincident copies: every edge has four faces (non-manifold), none counts as shared
    doubled = cluster_faces(np.concatenate([positions, positions]), np.concatenate([faces, faces + len(positions)]), 8)
    assert len(np.bincount(doubled)) == 8


def test_auto_clusters_and_the_option():
    assert auto_clusters(1000) == 1 and auto_clusters(11999) == 1
    assert auto_clusters(69451) == 18 and auto_clusters(200000) == 50
    assert UVXatlas(method="xatlas").clusters == "auto"
    assert UVXatlas(method="xatlas", clusters=8).clusters == 8
    for bad in (0, "many", 1.5):
        with pytest.raises(ValidationError):
            UVXatlas(method="xatlas", clusters=bad)


def test_uv_distortion_closed_forms():
    """A flat grid: UV = the positions scaled is an isometry (L2 stretch 1, no angle change); UV with
    u doubled has Jacobian columns (1/2, 0, 0) and (0, 1, 0), so L2^2 = (1/4 + 1)/2 = 0.625, scaled
    by UV area / surface area = 2: stretch sqrt(1.25); each right isosceles triangle's 45 degree
    angles become atan(1/2) and 90 - atan(1/2): mean change (2/3)(45 - atan(1/2) degrees)."""
    positions, faces, uv = arrays(grid(2))
    iso = uv_distortion(positions, faces, 0.5 * positions[:, :2])
    assert iso["uv_stretch_l2"] == pytest.approx(1.0, abs=1e-12)
    assert iso["uv_angle_distortion_deg"] == pytest.approx(0.0, abs=1e-6)
    assert iso["uv_seam_length_ratio"] == 0.0
    wide = uv_distortion(positions, faces, positions[:, :2] * [2.0, 1.0])
    assert wide["uv_stretch_l2"] == pytest.approx(np.sqrt(1.25), rel=1e-12)
    assert wide["uv_angle_distortion_deg"] == pytest.approx(2 / 3 * (45 - np.degrees(np.arctan(0.5))), rel=1e-9)

    # the right half's faces on their own vertices, moved in UV: one seam, the line x = 0.5 (length 1),
    # over every edge of the 2 x 2 grid: 12 axis-aligned edges of length 1/2 and 4 diagonals of sqrt(2)/2
    right = positions[faces].mean(axis=1)[:, 0] > 0.5
    used = np.unique(faces[right])
    moved = np.full(len(positions), -1)
    moved[used] = len(positions) + np.arange(len(used))
    split_faces = np.where(right[:, None], moved[faces], faces)
    split_positions = np.concatenate([positions, positions[used]])
    split_uv = np.concatenate([uv, uv[used] + [0.1, 0.0]])
    seams = uv_distortion(split_positions, split_faces, split_uv)
    assert seams["uv_seam_length_ratio"] == pytest.approx(1.0 / (6.0 + 2.0 * np.sqrt(2.0)), rel=1e-12)


def test_groups_are_separate_xatlas_meshes():
    """The light map's objects (groups): two coincident spheres, each its own xatlas mesh (xatlas
    would weld them as one), each clustered on its own: no output vertex shared across groups."""
    sphere = trimesh.creation.icosphere(subdivisions=2)
    positions = np.concatenate([sphere.vertices, sphere.vertices])
    faces = np.concatenate([sphere.faces, sphere.faces + len(sphere.vertices)])
    groups = np.repeat([0, 1], len(sphere.faces))
    one = unwrap_xatlas(positions, faces, chart={}, pack=PACK, timeout_s=300, groups=groups)
    assert one.counts["xatlas_clusters"] == 2  # auto: 1 per group of 320 faces
    two = unwrap_xatlas(positions, faces, chart={}, pack=PACK, timeout_s=300, groups=groups, clusters=2)
    assert two.counts["xatlas_clusters"] == 4
    for result in (one, two):
        np.testing.assert_array_equal(result.vertex_map[result.faces], faces)
        assert not np.intersect1d(np.unique(result.faces[groups == 0]), np.unique(result.faces[groups == 1])).size
        assert uv_overlap_stats(result.uv, result.faces, 512, 512)["overlap_fraction"] == 0.0


def test_a_fit_packs_again_in_the_same_child_as_two_unwraps_would():
    """xatlas sizes its atlas by an estimate and overshoots the asked resolution: with ``fit`` the child
    packs a fresh atlas at the resolution that fits, the same layout as a second unwrap asked for it,
    scaled uniformly into the fit (what that packing left over)."""
    sphere = trimesh.creation.icosphere(subdivisions=3)
    pack = {"resolution": 256, "padding": 2}
    first = unwrap_xatlas(sphere.vertices, sphere.faces, chart={}, pack=pack, timeout_s=120)
    scale = min(256 / first.counts["atlas_width"], 256 / first.counts["atlas_height"])
    assert scale < 0.97, first.counts  # the overshoot this is for
    second = unwrap_xatlas(sphere.vertices, sphere.faces, chart={}, pack=dict(pack, resolution=int(256 * scale)),
                           timeout_s=120)
    fitted = unwrap_xatlas(sphere.vertices, sphere.faces, chart={}, pack=pack, timeout_s=120, fit=(256, 256))
    assert fitted.counts["xatlas_refit"] == 1 and "xatlas_refit" not in second.counts
    assert np.array_equal(fitted.faces, second.faces)
    w, h = second.counts["atlas_width"], second.counts["atlas_height"]
    scale = min(256 / w, 256 / h)
    assert fitted.counts["atlas_scale"] == round(scale, 4) and max(w, h) * scale == pytest.approx(256)
    expected = np.stack([second.uv[:, 0] * w * scale / 256, 1.0 - (1.0 - second.uv[:, 1]) * h * scale / 256], axis=1)
    assert np.array_equal(fitted.uv, expected)


def test_small_charts_keep_the_density_of_large_ones_in_clusters():
    """xatlas can only give a mesh's charts packed, each stretched axis by axis to whole texels; made
    at 1 texel per unit (about a mean edge), a box face of 1.3 x 1.9 units came out 2 x 2 and the
    boxes beside an icosphere(5) (the clustered path, 6 clusters) 1.29x as dense as the sphere. At
    600 texels per metre a box face is ~24 texels across, so the pack's own rounding is <= ~4% per
    axis: the boxes' density is the sphere's within 8%, and the sphere's is the one asked for
    (the median over each object's faces; the layout is fixed, so these are exact reruns)."""
    parts = [trimesh.creation.icosphere(subdivisions=5)]
    for k in range(8):
        box = trimesh.creation.box([0.04, 0.06, 0.028])
        box.apply_translation([1.3 + 0.2 * k, 0.1 * k, 0.0])
        parts.append(box)
    labels = np.concatenate([np.full(len(part.faces), k) for k, part in enumerate(parts)])
    mesh = trimesh.util.concatenate(parts)
    positions, faces = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    result = unwrap_xatlas(positions, faces, chart={}, pack={"resolution": 4096, "padding": 2, "texels_per_unit": 600.0},
                           timeout_s=300, clusters="auto")
    assert result.counts["xatlas_clusters"] == 6
    uv = result.uv * [result.counts["atlas_width"], result.counts["atlas_height"]]  # texels
    corners, texels = positions[result.vertex_map][result.faces], uv[result.faces]
    area = 0.5 * np.linalg.norm(np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]), axis=1)
    a, b = texels[:, 1] - texels[:, 0], texels[:, 2] - texels[:, 0]
    density = np.sqrt(0.5 * np.abs(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]) / area)  # texels per metre
    sphere, boxes = np.median(density[labels == 0]), np.median(density[labels > 0])
    assert sphere == pytest.approx(600.0, rel=0.03)
    assert 1.0 <= boxes / sphere <= 1.08, (boxes, sphere)


def test_the_clustered_atlas_does_not_depend_on_the_core_count(tmp_path):
    """Spot's remesh (23k faces) in 6 clusters: its charts are made in one xatlas child per core,
    then packed together; on one core (a child process pinned with taskset) the atlas is the same,
    bit for bit, and it is a valid unwrap (faces map back, no texel claimed twice, no fold)."""
    import hashlib
    import subprocess
    import sys

    script = tmp_path / "unwrap_one_core.py"
    script.write_text(
        "import hashlib, sys\n"
        "from baker.io.mesh import load_mesh\n"
        "from baker.unwrap import unwrap_xatlas\n"
        "if __name__ == '__main__':\n"
        "    mesh = load_mesh(sys.argv[1])\n"
        "    result = unwrap_xatlas(mesh.positions, mesh.faces, chart={}, pack={'resolution': 512, 'padding': 2},\n"
        "                           timeout_s=300, clusters=6)\n"
        "    print(hashlib.sha256(result.uv.tobytes() + result.faces.tobytes() + result.vertex_map.tobytes()).hexdigest())\n")
    path = SAMPLES / "spot" / "spot_highres_remesh.obj"
    mesh = load_mesh(path)
    result = unwrap_xatlas(mesh.positions, mesh.faces, chart={}, pack={"resolution": 512, "padding": 2}, timeout_s=300,
                           clusters=6)
    np.testing.assert_array_equal(result.vertex_map[result.faces], mesh.faces)
    assert folded_uv_faces(result.faces, result.uv) == 0
    assert uv_overlap_stats(result.uv, result.faces, 512, 512)["overlap_fraction"] == 0.0
    here = hashlib.sha256(result.uv.tobytes() + result.faces.tobytes() + result.vertex_map.tobytes()).hexdigest()
    one_core = subprocess.run(["taskset", "-c", "0", sys.executable, str(script), str(path)], capture_output=True,
                              text=True, check=True)
    assert one_core.stdout.strip() == here
