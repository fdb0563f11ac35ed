# A light map of a small static scene: Spot and the bunny low-poly on a ground plane, under a sun,
# a constant sky and a rect light, one bounce. `baker run configs/lightmap.yaml`; open
# out/lightmap_courtyard/scene.glb in any glTF viewer (the lighting is baked into display.png).
output: out
jobs:
  - name: lightmap_courtyard
    type: lightmap
    size: 512
    objects:
      - mesh: ../sample_meshes/ground/ground_plane.obj
        albedo: [0.6, 0.6, 0.6]
      - mesh: ../sample_meshes/spot/spot_triangulated.obj
        translate: [-0.8, 0.737, 0]
        rotate: [0, 30, 0]
        albedo: [0.8, 0.5, 0.3]
      - mesh: ../sample_meshes/bunny/bunny_low_1k_uv.obj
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
