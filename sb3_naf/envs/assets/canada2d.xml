<!-- sb3_naf/Canada2d-v0: the paper's "canada2d", a 3-DOF planar arm (links 0.12, 0.12 and 0.1 long, top-down, like reacher3.xml)
     holding a hockey stick: its last link is the shaft, with an L-shaped blade (0.05 long, along the link's y axis)
     at its end. A puck ("ball", slide x / y joints with damping, so it slows down) is struck toward a target.
     The target body sits on two zero-damping slide joints without contacts, so its position is part of qpos (the
     MuJoCo state) and never moves. Contacts: the stick (contype 1, conaffinity 0) and the border walls
     (contype 0, conaffinity 1) touch the puck (contype 1, conaffinity 1); the first two links and the base have none,
     so only the stick moves the puck. condim 1 (frictionless): the puck cannot roll, tangential friction would only
     drag it sideways. -->
<mujoco model="canada2d">
  <compiler angle="radian" inertiafromgeom="true"/>
  <default>
    <joint armature="1" damping="1" limited="true"/>
    <geom contype="0" conaffinity="0" condim="1" friction="1 0.1 0.1" rgba="0.7 0.7 0 1"/>
  </default>
  <!-- Implicit-in-velocity integration and a 5 ms step: stick-puck impacts stay stable without tunnelling. -->
  <option gravity="0 0 -9.81" integrator="implicitfast" timestep="0.005"/>
  <visual><global offwidth="480" offheight="480"/></visual>
  <worldbody>
    <light pos="0 0 2" dir="0 0 -1" diffuse="0.8 0.8 0.8"/>
    <geom name="ground" pos="0 0 0" rgba="0.9 0.9 0.9 1" size="0.45 0.45 10" type="plane"/>
    <geom conaffinity="1" fromto="-.4 -.4 .01 .4 -.4 .01" name="sideS" rgba="0.9 0.4 0.6 1" size=".02" type="capsule"/>
    <geom conaffinity="1" fromto=" .4 -.4 .01 .4  .4 .01" name="sideE" rgba="0.9 0.4 0.6 1" size=".02" type="capsule"/>
    <geom conaffinity="1" fromto="-.4  .4 .01 .4  .4 .01" name="sideN" rgba="0.9 0.4 0.6 1" size=".02" type="capsule"/>
    <geom conaffinity="1" fromto="-.4 -.4 .01 -.4 .4 .01" name="sideW" rgba="0.9 0.4 0.6 1" size=".02" type="capsule"/>
    <geom fromto="0 0 0 0 0 0.02" name="root" rgba="0.9 0.4 0.6 1" size=".011" type="cylinder"/>
    <body name="body0" pos="0 0 .01">
      <joint axis="0 0 1" limited="false" name="joint0" type="hinge"/>
      <geom fromto="0 0 0 0.12 0 0" name="link0" rgba="0.0 0.4 0.6 1" size=".01" type="capsule"/>
      <body name="body1" pos="0.12 0 0">
        <joint axis="0 0 1" name="joint1" range="-3.0 3.0" type="hinge"/>
        <geom fromto="0 0 0 0.12 0 0" name="link1" rgba="0.0 0.4 0.6 1" size=".01" type="capsule"/>
        <body name="body2" pos="0.12 0 0">
          <joint axis="0 0 1" name="joint2" range="-3.0 3.0" type="hinge"/>
          <site name="stick_base" pos="0 0 0" size=".004" rgba="0.0 0.4 0.6 1"/>
          <geom contype="1" fromto="0 0 0 0.1 0 0" name="shaft" rgba="0.2 0.2 0.2 1" size=".01" type="capsule"/>
          <geom contype="1" fromto="0.1 0 0 0.1 0.05 0" name="blade" rgba="0.1 0.1 0.1 1" size=".01" type="capsule"/>
          <site name="blade" pos="0.1 0.025 0" size=".006" rgba="0.9 0.9 0.2 1"/>
        </body>
      </body>
    </body>
    <body name="ball" pos="0 0 .01">
      <joint armature="0" axis="1 0 0" damping="0.4" limited="false" name="ball_x" type="slide"/>
      <joint armature="0" axis="0 1 0" damping="0.4" limited="false" name="ball_y" type="slide"/>
      <geom conaffinity="1" contype="1" mass="0.05" name="ball" rgba="0.2 0.3 0.9 1" size=".02" type="sphere"/>
    </body>
    <body name="target" pos="0 0 .001">
      <joint armature="0" axis="1 0 0" damping="0" limited="false" name="target_x" type="slide"/>
      <joint armature="0" axis="0 1 0" damping="0" limited="false" name="target_y" type="slide"/>
      <geom name="target" rgba="0.9 0.2 0.2 0.6" size=".03 .001" type="cylinder"/>
    </body>
  </worldbody>
  <actuator>
    <motor ctrllimited="true" ctrlrange="-1.0 1.0" gear="100.0" joint="joint0"/>
    <motor ctrllimited="true" ctrlrange="-1.0 1.0" gear="100.0" joint="joint1"/>
    <motor ctrllimited="true" ctrlrange="-1.0 1.0" gear="100.0" joint="joint2"/>
  </actuator>
</mujoco>
