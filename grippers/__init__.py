"""PBSS's built-in gripper models (MJCF written for PBSS, in the PBSS gripper convention).

The registry that maps names to these files lives in ``pbss_engine.gripper.registry``.
"""

from pathlib import Path

GRIPPER_DIR = Path(__file__).resolve().parent
