<!-- UR5 arm with a parallel gripper and a wrist-mounted DAVIS240 camera.

  Kinematics: Universal Robots UR5 DH parameters (d1, a2, a3, d4, d5, d6), laid out
  like the ur_description URDF / MuJoCo Menagerie UR5e (see README.md).  Primitive
  geometry only.  This file is the model only; scene.xml adds table, floor and lights.
  The same file is read by MuJoCo and by pinocchio (buildModelFromMJCF).
-->
<mujoco model="ur5">
  <compiler angle="radian" autolimits="true"/>

  <default>
    <default class="ur5">
      <material specular="0" shininess="0" reflectance="0"/>
      <!-- Joint dynamics: armature approximates reflected rotor inertia (Menagerie UR5e values). -->
      <joint axis="0 1 0" range="-6.28319 6.28319" armature="0.1" damping="1"/>
      <!-- Position servos; kp from Menagerie UR5e, dampratio 1 = critically damped. -->
      <position ctrlrange="-6.2831 6.2831" kp="2000" dampratio="1" forcerange="-150 150"/>
      <default class="size3">
        <default class="size3_limited">
          <!-- Elbow: +-pi so the arm cannot fold through itself. -->
          <joint range="-3.1415 3.1415"/>
          <position ctrlrange="-3.1415 3.1415"/>
        </default>
      </default>
      <default class="size1">
        <!-- Wrist servos: smaller motors (UR5 wrist torque 28 N m). -->
        <joint armature="0.05"/>
        <position kp="500" forcerange="-28 28"/>
      </default>
      <default class="finger">
        <!-- Finger travel: 0 = fully open (85 mm between pads), 0.0425 m each = closed. -->
        <joint type="slide" axis="1 0 0" range="0 0.0425" armature="0.01" damping="5"/>
        <position ctrlrange="0 0.0425" kp="200" dampratio="1" forcerange="-50 50"/>
      </default>
      <default class="visual">
        <geom type="capsule" contype="0" conaffinity="0" group="2" density="0"/>
      </default>
      <default class="collision">
        <!-- contype 2 / conaffinity 1: the arm touches the table and the object (contype 1),
             never itself. -->
        <geom type="capsule" contype="2" conaffinity="1" group="3" density="0"/>
      </default>
    </default>
  </default>

  <asset>
    <!-- Colours stay below 1 in every channel (see docs/scene.md: no scene pixel saturates). -->
    <material class="ur5" name="metal" rgba="0.62 0.64 0.66 1"/>
    <material class="ur5" name="blue" rgba="0.35 0.55 0.75 1"/>
    <material class="ur5" name="black" rgba="0.08 0.08 0.09 1"/>
    <material class="ur5" name="pad" rgba="0.25 0.25 0.27 1"/>
  </asset>

  <worldbody>
    <!-- The frame this file is attached in is the DH base frame; the base body is turned 180 deg
         about z inside it (quat 0 0 0 1), as ur_description's base_link is from base. -->
    <body name="base" quat="0 0 0 1" childclass="ur5">
      <!-- Link masses from the ur_description UR5 URDF; inertias: solid-cylinder approximations
           (radius, length in the comments). -->
      <inertial pos="0 0 0.043" mass="4.0" diaginertia="0.00809 0.00809 0.01125"/>  <!-- r 0.075, l 0.086 -->
      <geom class="visual" type="cylinder" size="0.075 0.043" pos="0 0 0.043" material="black"/>
      <geom class="collision" type="cylinder" size="0.075 0.043" pos="0 0 0.043"/>
      <!-- d1 = 0.089159 m -->
      <body name="shoulder_link" pos="0 0 0.089159" gravcomp="1">
        <inertial pos="0 0 0" mass="3.7" diaginertia="0.01027 0.01027 0.00666"/>  <!-- r 0.06, l 0.15 -->
        <joint name="shoulder_pan_joint" class="size3" axis="0 0 1"/>
        <geom class="visual" type="cylinder" size="0.06 0.06" material="blue"/>
        <geom class="collision" type="cylinder" size="0.06 0.06"/>
        <!-- Shoulder offset 0.13585 m (URDF); quat 1 0 1 0: 90 deg about y. -->
        <body name="upper_arm_link" pos="0 0.13585 0" quat="1 0 1 0" gravcomp="1">
          <inertial pos="0 0 0.2125" mass="8.393" diaginertia="0.1339 0.1339 0.01511"/>  <!-- r 0.06, l 0.425 -->
          <joint name="shoulder_lift_joint" class="size3"/>
          <geom class="visual" type="cylinder" size="0.06 0.06" quat="1 1 0 0" material="blue"/>
          <geom class="visual" fromto="0 0 0 0 0 0.425" size="0.05" material="metal"/>
          <geom class="collision" fromto="0 0 0.06 0 0 0.425" size="0.05"/>
          <!-- a2 = -0.425 m; elbow offset -0.1197 m (URDF), so d4 = 0.13585 - 0.1197 + 0.093. -->
          <body name="forearm_link" pos="0 -0.1197 0.425" gravcomp="1">
            <inertial pos="0 0 0.196" mass="2.275" diaginertia="0.03059 0.03059 0.002844"/>  <!-- r 0.05, l 0.392 -->
            <joint name="elbow_joint" class="size3_limited"/>
            <geom class="visual" type="cylinder" size="0.05 0.055" quat="1 1 0 0" material="blue"/>
            <geom class="visual" fromto="0 0 0 0 0 0.39225" size="0.04" material="metal"/>
            <geom class="collision" fromto="0 0 0.06 0 0 0.35" size="0.04"/>
            <!-- a3 = -0.39225 m -->
            <body name="wrist_1_link" pos="0 0 0.39225" quat="1 0 1 0" gravcomp="1">
              <inertial pos="0 0.093 0" mass="1.219" diaginertia="0.00195 0.000975 0.00195"/>  <!-- r 0.04, l 0.12 -->
              <joint name="wrist_1_joint" class="size1"/>
              <geom class="visual" type="cylinder" size="0.04 0.05" pos="0 0.05 0" quat="1 1 0 0" material="blue"/>
              <geom class="collision" type="cylinder" size="0.04 0.05" pos="0 0.05 0" quat="1 1 0 0"/>
              <!-- Wrist-2 offset 0.093 m (URDF) -->
              <body name="wrist_2_link" pos="0 0.093 0" gravcomp="1">
                <inertial pos="0 0 0.09465" mass="1.219" diaginertia="0.00195 0.00195 0.000975"/>
                <joint name="wrist_2_joint" class="size1" axis="0 0 1"/>
                <geom class="visual" type="cylinder" size="0.04 0.05" pos="0 0 0.05" material="blue"/>
                <geom class="collision" type="cylinder" size="0.04 0.04" pos="0 0 0.05"/>
                <!-- d5 = 0.09465 m -->
                <body name="wrist_3_link" pos="0 0 0.09465" gravcomp="1">
                  <inertial pos="0 0.0712 0" mass="0.1879" diaginertia="8.47e-05 0.0001321 8.47e-05"/>  <!-- r 0.0375, l 0.0345 -->
                  <joint name="wrist_3_joint" class="size1"/>
                  <geom class="visual" type="cylinder" size="0.0375 0.04" pos="0 0.04 0" quat="1 1 0 0" material="black"/>
                  <geom class="collision" type="cylinder" size="0.0375 0.035" pos="0 0.04 0" quat="1 1 0 0"/>
                  <!-- d6 = 0.0823 m to the tool flange; quat -1 1 0 0 turns the tool axis (z) to +y. -->
                  <body name="gripper" pos="0 0.0823 0" quat="-1 1 0 0" gravcomp="1">
                    <site name="flange" size="0.005" rgba="1 0 0 0" group="5"/>
                    <!-- Palm: 100 x 40 x 45 mm, 0.6 kg (2F-85-class gripper body, approximate). -->
                    <inertial pos="0 0 0.025" mass="0.6" diaginertia="0.0006 0.0006 0.0006"/>
                    <geom class="visual" type="box" size="0.05 0.02 0.0225" pos="0 0 0.0225" material="black"/>
                    <geom class="collision" type="box" size="0.05 0.02 0.0225" pos="0 0 0.0225"/>
                    <!-- Fingers: pads 85 mm apart when open (max opening), 50 mm long. -->
                    <body name="left_finger" pos="-0.0485 0 0.045" gravcomp="1">
                      <inertial pos="0 0 0.025" mass="0.05" diaginertia="1.2e-5 1.2e-5 2e-6"/>
                      <joint name="left_finger_joint" class="finger"/>
                      <geom class="visual" type="box" size="0.006 0.011 0.025" pos="0 0 0.025" material="pad"/>
                      <geom class="collision" type="box" size="0.006 0.011 0.025" pos="0 0 0.025"/>
                    </body>
                    <body name="right_finger" pos="0.0485 0 0.045" quat="0 0 0 1" gravcomp="1">
                      <inertial pos="0 0 0.025" mass="0.05" diaginertia="1.2e-5 1.2e-5 2e-6"/>
                      <joint name="right_finger_joint" class="finger"/>
                      <geom class="visual" type="box" size="0.006 0.011 0.025" pos="0 0 0.025" material="pad"/>
                      <geom class="collision" type="box" size="0.006 0.011 0.025" pos="0 0 0.025"/>
                    </body>
                    <!-- DAVIS240 on a bracket beside the fingers, optical axis parallel to the tool
                         axis, 60 mm off it and 5 mm past the fingertips (z 0.095) so neither the
                         fingers nor the palm enter the view.  Housing 40 x 40 x 40 mm, ~0.1 kg. -->
                    <body name="camera_mount" pos="0 0.06 0.0" gravcomp="1">
                      <inertial pos="0 0 0.06" mass="0.12" diaginertia="4e-5 4e-5 4e-5"/>
                      <geom class="visual" type="box" size="0.02 0.02 0.02" pos="0 0 0.07" material="black"/>
                      <geom class="visual" type="box" size="0.015 0.003 0.025" pos="0 -0.023 0.025" material="metal"/>
                      <geom class="visual" type="cylinder" size="0.008 0.005" pos="0 0 0.095" material="black"/>
                      <geom class="collision" type="box" size="0.02 0.02 0.02" pos="0 0 0.07"/>
                      <!-- Optical centre, 1 mm in front of the lens; this body's axes are the OpenCV
                           camera axes (x right, y down, z forward).  pinocchio reads it as the frame
                           "camera_cv" (a body, not a site: pinocchio 4.1 mis-orients MJCF sites). -->
                      <body name="camera_cv" pos="0 0 0.101">
                        <!-- MuJoCo cameras look along their -z with y up: quat 0 1 0 0 (180 deg about
                             x) turns them to the OpenCV axes.  fovy 40.6 deg = 2 atan(180 px / 2 /
                             (4.5 mm / 18.5 um)); GraspRig overwrites it from CameraModel.fovy_deg. -->
                        <camera name="wrist_cam" quat="0 1 0 0" fovy="40.6"/>
                      </body>
                    </body>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <position class="size3" name="shoulder_pan" joint="shoulder_pan_joint"/>
    <position class="size3" name="shoulder_lift" joint="shoulder_lift_joint"/>
    <position class="size3_limited" name="elbow" joint="elbow_joint"/>
    <position class="size1" name="wrist_1" joint="wrist_1_joint"/>
    <position class="size1" name="wrist_2" joint="wrist_2_joint"/>
    <position class="size1" name="wrist_3" joint="wrist_3_joint"/>
    <position class="finger" name="left_finger" joint="left_finger_joint"/>
    <position class="finger" name="right_finger" joint="right_finger_joint"/>
  </actuator>
</mujoco>
