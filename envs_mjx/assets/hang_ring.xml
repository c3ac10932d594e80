<!-- Task hang_ring: pick a square ring (four capsules) by one side and hang it over a vertical post (the post through its opening). -->
<mujoco model="hang_ring">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.005" iterations="5" ls_iterations="8" integrator="implicitfast">
    <flag eulerdamp="disable"/>
  </option>
  <include file="gantry_robot.xml"/>
  <default>
    <default class="object">
      <!-- objects: collide with the floor (1), the finger pads (2) and static fixtures (8) -->
      <geom contype="1" conaffinity="11" condim="4" friction="1.0 0.02 0.001" density="0"/>
    </default>
    <default class="fixture">
      <!-- static fixtures: collide with objects only (never with the floor or the fingers) -->
      <geom contype="8" conaffinity="0" condim="3" friction="0.6 0.02 0.001" density="0" rgba="0.55 0.45 0.35 1"/>
    </default>
    <default class="marker">
      <geom contype="0" conaffinity="0" density="0"/>
    </default>
  </default>
  <worldbody>
    <light pos="0 0 1.5" dir="0 0 -1"/>
    <geom name="floor" type="plane" size="0.6 0.6 0.05" contype="1" conaffinity="1" rgba="0.8 0.75 0.7 1"/>
    <body name="ring" pos="0.1 0 0.006">
      <freejoint name="ring"/>
      <inertial pos="0 0 0" mass="0.04" diaginertia="3e-5 3e-5 6e-5"/>
      <!-- outer 8 cm, inner opening 5.6 cm. Sides 0 / 1 (at +-x of the ring frame) are the grasp
           handles and touch the fingers; sides 2 / 3 collide with the floor and the post only. -->
      <geom name="ring_side0" class="object" type="box" pos="0.034 0 0" size="0.006 0.04 0.006" rgba="0.9 0.7 0.1 1"/>
      <geom name="ring_side1" class="object" type="box" pos="-0.034 0 0" size="0.006 0.04 0.006" rgba="0.9 0.7 0.1 1"/>
      <geom name="ring_side2" class="object" type="box" pos="0 0.034 0" size="0.028 0.006 0.006" conaffinity="9" rgba="0.9 0.7 0.1 1"/>
      <geom name="ring_side3" class="object" type="box" pos="0 -0.034 0" size="0.028 0.006 0.006" conaffinity="9" rgba="0.9 0.7 0.1 1"/>
    </body>
    <body name="post" pos="-0.1 0.1 0" mocap="true">
      <geom name="post" class="fixture" type="capsule" fromto="0 0 0 0 0 0.09" size="0.008"/>
    </body>
    <!-- distractors (randomized setting only; removed from the clean model) -->
    <body name="distractor0" pos="0.3 0.3 0.015">
      <freejoint name="distractor0"/>
      <inertial pos="0 0 0" mass="0.05" diaginertia="7.5e-6 7.5e-6 7.5e-6"/>
      <geom name="distractor0" class="object" type="box" size="0.015 0.015 0.015" rgba="0.6 0.6 0.6 1"/>
    </body>
    <body name="distractor1" pos="-0.3 0.3 0.015">
      <freejoint name="distractor1"/>
      <inertial pos="0 0 0" mass="0.05" diaginertia="7.5e-6 7.5e-6 7.5e-6"/>
      <geom name="distractor1" class="object" type="box" size="0.015 0.015 0.015" rgba="0.6 0.6 0.6 1"/>
    </body>
  </worldbody>
</mujoco>
