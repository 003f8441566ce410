<!-- Ball-in-a-cup, 3D (reirl_torch). See docs/ball_in_cup.md.
  Cup: translation-only body on 3 slide joints (x, y, z), gravity compensated, 2 kg; ring of 16 thin boxes
  (inner radius 4 cm, depth 8 cm) plus a bottom plate; body origin = centre of the inner bottom surface.
  Action = commanded Cartesian cup acceleration [m/s^2]: each axis is an integrator-dyntype actuator
  (act = integral of the command = velocity reference) tracked by a stiff velocity servo
  (force = kv (act - qvel), kv = 400 N s/m, time constant m/kv = 5 ms; implicit in implicitfast).
  Ball: free joint, radius 2 cm, 20 g, on a string = spatial tendon from 1 cm under the cup bottom to the
  ball centre with the one-sided length limit 0.40 m. Contacts stiff and critically damped. Step 2 ms.
-->
<mujoco model="ball_in_cup">
  <compiler angle="degree" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast" gravity="0 0 -9.81"/>
  <default>
    <geom solref="0.004 1" solimp="0.95 0.99 0.001" friction="0.5 0.005 0.0001" condim="3"/>
    <default class="cup">
      <geom rgba="0.8 0.3 0.2 1" mass="0.1" contype="1" conaffinity="2"/>
    </default>
  </default>
  <worldbody>
    <light name="top" pos="0 0 3" dir="0 0 -1" directional="true"/>
    <camera name="side" pos="0 -1.6 0.0" xyaxes="1 0 0 0 0 1"/>
    <body name="cup" pos="0 0 0" gravcomp="1">
      <joint name="cup_x" type="slide" axis="1 0 0" damping="0"/>
      <joint name="cup_y" type="slide" axis="0 1 0" damping="0"/>
      <joint name="cup_z" type="slide" axis="0 0 1" damping="0"/>
      <geom name="bottom" class="cup" type="cylinder" size="0.0450 0.005" pos="0 0 -0.005" mass="0.4"/>
      <geom name="wall0" class="cup" type="box" size="0.0025 0.0100 0.04" pos="0.04250 0.00000 0.04" euler="0 0 0.000"/>
      <geom name="wall1" class="cup" type="box" size="0.0025 0.0100 0.04" pos="0.03926 0.01626 0.04" euler="0 0 22.500"/>
      <geom name="wall2" class="cup" type="box" size="0.0025 0.0100 0.04" pos="0.03005 0.03005 0.04" euler="0 0 45.000"/>
      <geom name="wall3" class="cup" type="box" size="0.0025 0.0100 0.04" pos="0.01626 0.03926 0.04" euler="0 0 67.500"/>
      <geom name="wall4" class="cup" type="box" size="0.0025 0.0100 0.04" pos="0.00000 0.04250 0.04" euler="0 0 90.000"/>
      <geom name="wall5" class="cup" type="box" size="0.0025 0.0100 0.04" pos="-0.01626 0.03926 0.04" euler="0 0 112.500"/>
      <geom name="wall6" class="cup" type="box" size="0.0025 0.0100 0.04" pos="-0.03005 0.03005 0.04" euler="0 0 135.000"/>
      <geom name="wall7" class="cup" type="box" size="0.0025 0.0100 0.04" pos="-0.03926 0.01626 0.04" euler="0 0 157.500"/>
      <geom name="wall8" class="cup" type="box" size="0.0025 0.0100 0.04" pos="-0.04250 0.00000 0.04" euler="0 0 180.000"/>
      <geom name="wall9" class="cup" type="box" size="0.0025 0.0100 0.04" pos="-0.03926 -0.01626 0.04" euler="0 0 202.500"/>
      <geom name="wall10" class="cup" type="box" size="0.0025 0.0100 0.04" pos="-0.03005 -0.03005 0.04" euler="0 0 225.000"/>
      <geom name="wall11" class="cup" type="box" size="0.0025 0.0100 0.04" pos="-0.01626 -0.03926 0.04" euler="0 0 247.500"/>
      <geom name="wall12" class="cup" type="box" size="0.0025 0.0100 0.04" pos="-0.00000 -0.04250 0.04" euler="0 0 270.000"/>
      <geom name="wall13" class="cup" type="box" size="0.0025 0.0100 0.04" pos="0.01626 -0.03926 0.04" euler="0 0 292.500"/>
      <geom name="wall14" class="cup" type="box" size="0.0025 0.0100 0.04" pos="0.03005 -0.03005 0.04" euler="0 0 315.000"/>
      <geom name="wall15" class="cup" type="box" size="0.0025 0.0100 0.04" pos="0.03926 -0.01626 0.04" euler="0 0 337.500"/>
      <site name="anchor" pos="0 0 -0.02" size="0.004"/>
      <site name="rim" pos="0 0 0.08" size="0.004" rgba="0 1 0 1"/>
    </body>
    <body name="ball" pos="0 0 -0.42">
      <freejoint name="ball_free"/>
      <geom name="ball" type="sphere" size="0.02" mass="0.02" rgba="0.2 0.3 0.9 1" contype="2" conaffinity="1"/>
      <site name="ball" pos="0 0 0" size="0.004"/>
    </body>
  </worldbody>
  <tendon>
    <spatial name="string" limited="true" range="0 0.4" width="0.001" solreflimit="0.004 1">
      <site site="anchor"/>
      <site site="ball"/>
    </spatial>
  </tendon>
  <actuator>
    <general name="acc_x" joint="cup_x" dyntype="integrator" gainprm="400" biastype="affine" biasprm="0 0 -400" ctrlrange="-40 40"/>
    <general name="acc_y" joint="cup_y" dyntype="integrator" gainprm="400" biastype="affine" biasprm="0 0 -400" ctrlrange="-40 40"/>
    <general name="acc_z" joint="cup_z" dyntype="integrator" gainprm="400" biastype="affine" biasprm="0 0 -400" ctrlrange="-40 40"/>
  </actuator>
  <sensor>
    <contact name="ball_cup_contact" body1="ball" body2="cup" data="found" num="1"/>
  </sensor>
</mujoco>
