"""Environment maps: projections, area-weighted resampling, irradiance, GGX specular mips, BRDF LUT, KTX2.

The job entry point is ``baker.envmap.job.run_envmap_job``; every other module is functions on arrays.
"""
