<!-- Task peg_insert: pick a square peg (2.4 cm) and insert it into a 4.0 cm square socket (8 mm clearance per side). -->
<mujoco model="peg_insert">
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
    <body name="peg" pos="0.1 0 0.04">
      <freejoint name="peg"/>
      <inertial pos="0 0 0" mass="0.06" diaginertia="3.5e-5 3.5e-5 6e-6"/>
      <geom name="peg" class="object" type="box" size="0.012 0.012 0.04" rgba="0.2 0.5 0.9 1"/>
    </body>
    <body name="socket" pos="-0.1 0.1 0" mocap="true">
      <!-- four walls around a 4.0 cm square opening, 3 cm tall -->
      <geom name="socket_wall0" class="fixture" type="box" pos="0.03 0 0.015" size="0.01 0.04 0.015"/>
      <geom name="socket_wall1" class="fixture" type="box" pos="-0.03 0 0.015" size="0.01 0.04 0.015"/>
      <geom name="socket_wall2" class="fixture" type="box" pos="0 0.03 0.015" size="0.02 0.01 0.015"/>
      <geom name="socket_wall3" class="fixture" type="box" pos="0 -0.03 0.015" size="0.02 0.01 0.015"/>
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
