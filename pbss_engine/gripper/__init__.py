"""Grippers: the registry of MJCF hands, their measured geometry, conventional frames, and hands built from the paper's finger dimensions."""
