"""PBSS engine: physics-based self-supervised grasp pose detection (library, no visualisation)."""

__version__ = "0.1.0"
