# uv.method: keep: the bunny low-poly's authored (Blender Smart UV Project) UVs.
output: out
jobs:
  - name: bunny_keep
    type: bake
    low: ../sample_meshes/bunny/bunny_low_1k_uv.obj
    high: ../sample_meshes/bunny/stanford-bunny_full.obj
    uv: {method: keep}
    size: 1024
