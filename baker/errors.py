"""One exception family. Every message names where the problem is: a file, a YAML path, a mesh."""


class BakerError(Exception):
    """Base of every error baker reports to the user (exit code 1 in a job, 2 for config)."""


class ConfigError(BakerError):
    """The YAML config is invalid; the message names the YAML path (e.g. ``jobs[1].uv.method``)."""


class MeshError(BakerError):
    """A mesh file is missing, unreadable or defective; the message names the file and the defect."""


class ImageError(BakerError):
    """An image file is missing, unreadable or could not be written; the message names the file."""


class UnwrapError(BakerError):
    """UV generation failed (e.g. xatlas crashed or timed out); the message names the mesh and alternatives."""
