<!-- sb3_naf/Peg-v0: the 3-DOF planar arm of reacher3.xml (links 0.1 long, top-down) whose last link is the peg, and a
     FIXED slot of static box walls (the "hole" body, a model constant). The slot's frame has its x axis pointing
     out of the slot (from its bottom to its opening); the site "hole_bottom" is the inner face of its back wall and
     "hole_entry" a waypoint on the axis in front of the opening. Only the peg (link2) collides with the walls
     (link2: contype 1 conaffinity 0, walls: contype 0 conaffinity 1), so the links never collide with each other. -->
<mujoco model="peg">
  <compiler angle="radian" inertiafromgeom="true"/>
  <default>
    <joint armature="1" damping="1" limited="true"/>
    <geom contype="0" conaffinity="0" friction="0.5 0.1 0.1" rgba="0.7 0.7 0 1"/>
  </default>
  <!-- Implicit-in-velocity integration and a 5 ms step: the peg-wall contacts stay stable. -->
  <option gravity="0 0 -9.81" integrator="implicitfast" timestep="0.005"/>
  <visual><global offwidth="480" offheight="480"/></visual>
  <worldbody>
    <light pos="0 0 2" dir="0 0 -1" diffuse="0.8 0.8 0.8"/>
    <geom name="ground" pos="0 0 0" rgba="0.9 0.9 0.9 1" size="0.45 0.45 10" type="plane"/>
    <geom fromto="-.4 -.4 .01 .4 -.4 .01" name="sideS" rgba="0.9 0.4 0.6 1" size=".02" type="capsule"/>
    <geom fromto=" .4 -.4 .01 .4  .4 .01" name="sideE" rgba="0.9 0.4 0.6 1" size=".02" type="capsule"/>
    <geom fromto="-.4  .4 .01 .4  .4 .01" name="sideN" rgba="0.9 0.4 0.6 1" size=".02" type="capsule"/>
    <geom fromto="-.4 -.4 .01 -.4 .4 .01" name="sideW" rgba="0.9 0.4 0.6 1" size=".02" type="capsule"/>
    <geom fromto="0 0 0 0 0 0.02" name="root" rgba="0.9 0.4 0.6 1" size=".011" type="cylinder"/>
    <body name="body0" pos="0 0 .01">
      <joint axis="0 0 1" limited="false" name="joint0" type="hinge"/>
      <geom fromto="0 0 0 0.1 0 0" name="link0" rgba="0.0 0.4 0.6 1" size=".01" type="capsule"/>
      <body name="body1" pos="0.1 0 0">
        <joint axis="0 0 1" name="joint1" range="-3.0 3.0" type="hinge"/>
        <geom fromto="0 0 0 0.1 0 0" name="link1" rgba="0.0 0.4 0.6 1" size=".01" type="capsule"/>
        <body name="body2" pos="0.1 0 0">
          <joint axis="0 0 1" name="joint2" range="-3.0 3.0" type="hinge"/>
          <site name="peg_base" pos="0 0 0" size=".004" rgba="0.0 0.4 0.6 1"/>
          <geom contype="1" conaffinity="0" fromto="0 0 0 0.1 0 0" name="peg" rgba="0.1 0.6 0.3 1" size=".01"
                type="capsule"/>
          <site name="peg_tip" pos="0.11 0 0" size=".006" rgba="0.0 0.9 0.6 1"/>
        </body>
      </body>
    </body>
    <!-- The slot: opening facing -y, bottom at (0.15, 0.2); 0.04 wide (peg diameter 0.02), 0.05 deep. -->
    <body name="hole" pos="0.15 0.2 0.01" euler="0 0 -1.5707963267948966">
      <geom contype="0" conaffinity="1" name="hole_back" pos="-0.01 0 0" rgba="0.5 0.3 0.2 1" size="0.01 0.04 0.02"
            type="box"/>
      <geom contype="0" conaffinity="1" name="hole_left" pos="0.025 0.025 0" rgba="0.5 0.3 0.2 1"
            size="0.025 0.005 0.02" type="box"/>
      <geom contype="0" conaffinity="1" name="hole_right" pos="0.025 -0.025 0" rgba="0.5 0.3 0.2 1"
            size="0.025 0.005 0.02" type="box"/>
      <site name="hole_bottom" pos="0 0 0" size=".006" rgba="0.9 0.2 0.2 1"/>
      <site name="hole_entry" pos="0.08 0 0" size=".004" rgba="0.9 0.6 0.2 0.5"/>
    </body>
  </worldbody>
  <actuator>
    <motor ctrllimited="true" ctrlrange="-1.0 1.0" gear="100.0" joint="joint0"/>
    <motor ctrllimited="true" ctrlrange="-1.0 1.0" gear="100.0" joint="joint1"/>
    <motor ctrllimited="true" ctrlrange="-1.0 1.0" gear="100.0" joint="joint2"/>
  </actuator>
</mujoco>
