<!-- Cartesian gantry arm (x, y, z slides + yaw hinge) with a parallel-jaw gripper (two slide
     fingers). The joint coordinates x, y, z are the tool-centre point (TCP) in world frame: the
     TCP sits between the finger pads at their mid height. Collision: only the two finger boxes
     and the pusher sphere collide (contype bit 2); every other robot geom is visual only.
     Included by every task scene (envs_mjx/assets/<task>.xml). -->
<mujoco>
  <default>
    <default class="robot">
      <joint damping="0" armature="0.01"/>
      <geom contype="0" conaffinity="0" group="1" density="0"/>
      <default class="finger_pad">
        <!-- collides with objects (conaffinity bit 1); never with the floor -->
        <geom contype="2" conaffinity="0" condim="4" friction="1.5 0.02 0.001"
              solref="0.01 1" solimp="0.95 0.99 0.001" group="3"/>
      </default>
    </default>
  </default>
  <worldbody>
    <body name="gantry_x" childclass="robot" gravcomp="1">
      <inertial pos="0 0 0" mass="0.6" diaginertia="0.01 0.01 0.01"/>
      <joint name="x" type="slide" axis="1 0 0" range="-0.45 0.45"/>
      <body name="gantry_y" gravcomp="1">
        <inertial pos="0 0 0" mass="0.4" diaginertia="0.01 0.01 0.01"/>
        <joint name="y" type="slide" axis="0 1 0" range="-0.45 0.45"/>
        <body name="gantry_z" gravcomp="1">
          <inertial pos="0 0 0" mass="0.3" diaginertia="0.005 0.005 0.005"/>
          <joint name="z" type="slide" axis="0 0 1" range="0.016 0.45"/>
          <body name="hand" gravcomp="1">
            <inertial pos="0 0 0.05" mass="0.2" diaginertia="0.001 0.001 0.001"/>
            <joint name="yaw" type="hinge" axis="0 0 1" range="-3.2 3.2"/>
            <site name="tcp" pos="0 0 0" size="0.005" rgba="1 0 0 1"/>
            <geom name="palm" type="box" pos="0 0 0.04" size="0.012 0.06 0.012" rgba="0.3 0.3 0.35 1"/>
            <geom name="column" type="capsule" fromto="0 0 0.05 0 0 0.5" size="0.012" rgba="0.5 0.5 0.55 1"/>
            <!-- pusher: a sphere between the fingers, above their tips, for pressing buttons -->
            <geom name="pusher" type="sphere" pos="0 0 0.012" size="0.008" contype="4" conaffinity="0"
                  group="3" rgba="0.9 0.6 0.1 1"/>
            <body name="finger_left" pos="0 0.045 0" gravcomp="1">
              <inertial pos="0 0 0" mass="0.05" diaginertia="1e-4 1e-4 1e-4"/>
              <joint name="finger_left" type="slide" axis="0 -1 0" range="0 0.04"/>
              <geom name="finger_left_pad" class="finger_pad" type="box" size="0.012 0.005 0.025" rgba="0.8 0.2 0.2 1"/>
            </body>
            <body name="finger_right" pos="0 -0.045 0" gravcomp="1">
              <inertial pos="0 0 0" mass="0.05" diaginertia="1e-4 1e-4 1e-4"/>
              <joint name="finger_right" type="slide" axis="0 1 0" range="0 0.04"/>
              <geom name="finger_right_pad" class="finger_pad" type="box" size="0.012 0.005 0.025" rgba="0.8 0.2 0.2 1"/>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <position name="x" joint="x" kp="3000" kv="110" ctrlrange="-0.45 0.45" forcerange="-150 150"/>
    <position name="y" joint="y" kp="3000" kv="110" ctrlrange="-0.45 0.45" forcerange="-150 150"/>
    <position name="z" joint="z" kp="3000" kv="110" ctrlrange="0.016 0.45" forcerange="-150 150"/>
    <position name="yaw" joint="yaw" kp="10" kv="0.6" ctrlrange="-3.2 3.2" forcerange="-5 5"/>
    <position name="finger_left" joint="finger_left" kp="1000" kv="12" ctrlrange="0 0.04" forcerange="-30 30"/>
    <position name="finger_right" joint="finger_right" kp="1000" kv="12" ctrlrange="0 0.04" forcerange="-30 30"/>
  </actuator>
</mujoco>
