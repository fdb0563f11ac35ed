# uv.method: spherical: longitude/latitude of the direction from the bounding-box centre.
# It suits meshes that are star-shaped about the centre. Spot is not (ears, horns, legs: rays from the
# centre cross the surface more than once), so 3.8% of its texels overlap: the report warns, and
# `baker run --verify` fails both jobs on uv_overlap_fraction, as it should.
output: out
jobs:
  - name: spot_spherical
    type: bake
    low: ../sample_meshes/spot/spot_triangulated.obj
    size: 1024
    uv: {method: spherical}
  # the seed's sphere-normal formula, kept for comparison: front and back share UVs (100% overlap)
  - name: spot_spherical_asin
    type: bake
    low: ../sample_meshes/spot/spot_triangulated.obj
    size: 1024
    uv: {method: spherical, projection: asin}
