<!-- Task press_buttons: press the first button, then the second (1.6 cm caps on spring slides). -->
<mujoco model="press_buttons">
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
    <!-- button a: the cap rides on heavily damped x / y slides (placed per instance through
         qpos) and a sprung z slide; it collides only with the pusher sphere (conaffinity bit 4) -->
    <body name="button_a" pos="0 0 0.045">
      <joint name="button_a_x" type="slide" axis="1 0 0" damping="2000" armature="5"/>
      <joint name="button_a_y" type="slide" axis="0 1 0" damping="2000" armature="5"/>
      <joint name="button_a" type="slide" axis="0 0 1" range="-0.015 0" stiffness="60" springref="0.01" damping="1"/>
      <inertial pos="0 0 0" mass="0.02" diaginertia="1e-6 1e-6 1e-6"/>
      <geom name="button_a" type="box" size="0.008 0.008 0.006" contype="0" conaffinity="4" condim="3" rgba="0.9 0.1 0.1 1"/>
      <geom name="button_a_stem" class="marker" type="cylinder" pos="0 0 -0.025" size="0.012 0.02" rgba="0.3 0.3 0.3 1"/>
    </body>
    <!-- button b: the cap rides on heavily damped x / y slides (placed per instance through
         qpos) and a sprung z slide; it collides only with the pusher sphere (conaffinity bit 4) -->
    <body name="button_b" pos="0 0 0.045">
      <joint name="button_b_x" type="slide" axis="1 0 0" damping="2000" armature="5"/>
      <joint name="button_b_y" type="slide" axis="0 1 0" damping="2000" armature="5"/>
      <joint name="button_b" type="slide" axis="0 0 1" range="-0.015 0" stiffness="60" springref="0.01" damping="1"/>
      <inertial pos="0 0 0" mass="0.02" diaginertia="1e-6 1e-6 1e-6"/>
      <geom name="button_b" type="box" size="0.008 0.008 0.006" contype="0" conaffinity="4" condim="3" rgba="0.1 0.1 0.9 1"/>
      <geom name="button_b_stem" class="marker" type="cylinder" pos="0 0 -0.025" size="0.012 0.02" rgba="0.3 0.3 0.3 1"/>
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
