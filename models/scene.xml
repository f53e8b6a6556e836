<mujoco model="course_quadrotor scene">
  <include file="quadrotor.xml"/>

  <statistic center="1.5 0.5 0.5" extent="4"/>

  <visual>
    <headlight diffuse="0.6 0.6 0.6" ambient="0.3 0.3 0.3" specular="0 0 0"/>
    <rgba haze="0.15 0.25 0.35 1"/>
    <global azimuth="-120" elevation="-25"/>
    <quality shadowsize="2048"/>
  </visual>

  <asset>
    <texture type="skybox" builtin="gradient" rgb1="0.3 0.5 0.7" rgb2="0 0 0" width="512" height="3072"/>
    <texture type="2d" name="groundplane" builtin="checker" mark="edge" rgb1="0.2 0.3 0.4"
             rgb2="0.1 0.2 0.3" markrgb="0.8 0.8 0.8" width="300" height="300"/>
    <material name="groundplane" texture="groundplane" texuniform="true" texrepeat="5 5" reflectance="0.2"/>
  </asset>

  <worldbody>
    <light pos="1.5 0.5 6" dir="0 0 -1" directional="true"/>
    <!-- The floor lies 3 m below the origin so every course experiment (steps of +-2 m) flies
         free; touching it is a crash. -->
    <geom name="floor" pos="0 0 -3" size="0 0 0.05" type="plane" material="groundplane"/>
    <camera name="overview" pos="1.75 -4.5 4.0" xyaxes="1 0 0 0 0.62 0.78"/>
  </worldbody>
</mujoco>
