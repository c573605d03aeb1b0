<!-- sb3_naf/CartpoleSwingup-v0: a cart on a limited slide rail (x) in the vertical x-z plane with a pole on a hinge
     about y (qpos = 0 is upright); the only actuator is a force on the cart. The pole starts hanging down, and the
     force is too small to swing it up in one go: it takes a few pumps. -->
<mujoco model="cartpole_swingup">
  <compiler angle="radian" inertiafromgeom="true"/>
  <default>
    <joint limited="false" armature="0" damping="0"/>
    <geom contype="0" conaffinity="0" friction="1 0.1 0.1"/>
  </default>
  <option gravity="0 0 -9.81" integrator="RK4" timestep="0.01"/>
  <visual><global offwidth="480" offheight="480"/></visual>
  <asset>
    <texture builtin="checker" height="100" name="texplane" rgb1="0.85 0.85 0.85" rgb2="0.75 0.75 0.75" type="2d" width="100"/>
    <material name="MatPlane" texrepeat="10 10" texture="texplane"/>
  </asset>
  <worldbody>
    <light pos="0 -3 5" dir="0 0.6 -0.8" diffuse="0.8 0.8 0.8" directional="true"/>
    <geom name="floor" material="MatPlane" pos="0 0 0" size="4 4 0.1" type="plane"/>
    <!-- rails and end walls: purely visual, the slide joint's range is what stops the cart -->
    <geom name="rail_front" fromto="-2.2 -0.12 1.2 2.2 -0.12 1.2" rgba="0.3 0.3 0.35 1" size="0.02" type="capsule"/>
    <geom name="rail_back" fromto="-2.2 0.12 1.2 2.2 0.12 1.2" rgba="0.3 0.3 0.35 1" size="0.02" type="capsule"/>
    <geom name="wall_left" pos="-2.25 0 1.2" rgba="0.9 0.4 0.6 1" size="0.03 0.2 0.2" type="box"/>
    <geom name="wall_right" pos="2.25 0 1.2" rgba="0.9 0.4 0.6 1" size="0.03 0.2 0.2" type="box"/>
    <body name="cart" pos="0 0 1.2">
      <joint name="slider" type="slide" axis="1 0 0" limited="true" range="-2 2" damping="0.5"/>
      <geom name="cart" type="box" size="0.2 0.15 0.08" mass="1" rgba="0.0 0.4 0.6 1"/>
      <!-- the hinge sits in front of the cart (towards the camera) so the hanging pole stays in view -->
      <body name="pole" pos="0 -0.2 0">
        <!-- theta = 0: pole up; the small damping stands for hinge friction -->
        <joint name="hinge" type="hinge" axis="0 1 0" damping="0.002"/>
        <geom name="pole" type="capsule" fromto="0 0 0 0 0 1" size="0.04" mass="0.1" rgba="0.7 0.7 0 1"/>
        <site name="tip" pos="0 0 1" size="0.05" rgba="0.9 0.2 0.2 1"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="slide" ctrllimited="true" ctrlrange="-1 1" gear="5" joint="slider"/>
  </actuator>
</mujoco>
