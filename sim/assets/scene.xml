<!-- The rig's room: floor, table and lights.  GraspRig (sim/envs/rig.py) loads this file
  with mujoco.MjSpec and attaches the arm (ur5/ur5.xml), the four LED markers and the
  object.  World frame: origin at the centre of the table top, z up, table top at z = 0.

  Light budget: every material colour is < 1 and the lights add up to
  headlight ambient 0.3 + directional diffuse 0.55 = 0.85 < 1 with zero specular, so no
  scene pixel saturates; only the emissive LEDs reach 1.0 (docs/scene.md, "Layers").
-->
<mujoco model="evgrasp_scene">
  <compiler angle="radian" autolimits="true"/>

  <!-- 1 ms physics step; implicitfast integrates the servo damping implicitly, stable at 1 ms. -->
  <option timestep="0.001" integrator="implicitfast"/>

  <!-- Scene extent: sets the near clip plane (znear * extent = 6 mm). -->
  <statistic center="0 0 0.2" extent="1.2"/>

  <visual>
    <global offwidth="640" offheight="480" azimuth="150" elevation="-25"/>
    <!-- No shadows and no multisampling: every pixel shows exactly one geom, so LED pixels
         are found by exact colour and compositing equals a full render. -->
    <quality shadowsize="0" offsamples="0"/>
    <headlight ambient="0.3 0.3 0.3" diffuse="0 0 0" specular="0 0 0"/>
    <map znear="0.005"/>
    <rgba haze="0.15 0.15 0.17 1"/>
  </visual>

  <default>
    <default class="scene">
      <material specular="0" shininess="0" reflectance="0"/>
      <geom type="box" contype="1" conaffinity="1" condim="3" friction="0.8 0.005 0.0001"/>
    </default>
  </default>

  <asset>
    <texture name="floor_grid" type="2d" builtin="checker" rgb1="0.32 0.33 0.35" rgb2="0.26 0.27 0.29"
      width="256" height="256"/>
    <material class="scene" name="floor" texture="floor_grid" texrepeat="6 6" texuniform="true"/>
    <!-- Light grey-beige laminate: bright enough for contrast, far from saturation (0.85 * 0.78). -->
    <material class="scene" name="tabletop" rgba="0.78 0.74 0.66 1"/>
    <material class="scene" name="table_leg" rgba="0.3 0.3 0.32 1"/>
  </asset>

  <worldbody>
    <!-- Overhead directional light; no specular term and no shadow (see the budget above). -->
    <light name="top" pos="0 0 2.5" dir="0 0 -1" type="directional" diffuse="0.55 0.55 0.55"
      specular="0 0 0" ambient="0 0 0" castshadow="false"/>
    <!-- Geom groups: 0 what the wrist camera can see (table top; the object is added in group 0),
         1 the room below the table top (floor, legs: drawn in wrist views only when the view
         reaches past the table top), 2 the arm (never in front of the wrist camera), 4/5 LEDs. -->
    <!-- Floor 0.75 m below the table top (standard table height); 8 m x 8 m, drawn in 1 m tiles
         (a finer render grid costs more GPU/CPU time than the whole rest of the scene). -->
    <geom name="floor" class="scene" type="plane" size="4 4 1" pos="0 0 -0.75" material="floor" group="1"/>
    <!-- Table: 1.4 m x 0.9 m top, 40 mm thick, centred under the object; the arm stands on
         its -x end. -->
    <body name="table">
      <geom name="table_top" class="scene" size="0.7 0.45 0.02" pos="-0.2 0 -0.02" material="tabletop"/>
      <geom name="table_leg_0" class="scene" size="0.03 0.03 0.355" pos="0.44 0.39 -0.395" material="table_leg" group="1"/>
      <geom name="table_leg_1" class="scene" size="0.03 0.03 0.355" pos="0.44 -0.39 -0.395" material="table_leg" group="1"/>
      <geom name="table_leg_2" class="scene" size="0.03 0.03 0.355" pos="-0.84 0.39 -0.395" material="table_leg" group="1"/>
      <geom name="table_leg_3" class="scene" size="0.03 0.03 0.355" pos="-0.84 -0.39 -0.395" material="table_leg" group="1"/>
    </body>
  </worldbody>
</mujoco>
