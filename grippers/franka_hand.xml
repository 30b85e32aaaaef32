<!--
  PBSS built-in model of the Franka Emika Panda Hand, written for PBSS (not derived from vendor
  files). Primitive collision boxes sized from the real hand: fingers 21 mm wide, pads 17 x 17 mm,
  fingertip 47 mm below the palm, each finger travels 0-40 mm (80 mm opening), 70 N continuous
  grasping force.

  PBSS gripper convention: body g_ref; with the fingers closed the midpoint of the pads is at its
  origin; +Z points from the fingertips to the palm; the fingers close along +-Y.
  finger_actuator: ctrl 0 = fully open, 255 = fully closed (force-limited position servo whose
  target lies beyond both joint limits, so a closed grip always presses with the full force).
  lift (slide, +Z, 0-0.10 m) with lift_actuator.
-->
<mujoco model="franka_hand">
  <compiler angle="radian" autolimits="true"/>
  <option integrator="implicitfast" cone="elliptic" impratio="30"/>
  <default>
    <default class="pbss_gripper">
      <geom type="box" friction="0.1 0.005 0.0001" solref="0.004 1" solimp="0.99 0.999 0.001"
        rgba="0.92 0.92 0.94 1"/>
      <default class="pad">
        <geom rgba="0.25 0.25 0.25 1"/>
      </default>
      <default class="finger">
        <joint type="slide" range="0 0.04" armature="0.5" damping="200" solreflimit="0.004 1" solimplimit="0.99 0.999 0.001"/>
      </default>
    </default>
  </default>

  <!--
    Conventional frames this hand is used with, for `pbss validate` and `pbss export`: each
    numeric pbss_frame:NAME is the pose of g_ref in frame NAME (x y z [m], quaternion w x y z), so
    a grasp T (frame NAME in the object) is T @ that pose in g_ref. pbss_formats says which frame
    each file format uses with this hand (docs/interchange.md).
  -->
  <custom>
    <text name="pbss_description" data="Franka Emika Panda Hand"/>
    <numeric name="pbss_frame:acronym" data="0 0 0.1034 0 0.7071067811865476 0.7071067811865476 0"/>
    <text name="pbss_frame_doc:acronym" data="ACRONYM's Panda hand frame (panda_hand): origin at the hand, +Z the approach, fingers closing along X, the pad midpoint 0.1034 m along +Z"/>
    <text name="pbss_formats" data="acronym=acronym graspgen=acronym mgg=acronym"/>
  </custom>

  <worldbody>
    <body name="g_ref" childclass="pbss_gripper" gravcomp="1">
      <joint name="lift" type="slide" axis="0 0 1" range="0 0.1" damping="20" armature="0.5"/>
      <inertial mass="0.73" pos="0 0 0.08" diaginertia="0.0025 0.001 0.0017"/>
      <site name="pad_center" pos="0 0 0" size="0.002" rgba="1 0 0 1" group="4"/>
      <geom name="palm" size="0.0316 0.102 0.035" pos="0 0 0.0724"/>
      <body name="left_finger" gravcomp="1">
        <inertial mass="0.015" pos="0 0.01 0.015" diaginertia="2.4e-6 2.4e-6 7.5e-7"/>
        <joint name="finger_left" class="finger" axis="0 1 0"/>
        <geom name="left_pad" class="pad" size="0.0085 0.004 0.0085" pos="0 0.004 0"/>
        <geom name="left_finger_body" size="0.0105 0.0075 0.0234" pos="0 0.0115 0.014"/>
      </body>
      <body name="right_finger" gravcomp="1">
        <inertial mass="0.015" pos="0 -0.01 0.015" diaginertia="2.4e-6 2.4e-6 7.5e-7"/>
        <joint name="finger_right" class="finger" axis="0 -1 0"/>
        <geom name="right_pad" class="pad" size="0.0085 0.004 0.0085" pos="0 -0.004 0"/>
        <geom name="right_finger_body" size="0.0105 0.0075 0.0234" pos="0 -0.0115 0.014"/>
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
    <joint name="finger_mimic" joint1="finger_left" joint2="finger_right" solref="0.004 1"
      solimp="0.95 0.99 0.001"/>
  </equality>

  <!--
    Tendon length L = per-finger opening [m]. Target = 0.045 - ctrl * 0.07 / 255 (beyond both
    limits); force = kp (target - L), kp 7000 N/m; the damping sits in the joints (200 N s/m each,
    integrated implicitly: actuator damping this stiff chatters once the force clamps; the
    joints' armature keeps damping * timestep / armature < 1, without which the pads chatter
    against a held object), clamped to
    +-140 N on the tendon = 70 N pressed by each finger.
  -->
  <actuator>
    <general name="finger_actuator" tendon="opening" ctrlrange="0 255" forcerange="-140 140"
      gainprm="-1.92156863 0 0" biastype="affine" biasprm="315 -7000 0"/>
    <position name="lift_actuator" joint="lift" ctrlrange="0 0.1" kp="3000" kv="150"/>
  </actuator>

  <sensor>
    <jointpos name="finger_opening" joint="finger_left"/>
  </sensor>
</mujoco>
