# The README's main job: Crane's Spot, authored UVs kept, the high-poly remesh projected onto it.
# The remesh lies up to 3.8% of the diagonal from the low-poly, so the rays reach 4% each way.
# Its file normals (vn) are its face normals: the default, high_normals: file, would bake the facets
# (and the report warns so); smooth shades the remesh smooth.
output: out
jobs:
  - name: spot
    type: bake
    low: ../sample_meshes/spot/spot_triangulated.obj
    high: ../sample_meshes/spot/spot_highres_remesh.obj
    uv: {method: keep}
    size: 1024
    ray: {front: 4%, back: 4%}
    maps:
      normal: {space: tangent, convention: opengl, format: png16, high_normals: smooth}
