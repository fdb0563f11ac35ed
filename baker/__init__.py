"""baker: headless, reproducible asset baking."""

__version__ = "0.1.0"
