"""A parallel-jaw gripper built from the paper's finger dimensions and opening.

The PBSS-GPD paper describes a gripper to its sampler by the finger's height, width and depth and
the distance between the fingers; :func:`parallel_jaw_mjcf` turns those numbers into a gripper in
the PBSS convention (the same structure as ``grippers/franka_hand.xml``): body ``g_ref`` at the
closed pads' midpoint, +Z from the fingertips to the palm, fingers closing along ±Y, a
force-limited ``finger_actuator`` (0 open … 255 closed) and the ``lift`` slide. Each finger is one
box, its whole inner face the pad.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import asdict, dataclass
from pathlib import Path

from pbss_engine.errors import GripperError
from pbss_engine.fileio import atomic_write_bytes

_LIMITS_M = (0.001, 0.5)  # every length: 1 mm to 50 cm


@dataclass(frozen=True)
class JawDimensions:
    """The paper's gripper description. Lengths in metres, force in newtons."""

    finger_height: float  # finger extent along X (across the closing direction)
    finger_width: float  # finger thickness along Y (the closing direction)
    finger_depth: float  # finger length along Z, fingertip to palm
    opening: float  # inner distance between the fingers, fully open
    force_n: float = 70.0  # grasping force pressed by each finger

    def __post_init__(self) -> None:
        lo, hi = _LIMITS_M
        for name in ("finger_height", "finger_width", "finger_depth", "opening"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v) or not lo <= v <= hi:
                raise GripperError(f"gripper {name} must be a length in metres between {lo} and {hi}, got {v!r}")
        if not isinstance(self.force_n, (int, float)) or not math.isfinite(self.force_n) or not 0 < self.force_n <= 2000:
            raise GripperError(f"gripper force_n must be a force in newtons in (0, 2000], got {self.force_n!r}")

    @property
    def name(self) -> str:
        """A name that is the same for the same dimensions."""
        key = repr(sorted(asdict(self).items())).encode()
        return f"parallel_jaw_{hashlib.sha256(key).hexdigest()[:10]}"


def parallel_jaw_mjcf(dims: JawDimensions) -> str:
    """The standardised MJCF of a parallel jaw with ``dims``."""
    h, w, d = dims.finger_height / 2, dims.finger_width / 2, dims.finger_depth / 2
    travel = dims.opening / 2  # each finger's travel from closed to fully open
    kp = 100.0 * dims.force_n  # the servo saturates at the force limit within 2 cm of its target
    target_open, target_closed = travel + 0.005, -0.025  # beyond both joint limits
    gain = -kp * (target_open - target_closed) / 255.0
    palm = (max(h + 0.005, 0.02), travel + 2 * w + 0.005, 0.02)
    return f"""<mujoco model="{dims.name}">
  <!-- built by PBSS from finger height {dims.finger_height:g} m, width {dims.finger_width:g} m, depth
       {dims.finger_depth:g} m, opening {dims.opening:g} m, {dims.force_n:g} N per finger -->
  <compiler angle="radian" autolimits="true"/>
  <custom>
    <numeric name="pbss_frame:tcp" data="0 0 0 0 0 1 0"/>
    <text name="pbss_frame_doc:tcp" data="the tool centre point: origin at the closed pad midpoint, +Z the approach, fingers closing along Y"/>
    <numeric name="pbss_frame:flange" data="0 0 {d + 2 * palm[2]:.6g} 0 0 1 0"/>
    <text name="pbss_frame_doc:flange" data="the palm's top face (where the hand mounts): +Z the approach, fingers closing along Y, the pad midpoint {d + 2 * palm[2]:.6g} m along +Z"/>
  </custom>
  <option integrator="implicitfast" cone="elliptic" impratio="30"/>
  <default>
    <default class="pbss_gripper">
      <geom type="box" friction="0.1 0.005 0.0001" solref="0.004 1" solimp="0.99 0.999 0.001"
        rgba="0.92 0.92 0.94 1"/>
      <default class="finger">
        <joint type="slide" range="0 {travel:.6g}" armature="0.5" damping="200" solreflimit="0.004 1"
          solimplimit="0.99 0.999 0.001"/>
      </default>
    </default>
  </default>
  <worldbody>
    <body name="g_ref" childclass="pbss_gripper" gravcomp="1">
      <joint name="lift" type="slide" axis="0 0 1" range="0 0.1" damping="20" armature="0.5"/>
      <inertial mass="0.73" pos="0 0 {d + palm[2]:.6g}" diaginertia="0.0025 0.001 0.0017"/>
      <site name="pad_center" pos="0 0 0" size="0.002" rgba="1 0 0 1" group="4"/>
      <geom name="palm" size="{palm[0]:.6g} {palm[1]:.6g} {palm[2]:.6g}" pos="0 0 {d + palm[2]:.6g}"/>
      <body name="left_finger" gravcomp="1">
        <inertial mass="0.015" pos="0 {w:.6g} 0" diaginertia="2.4e-6 2.4e-6 7.5e-7"/>
        <joint name="finger_left" class="finger" axis="0 1 0"/>
        <geom name="left_pad" size="{h:.6g} {w:.6g} {d:.6g}" pos="0 {w:.6g} 0" rgba="0.25 0.25 0.25 1"/>
      </body>
      <body name="right_finger" gravcomp="1">
        <inertial mass="0.015" pos="0 {-w:.6g} 0" diaginertia="2.4e-6 2.4e-6 7.5e-7"/>
        <joint name="finger_right" class="finger" axis="0 -1 0"/>
        <geom name="right_pad" size="{h:.6g} {w:.6g} {d:.6g}" pos="0 {-w:.6g} 0" rgba="0.25 0.25 0.25 1"/>
      </body>
    </body>
  </worldbody>
  <contact>
    <exclude body1="left_finger" body2="right_finger"/>
  </contact>
  <tendon>
    <fixed name="opening">
      <joint joint="finger_left" coef="0.5"/>
      <joint joint="finger_right" coef="0.5"/>
    </fixed>
  </tendon>
  <equality>
    <joint name="finger_mimic" joint1="finger_left" joint2="finger_right" solref="0.004 1" solimp="0.95 0.99 0.001"/>
  </equality>
  <actuator>
    <general name="finger_actuator" tendon="opening" ctrlrange="0 255" forcerange="{-2 * dims.force_n:.6g} {2 * dims.force_n:.6g}"
      gainprm="{gain:.8g} 0 0" biastype="affine" biasprm="{kp * target_open:.8g} {-kp:.8g} 0"/>
    <position name="lift_actuator" joint="lift" ctrlrange="0 0.1" kp="3000" kv="150"/>
  </actuator>
</mujoco>
"""


def write_parallel_jaw(dims: JawDimensions, folder: Path) -> Path:
    """Write the jaw's MJCF as ``folder/<name>.xml`` (the same file for the same dimensions); a run
    gives that path as its gripper."""
    path = Path(folder) / f"{dims.name}.xml"
    if not path.is_file():
        atomic_write_bytes(path, parallel_jaw_mjcf(dims).encode())
    return path
