<!-- sb3_naf/Gripper-v0: 3-DOF planar arm (links 0.15, 0.12, hand) in the horizontal plane with a parallel two-finger
     gripper, a puck (cylinder) on the table and a fixed target site. The puck sits on two damped slide joints (table
     friction as viscous damping), so its position is part of qpos; gravity acts along -z and is carried by the joint
     axes, so the task is planar. Contacts: the arm, palm and fingers (contype 1) and the walls (contype 1) touch only
     the puck (conaffinity 1); nothing else collides. The fingers slide together: one motor on a fixed tendon
     (q_l + q_r) and a joint equality q_r = q_l keep them symmetric, like a rigid parallel-jaw gripper. -->
<mujoco model="gripper">
  <compiler angle="radian" inertiafromgeom="true"/>
  <default>
    <joint armature="0.05" damping="0.5" limited="true"/>
    <geom contype="0" conaffinity="0" friction="1 0.005 0.0001" rgba="0.7 0.7 0 1"/>
    <default class="arm">
      <geom contype="1" conaffinity="0" rgba="0.0 0.4 0.6 1"/>
    </default>
    <default class="finger">
      <joint type="slide" range="0 0.035" armature="0.05" damping="10"/>
      <geom type="box" contype="1" conaffinity="0" size="0.0225 0.004 0.012" rgba="0.1 0.6 0.3 1"/>
    </default>
    <default class="wall">
      <geom type="capsule" contype="1" conaffinity="0" size=".02" rgba="0.9 0.4 0.6 1"/>
    </default>
  </default>
  <option gravity="0 0 -9.81" integrator="implicitfast" timestep="0.004"/>
  <visual><global offwidth="480" offheight="480"/></visual>
  <worldbody>
    <light pos="0 0 2" dir="0 0 -1" diffuse="0.8 0.8 0.8"/>
    <geom name="ground" pos="0 0 0" rgba="0.9 0.9 0.9 1" size="0.45 0.45 10" type="plane"/>
    <geom class="wall" fromto="-.4 -.4 .02 .4 -.4 .02" name="sideS"/>
    <geom class="wall" fromto=" .4 -.4 .02 .4  .4 .02" name="sideE"/>
    <geom class="wall" fromto="-.4  .4 .02 .4  .4 .02" name="sideN"/>
    <geom class="wall" fromto="-.4 -.4 .02 -.4 .4 .02" name="sideW"/>
    <!-- the fixed target: a flat disc of the success radius (0.03) on the table -->
    <site name="target" pos="0 0.24 0.001" size="0.03 0.001" type="cylinder" rgba="0.9 0.2 0.2 0.6"/>
    <geom fromto="0 0 0 0 0 0.03" name="root" rgba="0.9 0.4 0.6 1" size=".015" type="cylinder"/>
    <body name="body0" pos="0 0 .02">
      <joint axis="0 0 1" limited="false" name="joint0" type="hinge"/>
      <geom class="arm" fromto="0 0 0 0.15 0 0" name="link0" size=".01" type="capsule"/>
      <body name="body1" pos="0.15 0 0">
        <joint axis="0 0 1" name="joint1" range="-2.9 2.9" type="hinge"/>
        <geom class="arm" fromto="0 0 0 0.12 0 0" name="link1" size=".01" type="capsule"/>
        <body name="hand" pos="0.12 0 0">
          <joint axis="0 0 1" name="wrist" range="-2.5 2.5" type="hinge"/>
          <geom class="arm" fromto="0 0 0 0.03 0 0" name="link2" size=".01" type="capsule"/>
          <geom class="arm" name="palm" pos="0.035 0 0" size="0.005 0.05 0.012" type="box"/>
          <!-- gripper centre: between the finger pads, where a grasped puck sits (5 mm clear of the palm) -->
          <site name="grip" pos="0.065 0 0" size=".006" rgba="0.0 0.8 0.6 1"/>
          <body name="finger_l" pos="0.04 0.005 0">
            <joint class="finger" axis="0 1 0" name="finger_l"/>
            <geom class="finger" name="finger_l" pos="0.0225 0.004 0"/>
          </body>
          <body name="finger_r" pos="0.04 -0.005 0">
            <joint class="finger" axis="0 -1 0" name="finger_r"/>
            <geom class="finger" name="finger_r" pos="0.0225 -0.004 0"/>
          </body>
        </body>
      </body>
    </body>
    <body name="object" pos="0 0 .02">
      <joint armature="0" axis="1 0 0" damping="0.5" limited="false" name="object_x" type="slide"/>
      <joint armature="0" axis="0 1 0" damping="0.5" limited="false" name="object_y" type="slide"/>
      <geom name="object" conaffinity="1" contype="0" rgba="0.9 0.6 0.1 1" size=".02 .015" type="cylinder"/>
    </body>
  </worldbody>
  <tendon>
    <fixed name="fingers">
      <joint joint="finger_l" coef="1"/>
      <joint joint="finger_r" coef="1"/>
    </fixed>
  </tendon>
  <equality>
    <joint joint1="finger_r" joint2="finger_l" polycoef="0 1 0 0 0"/>
  </equality>
  <actuator>
    <motor ctrllimited="true" ctrlrange="-1.0 1.0" gear="1.5" joint="joint0"/>
    <motor ctrllimited="true" ctrlrange="-1.0 1.0" gear="1.5" joint="joint1"/>
    <motor ctrllimited="true" ctrlrange="-1.0 1.0" gear="1.5" joint="wrist"/>
    <!-- +1 opens, -1 closes (squeezing force 4 N per finger) -->
    <motor ctrllimited="true" ctrlrange="-1.0 1.0" gear="4.0" tendon="fingers"/>
  </actuator>
</mujoco>
