"""satavoid: reproducible pipeline for autonomous satellite collision avoidance."""

__version__ = "0.1.0"
