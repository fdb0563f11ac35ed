"""Environment maps: projections, area-weighted resampling, irradiance, GGX specular mips, BRDF LUT, KTX2.

The job type is ``baker.jobs.envmap`` (its config, ``run_envmap_job`` and verify); every module here is functions on arrays.
"""
