<!--
  Unitree Go2, written for mjxplan from published inertial and geometric figures
  (see README.md in this folder). Primitive geoms only.

  Collision scheme: robot collision geoms have contype=0 conaffinity=1 and world geoms
  (floor, stones) have contype=1 conaffinity=0, so only robot-world pairs are ever generated
  (no self-collision). The feet (spheres) are the only geoms meant to touch the world; the
  trunk (box), head (sphere), hips, thighs and shanks (capsules, the shanks covering the knees)
  collide too, and any contact of theirs is a failed transition (mjxplan.rollout). Their
  density is 0: the bodies' <inertial> elements alone give the dynamics. Visual geoms have
  contype=conaffinity=0.

  max_contact_points (MJX only; MuJoCo C ignores it): MJX keeps a fixed row of constraints for
  every contact any pair could produce (33 on flat ground) and the solver pays for all of them
  every step; it keeps only the 16 most penetrating. Contacts with no penetration carry no
  force, so the physics is unchanged whenever at most 16 contacts penetrate at once (standing:
  4). See README.md for the counts and the measured cost.
-->
<mujoco model="go2">
  <compiler angle="radian" autolimits="true"/>

  <option timestep="0.002" iterations="4" ls_iterations="8" cone="pyramidal" solver="Newton"
          integrator="Euler">
    <flag eulerdamp="disable"/>
  </option>

  <default>
    <default class="go2">
      <joint damping="0.2" armature="0.01" frictionloss="0"/>
      <motor ctrlrange="-23.7 23.7"/>
      <default class="abduction">
        <joint axis="1 0 0" range="-1.0472 1.0472"/>
      </default>
      <default class="front_hip">
        <joint axis="0 1 0" range="-1.5708 3.4907"/>
      </default>
      <default class="back_hip">
        <joint axis="0 1 0" range="-0.5236 4.5379"/>
      </default>
      <default class="knee">
        <joint axis="0 1 0" range="-2.7227 -0.83776"/>
        <motor ctrlrange="-45.43 45.43"/>
      </default>
      <default class="visual">
        <geom contype="0" conaffinity="0" group="2" density="0" rgba="0.25 0.25 0.28 1"/>
      </default>
      <default class="collision">
        <geom contype="0" conaffinity="1" group="3" density="0" rgba="0.8 0.3 0.3 0.5" solref="0.01 1"/>
        <default class="foot">
          <geom type="sphere" size="0.022" pos="-0.002 0 -0.213" friction="0.8 0.02 0.01"
                rgba="0.1 0.1 0.1 1"/>
        </default>
        <default class="shank">
          <geom type="capsule" size="0.012" fromto="0 0 0 -0.002 0 -0.17"/>
        </default>
        <!-- Hip motor housing and thigh: the visual capsules' shapes (pos of the hip per side). -->
        <default class="hip">
          <geom type="capsule" size="0.046 0.02" quat="0.7071068 0.7071068 0 0"/>
        </default>
        <default class="thigh">
          <geom type="capsule" size="0.02" fromto="0 0 0 0 0 -0.213"/>
        </default>
      </default>
    </default>
  </default>

  <custom>
    <numeric name="max_contact_points" data="16"/>
  </custom>

  <worldbody>
    <body name="base" pos="0 0 0.29" childclass="go2">
      <freejoint name="root"/>
      <inertial pos="0.021112 0 -0.005366" mass="6.921" diaginertia="0.0245 0.0981 0.1070"/>
      <geom name="trunk" class="collision" type="box" size="0.1881 0.04675 0.057"/>
      <geom class="visual" type="box" size="0.1881 0.04675 0.057" rgba="0.85 0.85 0.88 1"/>
      <geom class="visual" type="box" size="0.03 0.03 0.02" pos="0.2 0 0.02" rgba="0.1 0.1 0.1 1"/>
      <!-- Head: a sphere around the visual box (a box would meet the stones box-box: see README). -->
      <geom name="head" class="collision" type="sphere" size="0.03" pos="0.2 0 0.02"/>
      <site name="imu" pos="0 0 0"/>

      <body name="FL_hip" pos="0.1934 0.0465 0">
        <inertial pos="-0.0054 0.00194 -0.0001" mass="0.678" diaginertia="0.00088 0.0006 0.00048"/>
        <joint name="FL_hip_joint" class="abduction"/>
        <geom class="visual" type="capsule" size="0.046 0.02" quat="0.7071068 0.7071068 0 0"
              pos="0 0.055 0"/>
        <geom name="FL_hip" class="hip" pos="0 0.055 0"/>
        <body name="FL_thigh" pos="0 0.0955 0">
          <inertial pos="-0.00374 -0.0223 -0.0327" mass="1.152" diaginertia="0.0059 0.0058 0.00088"/>
          <joint name="FL_thigh_joint" class="front_hip"/>
          <geom class="visual" type="capsule" size="0.02" fromto="0 0 0 0 0 -0.213"/>
          <geom name="FL_thigh" class="thigh"/>
          <body name="FL_calf" pos="0 0 -0.213">
            <inertial pos="0.0063 -0.0006 -0.1414" mass="0.2414" diaginertia="0.00149 0.00146 0.000053"/>
            <joint name="FL_calf_joint" class="knee"/>
            <geom class="visual" type="capsule" size="0.013" fromto="0 0 0 -0.002 0 -0.2"/>
            <geom name="FL_shank" class="shank"/>
            <geom name="FL_foot" class="foot"/>
            <site name="FL_foot" pos="-0.002 0 -0.213"/>
          </body>
        </body>
      </body>

      <body name="FR_hip" pos="0.1934 -0.0465 0">
        <inertial pos="-0.0054 -0.00194 -0.0001" mass="0.678" diaginertia="0.00088 0.0006 0.00048"/>
        <joint name="FR_hip_joint" class="abduction"/>
        <geom class="visual" type="capsule" size="0.046 0.02" quat="0.7071068 0.7071068 0 0"
              pos="0 -0.055 0"/>
        <geom name="FR_hip" class="hip" pos="0 -0.055 0"/>
        <body name="FR_thigh" pos="0 -0.0955 0">
          <inertial pos="-0.00374 0.0223 -0.0327" mass="1.152" diaginertia="0.0059 0.0058 0.00088"/>
          <joint name="FR_thigh_joint" class="front_hip"/>
          <geom class="visual" type="capsule" size="0.02" fromto="0 0 0 0 0 -0.213"/>
          <geom name="FR_thigh" class="thigh"/>
          <body name="FR_calf" pos="0 0 -0.213">
            <inertial pos="0.0063 0.0006 -0.1414" mass="0.2414" diaginertia="0.00149 0.00146 0.000053"/>
            <joint name="FR_calf_joint" class="knee"/>
            <geom class="visual" type="capsule" size="0.013" fromto="0 0 0 -0.002 0 -0.2"/>
            <geom name="FR_shank" class="shank"/>
            <geom name="FR_foot" class="foot"/>
            <site name="FR_foot" pos="-0.002 0 -0.213"/>
          </body>
        </body>
      </body>

      <body name="RL_hip" pos="-0.1934 0.0465 0">
        <inertial pos="0.0054 0.00194 -0.0001" mass="0.678" diaginertia="0.00088 0.0006 0.00048"/>
        <joint name="RL_hip_joint" class="abduction"/>
        <geom class="visual" type="capsule" size="0.046 0.02" quat="0.7071068 0.7071068 0 0"
              pos="0 0.055 0"/>
        <geom name="RL_hip" class="hip" pos="0 0.055 0"/>
        <body name="RL_thigh" pos="0 0.0955 0">
          <inertial pos="-0.00374 -0.0223 -0.0327" mass="1.152" diaginertia="0.0059 0.0058 0.00088"/>
          <joint name="RL_thigh_joint" class="back_hip"/>
          <geom class="visual" type="capsule" size="0.02" fromto="0 0 0 0 0 -0.213"/>
          <geom name="RL_thigh" class="thigh"/>
          <body name="RL_calf" pos="0 0 -0.213">
            <inertial pos="0.0063 -0.0006 -0.1414" mass="0.2414" diaginertia="0.00149 0.00146 0.000053"/>
            <joint name="RL_calf_joint" class="knee"/>
            <geom class="visual" type="capsule" size="0.013" fromto="0 0 0 -0.002 0 -0.2"/>
            <geom name="RL_shank" class="shank"/>
            <geom name="RL_foot" class="foot"/>
            <site name="RL_foot" pos="-0.002 0 -0.213"/>
          </body>
        </body>
      </body>

      <body name="RR_hip" pos="-0.1934 -0.0465 0">
        <inertial pos="0.0054 -0.00194 -0.0001" mass="0.678" diaginertia="0.00088 0.0006 0.00048"/>
        <joint name="RR_hip_joint" class="abduction"/>
        <geom class="visual" type="capsule" size="0.046 0.02" quat="0.7071068 0.7071068 0 0"
              pos="0 -0.055 0"/>
        <geom name="RR_hip" class="hip" pos="0 -0.055 0"/>
        <body name="RR_thigh" pos="0 -0.0955 0">
          <inertial pos="-0.00374 0.0223 -0.0327" mass="1.152" diaginertia="0.0059 0.0058 0.00088"/>
          <joint name="RR_thigh_joint" class="back_hip"/>
          <geom class="visual" type="capsule" size="0.02" fromto="0 0 0 0 0 -0.213"/>
          <geom name="RR_thigh" class="thigh"/>
          <body name="RR_calf" pos="0 0 -0.213">
            <inertial pos="0.0063 0.0006 -0.1414" mass="0.2414" diaginertia="0.00149 0.00146 0.000053"/>
            <joint name="RR_calf_joint" class="knee"/>
            <geom class="visual" type="capsule" size="0.013" fromto="0 0 0 -0.002 0 -0.2"/>
            <geom name="RR_shank" class="shank"/>
            <geom name="RR_foot" class="foot"/>
            <site name="RR_foot" pos="-0.002 0 -0.213"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <motor class="abduction" name="FL_hip" joint="FL_hip_joint"/>
    <motor class="front_hip" name="FL_thigh" joint="FL_thigh_joint"/>
    <motor class="knee" name="FL_calf" joint="FL_calf_joint"/>
    <motor class="abduction" name="FR_hip" joint="FR_hip_joint"/>
    <motor class="front_hip" name="FR_thigh" joint="FR_thigh_joint"/>
    <motor class="knee" name="FR_calf" joint="FR_calf_joint"/>
    <motor class="abduction" name="RL_hip" joint="RL_hip_joint"/>
    <motor class="back_hip" name="RL_thigh" joint="RL_thigh_joint"/>
    <motor class="knee" name="RL_calf" joint="RL_calf_joint"/>
    <motor class="abduction" name="RR_hip" joint="RR_hip_joint"/>
    <motor class="back_hip" name="RR_thigh" joint="RR_thigh_joint"/>
    <motor class="knee" name="RR_calf" joint="RR_calf_joint"/>
  </actuator>

  <keyframe>
    <!-- Home pose: every leg (0, 0.9, -1.8). The base is set so that the feet touch the ground
         (z = 0.2648 leg drop + 0.022 foot radius); the published 0.27 m puts them 1.8 cm in. -->
    <key name="home" qpos="0 0 0.288 1 0 0 0  0 0.9 -1.8  0 0.9 -1.8  0 0.9 -1.8  0 0.9 -1.8"
         ctrl="0 0 0 0 0 0 0 0 0 0 0 0"/>
  </keyframe>
</mujoco>
