<!--
  accfb-mujoco plant: two carts on a horizontal rail, a spring and a damper from cart 1 to the
  wall and another between the carts, a force on cart 1, and one accelerometer on cart 2 (the
  only measurement: non-collocated with the force).

      M qddot + D qdot + K q = b u,   q = [q1, q2] the carts' positions in m   (SI units throughout)

      M = diag(m1, m2),  K = [[k1 + k2, -k2], [-k2, k2]],  D = [[c1 + c2, -c2], [-c2, c2]],  b = [1, 0]

  This file is the single source of the plant's parameters: the Python code reads the masses,
  springs, dampers, the motor, the accelerometer, the timestep and the initial state from the
  compiled model.
-->
<mujoco model="accfb_chain2">
  <!-- RK4 at 1 ms: the trajectory follows the exact zero-order-hold solution to ~1e-12 m, and the
       accelerometer reads the acceleration at the start of each step. Gravity acts along -z,
       orthogonal to the rail, so it does no work on the carts. -->
  <option timestep="0.001" integrator="RK4" gravity="0 0 -9.81"/>

  <default>
    <default class="cart">
      <!-- a slide joint along the rail; stiffness in N/m, damping in N*s/m, springref in m -->
      <joint type="slide" axis="1 0 0" stiffness="0" damping="0" springref="0"
             armature="0" frictionloss="0" limited="false"/>
      <!-- the mass comes from the inertial element only, never from geom density -->
      <geom type="box" size="0.1 0.08 0.06" mass="0" contype="0" conaffinity="0"
            rgba="0.85 0.45 0.15 1"/>
      <site size="0.01"/>
    </default>
    <default class="coupling">
      <!-- a spring and damper between two carts: stiffness in N/m, damping in N*s/m,
           rest length 0 m of the fixed tendon q_j - q_i -->
      <tendon stiffness="0" damping="0" springlength="0" frictionloss="0" limited="false"/>
    </default>
  </default>

  <worldbody>
    <light name="top" pos="0.5 0 2" dir="0 0 -1"/>
    <!-- the rail: a visual guide along x, from -1 m to +3 m -->
    <geom name="rail" type="capsule" fromto="-1 0 -0.07 3 0 -0.07" size="0.01"
          contype="0" conaffinity="0" rgba="0.5 0.5 0.5 1"/>
    <!-- cart 1: m1 = 1 kg, tied to the wall by k1 = 4 N/m and c1 = 2 N*s/m -->
    <body name="cart1" pos="0 0 0" childclass="cart">
      <inertial pos="0 0 0" mass="1" diaginertia="0.01 0.01 0.01"/>
      <joint name="slide1" stiffness="4" damping="2"/>
      <geom name="cart1_box"/>
      <site name="cart1_site"/>
    </body>
    <!-- cart 2: m2 = 0.5 kg, 0.5 m further along the rail (q2 = 0 there); carries the accelerometer -->
    <body name="cart2" pos="0.5 0 0" childclass="cart">
      <inertial pos="0 0 0" mass="0.5" diaginertia="0.005 0.005 0.005"/>
      <joint name="slide2"/>
      <geom name="cart2_box" rgba="0.2 0.5 0.85 1"/>
      <!-- the accelerometer's site, aligned with the body: its x axis is the rail -->
      <site name="imu2"/>
    </body>
  </worldbody>

  <tendon>
    <!-- the spring and damper between the carts: k2 = 2 N/m, c2 = 0.3 N*s/m on q2 - q1 -->
    <fixed name="spring12" class="coupling" stiffness="2" damping="0.3">
      <joint joint="slide2" coef="1"/>
      <joint joint="slide1" coef="-1"/>
    </fixed>
  </tendon>

  <actuator>
    <!-- u in N: force along the rail on cart 1, gear 1, no control or force limit -->
    <motor name="force" joint="slide1" gear="1" ctrllimited="false" forcelimited="false"/>
  </actuator>

  <sensor>
    <!-- the only measurement the estimator sees, in m/s^2 (proper acceleration, site frame) -->
    <accelerometer name="accel2" site="imu2"/>
    <!-- ground truth, for recording and tests only: q in m, qdot in m/s -->
    <jointpos name="q1_true" joint="slide1"/>
    <jointpos name="q2_true" joint="slide2"/>
    <jointvel name="q1dot_true" joint="slide1"/>
    <jointvel name="q2dot_true" joint="slide2"/>
  </sensor>

  <keyframe>
    <!-- q(0) = [0.1, -0.05] m, qdot(0) = [-0.4, 0.2] m/s, zero force -->
    <key name="initial" qpos="0.1 -0.05" qvel="-0.4 0.2" ctrl="0"/>
  </keyframe>
</mujoco>
