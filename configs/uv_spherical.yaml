# uv.method: spherical: longitude/latitude of the direction from the bounding-box centre.
output: out
jobs:
  - name: spot_spherical
    type: bake
    low: ../sample_meshes/spot/spot_triangulated.obj
    size: 1024
    uv: {method: spherical}
  # the seed's sphere-normal formula, kept for comparison: front and back share UVs (see its report)
  - name: spot_spherical_asin
    type: bake
    low: ../sample_meshes/spot/spot_triangulated.obj
    size: 1024
    uv: {method: spherical, projection: asin}
