# The README's main job: Crane's Spot, authored UVs kept, high-poly remesh projected onto it.
output: out
jobs:
  - name: spot
    type: bake
    low: ../sample_meshes/spot/spot_triangulated.obj
    high: ../sample_meshes/spot/spot_highres_remesh.obj
    uv: {method: keep}
    size: 1024
