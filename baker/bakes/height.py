"""Height and displacement maps: the projection's signed distances, stored two ways.

Both come from `baker.bakes.normal.project(..., distance=True)`, from the same rays as the normal
map (no extra rays): per texel, the signed distance d from the low-poly surface to the chosen
high-poly hit along the low-poly's interpolated normal, in mesh units, positive outward (see the
RAY RULES there for 'nearest', 'first' and cages), averaged over the texel's hitting sub-samples,
missed texels filled from neighbours and `padding` rings of dilation, like the normal map.

- Displacement: d itself, float32 in mesh units (written as a float EXR by the caller; a shader
  displaces P' = P + d N).
- Height: d normalised to [0, 1], pixel = (d - lo) / (hi - lo), with the range (lo, hi) in mesh
  units recorded next to the image (metadata, report) so a shader recovers d = lo + pixel (hi - lo).
  By default the range is the covered texels' own min and max; a user-given range (shared by a
  set of assets so they use one scale) clips what falls outside it, and the clipped texels are
  counted.
"""

import numpy as np


def encode_height(distance, covered, *, range=None):
    """Normalise signed distances to [0, 1] for a height map.

    distance : (H, W) float, signed distances in mesh units (project's ``distance``).
    covered  : (H, W) bool, the texels whose distances define the range (the UV layout's texels;
               padding and background texels are clipped into it).
    range    : None (the covered texels' min and max) or (lo, hi) in mesh units, lo < hi.
    Returns pixels (H, W) float32 in [0, 1], (lo, hi) float mesh units with d = lo + pixel (hi - lo),
    and clipped_texels (int): covered texels whose distance lies outside (lo, hi) (0 for the
    default range). A flat map (lo == hi) encodes as 0.
    """
    distance = np.asarray(distance, dtype=np.float64)
    covered = np.asarray(covered, dtype=bool)
    if distance.shape != covered.shape or distance.ndim != 2:
        raise ValueError(f"encode_height: distance {distance.shape} and covered {covered.shape} "
                         f"must be the same (H, W)")
    values = distance[covered]
    if not np.all(np.isfinite(values)):
        raise ValueError("encode_height: covered distances must be finite")
    if range is None:
        lo, hi = (float(values.min()), float(values.max())) if len(values) else (0.0, 0.0)
        clipped = 0
    else:
        lo, hi = (float(x) for x in range)
        if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
            raise ValueError(f"encode_height: range must be finite (lo, hi) with lo < hi "
                             f"(got {range!r})")
        clipped = int(np.count_nonzero((values < lo) | (values > hi)))
    if hi > lo:
        pixels = np.clip((distance - lo) / (hi - lo), 0.0, 1.0)
    else:
        pixels = np.zeros_like(distance)
    return pixels.astype(np.float32), (lo, hi), clipped
