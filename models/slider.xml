<!--
  accfb-mujoco plant: a 1 kg mass on a horizontal rail, held by a spring and a damper,
  driven by a force, and measured by an accelerometer only.

      m xddot + c xdot + k x = u        (SI units throughout)

  This file is the single source of the plant's parameters: the Python code reads the mass,
  damping, stiffness, timestep and initial state from the compiled model.
-->
<mujoco model="accfb_slider">
  <!-- RK4 at 1 ms: the trajectory follows the exact zero-order-hold solution to ~1e-13 m,
       and the accelerometer reads the acceleration at the start of each step.
       Gravity acts along -z, orthogonal to the rail, so it does no work on the slider. -->
  <option timestep="0.001" integrator="RK4" gravity="0 0 -9.81"/>

  <default>
    <default class="slider">
      <!-- stiffness: k in N/m; damping: c in N*s/m; springref: spring rest position in m -->
      <joint type="slide" axis="1 0 0" stiffness="4" damping="2" springref="0"
             armature="0" frictionloss="0" limited="false"/>
      <!-- the mass comes from the inertial element only, never from geom density -->
      <geom type="box" size="0.1 0.08 0.06" mass="0" contype="0" conaffinity="0"
            rgba="0.85 0.45 0.15 1"/>
    </default>
  </default>

  <worldbody>
    <light name="top" pos="0 0 2" dir="0 0 -1"/>
    <!-- the rail: a visual guide along x, from -1 m to +2 m -->
    <geom name="rail" type="capsule" fromto="-1 0 -0.07 2 0 -0.07" size="0.01"
          contype="0" conaffinity="0" rgba="0.5 0.5 0.5 1"/>
    <body name="cart" pos="0 0 0" childclass="slider">
      <!-- m = 1 kg; the inertia tensor (kg*m^2) is irrelevant on a slide joint -->
      <inertial pos="0 0 0" mass="1" diaginertia="0.01 0.01 0.01"/>
      <joint name="slide"/>
      <geom name="cart_box"/>
      <!-- the accelerometer's site, aligned with the body: its x axis is the rail -->
      <site name="imu" pos="0 0 0" size="0.01"/>
    </body>
  </worldbody>

  <actuator>
    <!-- u in N: force along the rail, gear 1, no control or force limit -->
    <motor name="force" joint="slide" gear="1" ctrllimited="false" forcelimited="false"/>
  </actuator>

  <sensor>
    <!-- the only measurement the estimator sees, in m/s^2 (proper acceleration, site frame) -->
    <accelerometer name="accel" site="imu"/>
    <!-- ground truth, for recording and tests only: x in m, xdot in m/s -->
    <jointpos name="x_true" joint="slide"/>
    <jointvel name="xdot_true" joint="slide"/>
  </sensor>

  <keyframe>
    <!-- x(0) = 0.1 m, xdot(0) = -0.4 m/s, zero force -->
    <key name="initial" qpos="0.1" qvel="-0.4" ctrl="0"/>
  </keyframe>
</mujoco>
