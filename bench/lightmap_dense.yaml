# configs/lightmap.yaml's courtyard with the dense meshes (Spot's 23k-face remesh, the bunny's 69k
# faces: 92.6k triangles against 7k), for bench_lightmap's rays/s comparison on a scene whose rays
# cost Embree more: `python bench/bench_lightmap.py --rays-only 64 --config bench/lightmap_dense.yaml`.
output: out
jobs:
  - name: lightmap_dense
    type: lightmap
    size: 512
    objects:
      - mesh: ../sample_meshes/ground/ground_plane.obj
        albedo: [0.6, 0.6, 0.6]
      - mesh: ../sample_meshes/spot/spot_highres_remesh.obj
        translate: [-0.8, 0.737, 0]
        rotate: [0, 30, 0]
        albedo: [0.8, 0.5, 0.3]
      - mesh: ../sample_meshes/bunny/stanford-bunny_full.obj
        translate: [0.9, -0.2, 0.3]
        scale: 6
        albedo: [0.7, 0.7, 0.75]
    lights:
      - {type: sun, direction: [-0.4, -0.8, -0.45], irradiance: 3.0, angle: 0.53}
      - {type: rect, position: [1.5, 1.6, 1.2], direction: [-0.5, -0.7, -0.5], size: [0.8, 0.5], radiance: 4.0, color: [1.0, 0.8, 0.6]}
    sky: {color: [0.2, 0.3, 0.5]}
    bounces: 1
    samples: 64
    light_samples: 8
