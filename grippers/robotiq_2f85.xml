<!--
  PBSS built-in model of the Robotiq 2F-85, written for PBSS (not derived from vendor files).
  Primitive collision boxes sized from the real hand: pads 22 mm wide and 37.5 mm long, 85 mm
  stroke (each finger 0-42.5 mm), 100 N grasping force (the real hand is adjustable, 20-235 N).

  The real fingers ride a 4-bar linkage that keeps the pads parallel while they swing on an arc:
  closing moves each pad 42.5 mm inwards and 13 mm away from the palm. This model reproduces that
  equivalent pad path, not the linkage: each finger is a Y slide (closing) carrying a Z slide
  that is slaved to it by a cubic polynomial equality fitted to the linkage's pad path (max error
  0.03 mm). The pads stay parallel, as on the real hand.

  PBSS gripper convention: body g_ref; with the fingers closed the midpoint of the pads is at its
  origin; +Z points from the fingertips to the palm; the fingers close along +-Y.
  finger_actuator: ctrl 0 = fully open, 255 = fully closed. lift (slide, +Z, 0-0.10 m).
-->
<mujoco model="robotiq_2f85">
  <compiler angle="radian" autolimits="true"/>
  <option integrator="implicitfast" cone="elliptic" impratio="30"/>
  <default>
    <default class="pbss_gripper">
      <geom type="box" friction="0.1 0.005 0.0001" solref="0.004 1" solimp="0.99 0.999 0.001"
        rgba="0.15 0.15 0.15 1"/>
      <default class="pad">
        <geom rgba="0.45 0.45 0.45 1"/>
      </default>
      <default class="finger">
        <joint type="slide" range="0 0.0425" armature="0.5" damping="200" solreflimit="0.004 1" solimplimit="0.99 0.999 0.001"/>
      </default>
      <default class="pad_path">
        <joint type="slide" axis="0 0 1" range="-0.001 0.015" armature="0.01" damping="1"/>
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
    <text name="pbss_description" data="Robotiq 2F-85 (equivalent pad path of the 4-bar linkage)"/>
    <numeric name="pbss_frame:tcp" data="0 0 0 0 0 1 0"/>
    <text name="pbss_frame_doc:tcp" data="the usual 2F-85 TCP frame: origin at the closed pad midpoint, +Z the approach, fingers closing along Y"/>
    <numeric name="pbss_frame:base" data="0 0 0.1479 0 0 1 0"/>
    <text name="pbss_frame_doc:base" data="the 2F-85 base (robotiq_arg2f_base_link): origin on the coupling face, +Z the approach, fingers closing along Y, the pad midpoint 0.1479 m along +Z (this model's palm top)"/>
    <text name="pbss_formats" data="graspgen=base mgg=base"/>
  </custom>

  <worldbody>
    <body name="g_ref" childclass="pbss_gripper" gravcomp="1">
      <joint name="lift" type="slide" axis="0 0 1" range="0 0.1" damping="20" armature="0.5"/>
      <inertial mass="0.9" pos="0 0 0.1" diaginertia="0.0026 0.0023 0.0015"/>
      <site name="pad_center" pos="0 0 0" size="0.002" rgba="1 0 0 1" group="4"/>
      <geom name="palm" size="0.0375 0.0424 0.047" pos="0 0 0.1009"/>
      <body name="left_finger" gravcomp="1">
        <inertial mass="0.02" pos="0 0.02 0" diaginertia="3e-6 3e-6 1e-6"/>
        <joint name="finger_left" class="finger" axis="0 1 0"/>
        <body name="left_pad_carrier" gravcomp="1">
          <inertial mass="0.02" pos="0 0.006 0.01" diaginertia="3e-6 3e-6 1e-6"/>
          <joint name="finger_left_path" class="pad_path"/>
          <geom name="left_pad" class="pad" size="0.011 0.004 0.01875" pos="0 0.004 0"/>
          <geom name="left_finger_body" size="0.0075 0.004 0.0107" pos="0 0.008 0.0294"/>
        </body>
      </body>
      <body name="right_finger" gravcomp="1">
        <inertial mass="0.02" pos="0 -0.02 0" diaginertia="3e-6 3e-6 1e-6"/>
        <joint name="finger_right" class="finger" axis="0 -1 0"/>
        <body name="right_pad_carrier" gravcomp="1">
          <inertial mass="0.02" pos="0 -0.006 0.01" diaginertia="3e-6 3e-6 1e-6"/>
          <joint name="finger_right_path" class="pad_path"/>
          <geom name="right_pad" class="pad" size="0.011 0.004 0.01875" pos="0 -0.004 0"/>
          <geom name="right_finger_body" size="0.0075 0.004 0.0107" pos="0 -0.008 0.0294"/>
        </body>
      </body>
    </body>
  </worldbody>

  <contact>
    <exclude body1="left_pad_carrier" body2="right_pad_carrier"/>
    <exclude body1="left_finger" body2="right_finger"/>
    <exclude body1="g_ref" body2="left_pad_carrier"/>
    <exclude body1="g_ref" body2="right_pad_carrier"/>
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
    <!-- pad height above its closed position [m] as a cubic of the finger opening [m] -->
    <joint name="left_pad_path" joint1="finger_left_path" joint2="finger_left"
      polycoef="2.308e-05 -0.06092878 5.94520493 63.7291577 0" solref="0.004 1" solimp="0.95 0.99 0.001"/>
    <joint name="right_pad_path" joint1="finger_right_path" joint2="finger_right"
      polycoef="2.308e-05 -0.06092878 5.94520493 63.7291577 0" solref="0.004 1" solimp="0.95 0.99 0.001"/>
  </equality>

  <!--
    Tendon length L = per-finger opening [m]. Target = 0.048 - ctrl * 0.0735 / 255 (beyond both
    limits); kp 8000 N/m, no actuator damping (the joints carry 200 N s/m
    with armature 0.5: damping * timestep / armature < 1, else the pads chatter), clamped to +-200 N on the tendon = 100 N per finger.
  -->
  <actuator>
    <general name="finger_actuator" tendon="opening" ctrlrange="0 255" forcerange="-200 200"
      gainprm="-2.30588235 0 0" biastype="affine" biasprm="384 -8000 0"/>
    <position name="lift_actuator" joint="lift" ctrlrange="0 0.1" kp="3000" kv="150"/>
  </actuator>

  <sensor>
    <jointpos name="finger_opening" joint="finger_left"/>
  </sensor>
</mujoco>
