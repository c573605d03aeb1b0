<!-- sb3_naf/Swimmer6-v0: a six-joint planar snake (seven 0.2 m capsule links) in a viscous fluid (MuJoCo's
     inertia-box fluid model, as in Gymnasium's swimmer.xml), swimming toward a fixed target. The head is the root
     body on two slides and a hinge about z (heading); the links follow it towards -x. The target is a static site:
     nothing in it changes during an episode. -->
<mujoco model="swimmer6">
  <compiler angle="radian" inertiafromgeom="true"/>
  <option density="4000" integrator="RK4" timestep="0.01" viscosity="0.1"/>
  <default>
    <geom conaffinity="0" condim="1" contype="0" density="1000" rgba="0.8 0.6 0.4 1" size="0.03" type="capsule"/>
    <joint armature="0.005" damping="0.01" limited="true" range="-1.75 1.75" type="hinge" axis="0 0 1"/>
    <motor ctrllimited="true" ctrlrange="-1 1" gear="2"/>
  </default>
  <visual><global offwidth="480" offheight="480"/></visual>
  <asset>
    <texture builtin="checker" height="100" name="texplane" rgb1="0.2 0.3 0.4" rgb2="0.25 0.35 0.45" type="2d" width="100"/>
    <material name="MatPlane" texrepeat="8 8" texture="texplane"/>
  </asset>
  <worldbody>
    <light cutoff="100" diffuse="1 1 1" dir="0 0 -1" directional="true" pos="0 0 3" specular=".1 .1 .1"/>
    <geom name="floor" material="MatPlane" pos="0 0 -0.1" size="4 4 0.1" type="plane"/>
    <site name="target" pos="1.5 0 0" size="0.1" rgba="0.9 0.2 0.2 1" type="sphere"/>
    <!--  ================= SWIMMER ================= -->
    <body name="head" pos="0 0 0">
      <joint name="root_x" type="slide" axis="1 0 0" limited="false" armature="0" damping="0"/>
      <joint name="root_y" type="slide" axis="0 1 0" limited="false" armature="0" damping="0"/>
      <joint name="root_rot" type="hinge" axis="0 0 1" limited="false" armature="0" damping="0"/>
      <geom name="head" fromto="0.1 0 0 -0.1 0 0" rgba="0.9 0.7 0.3 1"/>
      <site name="nose" pos="0.13 0 0" size="0.035" rgba="0.2 0.9 0.6 1"/>
      <body name="link1" pos="-0.1 0 0">
        <joint name="joint1"/>
        <geom name="link1" fromto="0 0 0 -0.2 0 0"/>
        <body name="link2" pos="-0.2 0 0">
          <joint name="joint2"/>
          <geom name="link2" fromto="0 0 0 -0.2 0 0"/>
          <body name="link3" pos="-0.2 0 0">
            <joint name="joint3"/>
            <geom name="link3" fromto="0 0 0 -0.2 0 0"/>
            <body name="link4" pos="-0.2 0 0">
              <joint name="joint4"/>
              <geom name="link4" fromto="0 0 0 -0.2 0 0"/>
              <body name="link5" pos="-0.2 0 0">
                <joint name="joint5"/>
                <geom name="link5" fromto="0 0 0 -0.2 0 0"/>
                <body name="link6" pos="-0.2 0 0">
                  <joint name="joint6"/>
                  <geom name="link6" fromto="0 0 0 -0.2 0 0"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor joint="joint1"/>
    <motor joint="joint2"/>
    <motor joint="joint3"/>
    <motor joint="joint4"/>
    <motor joint="joint5"/>
    <motor joint="joint6"/>
  </actuator>
</mujoco>
