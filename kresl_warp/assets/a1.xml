<!--
  Unitree A1 for kresl, written from the published numbers of the Unitree A1 URDF as used by
  motion_imitation/PyBullet (the simulator the paper ran): link masses, COM offsets, inertias,
  joint offsets, axes and limits; 33.5 N*m motors. Collision shapes are primitives
  (box trunk, capsule thigh/calf, sphere feet r = 0.02 m).

  Calf inertials fuse the URDF calf (0.166 kg) and foot (0.06 kg) by the parallel-axis theorem.
  Joint zero is the straight leg hanging down; the nominal stand is q = (0, 0.9, -1.8) per leg.
  Leg order FR, FL, RR, RL. Torques come from kresl's explicit PD (control.joint_f), so there
  are no MuJoCo actuators; the torque clamp lives in kernels/pd.py.
-->
<mujoco model="a1">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.001"/>

  <default>
    <joint damping="0.0" armature="0.005" frictionloss="0.0"/>
    <geom friction="0.8 0.02 0.01" condim="3"/>
    <default class="abduction">
      <joint axis="1 0 0" range="-0.802851 0.802851"/>
    </default>
    <default class="hip">
      <joint axis="0 1 0" range="-1.0472 4.18879"/>
    </default>
    <default class="knee">
      <joint axis="0 1 0" range="-2.69653 -0.916298"/>
    </default>
    <default class="thigh_geom">
      <geom type="capsule" size="0.015" fromto="0 0 -0.03 0 0 -0.17" rgba="0.3 0.3 0.3 1"/>
    </default>
    <default class="calf_geom">
      <geom type="capsule" size="0.01" fromto="0 0 -0.03 0 0 -0.165" rgba="0.3 0.3 0.3 1"/>
    </default>
    <default class="foot_geom">
      <geom type="sphere" size="0.02" pos="0 0 -0.2" friction="0.8 0.02 0.01" rgba="0.1 0.1 0.1 1"/>
    </default>
  </default>

  <worldbody>
    <body name="trunk" pos="0 0 0.30">
      <freejoint name="floating_base"/>
      <inertial mass="4.713" pos="0.012731 0.002186 0.000515"
                fullinertia="0.01683993 0.056579028 0.064713601 8.3902e-05 0.000597679 2.5134e-05"/>
      <geom name="trunk_box" type="box" size="0.1335 0.097 0.057" rgba="0.8 0.8 0.8 1"/>
      <site name="imu" pos="0 0 0"/>

      <!-- front right -->
      <body name="FR_hip" pos="0.183 -0.047 0">
        <inertial mass="0.696" pos="-0.003311 -0.000635 3.1e-05"
                  fullinertia="0.000469246 0.00080749 0.000552929 9.409e-06 -3.42e-07 4.66e-07"/>
        <joint name="FR_hip_joint" class="abduction"/>
        <body name="FR_thigh" pos="0 -0.08505 0">
          <inertial mass="1.013" pos="-0.003237 0.022327 -0.027326"
                    fullinertia="0.005529065 0.005139339 0.001367788 -4.825e-06 0.000343869 -2.2448e-05"/>
          <joint name="FR_thigh_joint" class="hip"/>
          <geom name="FR_thigh_geom" class="thigh_geom"/>
          <body name="FR_calf" pos="0 0 -0.2">
            <inertial mass="0.226" pos="0.00472659 0 -0.13197526"
                      fullinertia="0.00338556645 0.00340344139 4.38509375e-05 0 -0.000167427353 0"/>
            <joint name="FR_calf_joint" class="knee"/>
            <geom name="FR_calf_geom" class="calf_geom"/>
            <geom name="FR_foot_geom" class="foot_geom"/>
            <site name="FR_foot" pos="0 0 -0.2"/>
          </body>
        </body>
      </body>

      <!-- front left -->
      <body name="FL_hip" pos="0.183 0.047 0">
        <inertial mass="0.696" pos="-0.003311 0.000635 3.1e-05"
                  fullinertia="0.000469246 0.00080749 0.000552929 -9.409e-06 -3.42e-07 -4.66e-07"/>
        <joint name="FL_hip_joint" class="abduction"/>
        <body name="FL_thigh" pos="0 0.08505 0">
          <inertial mass="1.013" pos="-0.003237 -0.022327 -0.027326"
                    fullinertia="0.005529065 0.005139339 0.001367788 4.825e-06 0.000343869 2.2448e-05"/>
          <joint name="FL_thigh_joint" class="hip"/>
          <geom name="FL_thigh_geom" class="thigh_geom"/>
          <body name="FL_calf" pos="0 0 -0.2">
            <inertial mass="0.226" pos="0.00472659 0 -0.13197526"
                      fullinertia="0.00338556645 0.00340344139 4.38509375e-05 0 -0.000167427353 0"/>
            <joint name="FL_calf_joint" class="knee"/>
            <geom name="FL_calf_geom" class="calf_geom"/>
            <geom name="FL_foot_geom" class="foot_geom"/>
            <site name="FL_foot" pos="0 0 -0.2"/>
          </body>
        </body>
      </body>

      <!-- rear right -->
      <body name="RR_hip" pos="-0.183 -0.047 0">
        <inertial mass="0.696" pos="0.003311 -0.000635 3.1e-05"
                  fullinertia="0.000469246 0.00080749 0.000552929 -9.409e-06 3.42e-07 4.66e-07"/>
        <joint name="RR_hip_joint" class="abduction"/>
        <body name="RR_thigh" pos="0 -0.08505 0">
          <inertial mass="1.013" pos="-0.003237 0.022327 -0.027326"
                    fullinertia="0.005529065 0.005139339 0.001367788 -4.825e-06 0.000343869 -2.2448e-05"/>
          <joint name="RR_thigh_joint" class="hip"/>
          <geom name="RR_thigh_geom" class="thigh_geom"/>
          <body name="RR_calf" pos="0 0 -0.2">
            <inertial mass="0.226" pos="0.00472659 0 -0.13197526"
                      fullinertia="0.00338556645 0.00340344139 4.38509375e-05 0 -0.000167427353 0"/>
            <joint name="RR_calf_joint" class="knee"/>
            <geom name="RR_calf_geom" class="calf_geom"/>
            <geom name="RR_foot_geom" class="foot_geom"/>
            <site name="RR_foot" pos="0 0 -0.2"/>
          </body>
        </body>
      </body>

      <!-- rear left -->
      <body name="RL_hip" pos="-0.183 0.047 0">
        <inertial mass="0.696" pos="0.003311 0.000635 3.1e-05"
                  fullinertia="0.000469246 0.00080749 0.000552929 9.409e-06 3.42e-07 -4.66e-07"/>
        <joint name="RL_hip_joint" class="abduction"/>
        <body name="RL_thigh" pos="0 0.08505 0">
          <inertial mass="1.013" pos="-0.003237 -0.022327 -0.027326"
                    fullinertia="0.005529065 0.005139339 0.001367788 4.825e-06 0.000343869 2.2448e-05"/>
          <joint name="RL_thigh_joint" class="hip"/>
          <geom name="RL_thigh_geom" class="thigh_geom"/>
          <body name="RL_calf" pos="0 0 -0.2">
            <inertial mass="0.226" pos="0.00472659 0 -0.13197526"
                      fullinertia="0.00338556645 0.00340344139 4.38509375e-05 0 -0.000167427353 0"/>
            <joint name="RL_calf_joint" class="knee"/>
            <geom name="RL_calf_geom" class="calf_geom"/>
            <geom name="RL_foot_geom" class="foot_geom"/>
            <site name="RL_foot" pos="0 0 -0.2"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
