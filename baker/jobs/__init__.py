"""The job types a config can list, one module each; JOB_TYPES is the table the config, pipeline,
verify and CLI read (docs/architecture.md)."""

from baker.jobs import bake, envmap, lightmap
from baker.registry import JobType

JOB_TYPES: dict[str, JobType] = {module.JOB_TYPE.name: module.JOB_TYPE for module in (bake, envmap, lightmap)}
