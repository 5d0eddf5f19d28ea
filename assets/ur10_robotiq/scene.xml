<!--
  The ncd-bench world: a table whose top is the world's z = 0 plane, a pedestal for the UR10, a floor,
  and lights. ncd_bench.scene attaches the robot (ur10.xml + robotiq_2f85.xml) and the objects to
  this spec with mujoco.MjSpec, so the robot and object files stay independent.

  Physics options (why each):
  - timestep 2 ms: stable for the 10000 N/m finger servo and stiff pad contacts, fast enough
    (3,000-4,600 steps/s with an arm and five decomposed objects on 2 cores, by contact count).
  - implicitfast: integrates joint damping and actuator velocity terms implicitly, so the
    high-gain position servos of the arm stay stable at this timestep.
  - cone elliptic + impratio 10: elliptic friction cones model Coulomb friction faithfully; a high
    impratio makes friction constraints stiff relative to normal ones, which stops a squeezed object
    from creeping out of the pads (MuJoCo's recommended setting for grasping).
  - noslip_iterations 3: a post-pass that removes the residual slip soft contacts allow, so
    a held object does not sink through the pads during the 1 s hold.
  Contact bits: static world = 1, objects = 2, robot = 4 (robot geoms: contype 4, conaffinity 3).
-->
<mujoco model="ncd_bench_scene">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast" cone="elliptic" impratio="10" noslip_iterations="3"/>

  <visual>
    <global offwidth="1280" offheight="960"/>
    <headlight diffuse="0.6 0.6 0.6" ambient="0.3 0.3 0.3" specular="0 0 0"/>
    <map znear="0.01" zfar="20"/>
  </visual>

  <default>
    <default class="static">
      <geom contype="1" conaffinity="6" condim="3" friction="0.8 0.005 0.0001"/>
    </default>
  </default>

  <asset>
    <texture name="grid" type="2d" builtin="checker" width="256" height="256" rgb1="0.3 0.35 0.4"
             rgb2="0.25 0.3 0.35"/>
    <material name="floor" texture="grid" texrepeat="8 8"/>
    <material name="table" rgba="0.75 0.68 0.55 1"/>
    <material name="pedestal" rgba="0.3 0.3 0.3 1"/>
  </asset>

  <worldbody>
    <light name="key" pos="0.3 -0.5 2.0" dir="-0.15 0.25 -1" diffuse="0.7 0.7 0.7"/>
    <!-- For videos only (not a sensor): looks at the table and the arm from the front left. -->
    <camera name="overview" pos="0.55 -0.55 0.45" xyaxes="0.707 0.707 0 -0.323 0.323 0.887" fovy="55"/>
    <geom name="floor" class="static" type="plane" pos="0 0 -0.75" size="3 3 0.05" material="floor"/>
    <!-- Table: 0.8 x 1.0 m top at z = 0. -->
    <geom name="table" class="static" type="box" pos="0 0 -0.375" size="0.4 0.5 0.375" material="table"/>
    <!-- Pedestal under the robot base; ncd_bench.scene moves it with the base pose. -->
    <body name="pedestal" pos="-0.75 0 0">
      <geom name="pedestal" class="static" type="cylinder" fromto="0 0 -0.75 0 0 -0.001" size="0.1"
            material="pedestal"/>
    </body>
  </worldbody>
</mujoco>
