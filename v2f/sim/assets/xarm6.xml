<!--
  UFACTORY xArm6 with a 6-axis force/torque sensor between flange and tool.

  Joint origins, axes, limits and efforts are the manufacturer's published values (see
  docs/robot.md); link masses and centres of mass follow the published xarm_ros description,
  inertias are those of the collision capsules scaled to those masses. The tool is not part of
  this file: v2f.sim.model attaches one of assets/tools/*.xml at the `tool_mount` site, below the
  `ft_sensor` body whose weld to link6 the `ft_force`/`ft_torque` sensors measure.

  Collision classes: robot geoms have contype=2 conaffinity=1, so they touch the scene
  (contype=1 conaffinity=3) but not each other; self-collision is the planner's job.
-->
<mujoco model="xarm6">
  <compiler angle="radian" autolimits="true"/>

  <default>
    <default class="xarm">
      <joint axis="0 0 1" damping="2.0" armature="0.1" frictionloss="0.1"/>
      <geom type="capsule" contype="2" conaffinity="1" condim="3" friction="0.8 0.02 0.001"
            rgba="0.92 0.92 0.94 1" group="0"/>
      <site group="4" size="0.005"/>
      <default class="wrist">
        <joint armature="0.05" damping="1.0"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="link_base" childclass="xarm">
      <inertial pos="-0.021 0.0 0.064" mass="2.7" diaginertia="0.0096 0.0098 0.0067"/>
      <geom name="base_geom" type="cylinder" size="0.065 0.065" pos="0 0 0.065"/>

      <body name="link1" pos="0 0 0.267">
        <inertial pos="0.00022 0.02951 -0.0124" mass="2.3814" diaginertia="0.0059 0.0054 0.0035"/>
        <joint name="joint1" range="-6.283185 6.283185" actuatorfrcrange="-50 50"/>
        <geom name="link1_geom" fromto="0 0 -0.13 0 0 0.02" size="0.055"/>

        <body name="link2" euler="-1.5708 0 0">
          <inertial pos="0.03881 -0.22783 0.03496" mass="2.2675" diaginertia="0.0289 0.0049 0.0275"/>
          <joint name="joint2" range="-2.059 2.0944" actuatorfrcrange="-50 50"/>
          <geom name="link2_geom" fromto="0 0 0 0.0535 -0.2845 0" size="0.05"/>

          <body name="link3" pos="0.0535 -0.2845 0">
            <inertial pos="0.07041 0.11631 0.0107" mass="1.875" diaginertia="0.0101 0.0026 0.0095"/>
            <joint name="joint3" range="-3.927 0.19198" actuatorfrcrange="-32 32"/>
            <geom name="link3_geom" fromto="0 0 0 0.0775 0.20 0" size="0.045"/>

            <body name="link4" pos="0.0775 0.3425 0" euler="-1.5708 0 0">
              <inertial pos="-0.00018 0.01798 -0.02291" mass="1.3192" diaginertia="0.0069 0.0066 0.0017"/>
              <joint name="joint4" range="-6.283185 6.283185" actuatorfrcrange="-32 32"/>
              <geom name="link4_geom" fromto="0 0 -0.13 0 0 -0.02" size="0.04"/>

              <body name="link5" euler="1.5708 0 0">
                <inertial pos="0.0651 0.03096 0.00315" mass="1.33854" diaginertia="0.0023 0.0019 0.0026"/>
                <joint name="joint5" class="wrist" range="-1.69297 3.141593" actuatorfrcrange="-32 32"/>
                <geom name="link5_geom" fromto="0 0 0 0.076 0.06 0" size="0.04"/>

                <body name="link6" pos="0.076 0.097 0" euler="-1.5708 0 0">
                  <inertial pos="0 0.00064 -0.00952" mass="0.17" diaginertia="0.0001 0.0001 0.00015"/>
                  <joint name="joint6" class="wrist" range="-6.283185 6.283185" actuatorfrcrange="-20 20"/>
                  <geom name="link6_geom" type="cylinder" size="0.038 0.01" pos="0 0 -0.01"/>
                  <site name="flange"/>

                  <!-- 6-axis F/T sensor (ATI Mini45-like): 0.2 kg, 35 mm long, welded to the flange. -->
                  <body name="ft_sensor">
                    <inertial pos="0 0 0.0175" mass="0.2" diaginertia="0.00008 0.00008 0.0001"/>
                    <geom name="ft_sensor_geom" type="cylinder" size="0.0375 0.0175" pos="0 0 0.0175"
                          rgba="0.25 0.25 0.28 1"/>
                    <site name="ft_site"/>
                    <site name="tool_mount" pos="0 0 0.035"/>
                    <!-- D435-like wrist camera on a bracket, looking along the tool axis. -->
                    <body name="wrist_camera_mount" pos="0.075 0 0.02">
                      <geom name="wrist_camera_geom" type="box" size="0.0125 0.045 0.0125"
                            rgba="0.15 0.15 0.15 1" mass="0.07"/>
                      <camera name="wrist" pos="0 0 0.013" quat="0 1 0 0"
                              resolution="320 240" focalpixel="307.0 307.0" principalpixel="0 0"
                              sensorsize="0.00384 0.00288"/>
                    </body>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <motor name="joint1" joint="joint1" ctrlrange="-50 50"/>
    <motor name="joint2" joint="joint2" ctrlrange="-50 50"/>
    <motor name="joint3" joint="joint3" ctrlrange="-32 32"/>
    <motor name="joint4" joint="joint4" ctrlrange="-32 32"/>
    <motor name="joint5" joint="joint5" ctrlrange="-32 32"/>
    <motor name="joint6" joint="joint6" ctrlrange="-20 20"/>
  </actuator>

  <sensor>
    <force name="ft_force" site="ft_site"/>
    <torque name="ft_torque" site="ft_site"/>
  </sensor>
</mujoco>
