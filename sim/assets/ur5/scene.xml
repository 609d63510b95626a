<!-- The arm alone on a floor, for viewing and model tests (Menagerie style):
     python -m mujoco.viewer --mjcf sim/assets/ur5/scene.xml
  The rig's scene is composed in sim/envs/rig.py from ../scene.xml and ur5.xml. -->
<mujoco model="ur5 scene">
  <include file="ur5.xml"/>

  <option timestep="0.001" integrator="implicitfast"/>
  <statistic center="0.3 0 0.4" extent="1"/>

  <visual>
    <headlight diffuse="0.6 0.6 0.6" ambient="0.3 0.3 0.3" specular="0 0 0"/>
    <global azimuth="120" elevation="-20"/>
  </visual>

  <asset>
    <texture type="2d" name="groundplane" builtin="checker" rgb1="0.2 0.3 0.4" rgb2="0.1 0.2 0.3"
      width="300" height="300"/>
    <material name="groundplane" texture="groundplane" texuniform="true" texrepeat="5 5"/>
  </asset>

  <worldbody>
    <light pos="0 0 1.5" dir="0 0 -1" type="directional"/>
    <geom name="floor" size="0 0 0.05" type="plane" material="groundplane"/>
  </worldbody>

  <!-- Elbow up, tool pointing down (the rig's IK branch). -->
  <keyframe>
    <key name="home" qpos="0.14 -1.45 -1.7 -1.52 1.78 -1.42 0 0"
      ctrl="0.14 -1.45 -1.7 -1.52 1.78 -1.42 0 0"/>
  </keyframe>
</mujoco>
