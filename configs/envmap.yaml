# Image-based lighting from a Poly Haven panorama with an unclipped sun (the hard case for SH9).
output: out
jobs:
  - name: rooitou_park
    type: envmap
    source: ../tests/data/hdri/rooitou_park_1k.hdr
    cube: {size: 256}
    sphere: {size: 256}
    irradiance: {method: auto}
    specular: {size: 256}       # 9 mips, roughness = mip / 8 (glTF-IBL-Sampler)
    brdf_lut: {}
    ktx2: true
