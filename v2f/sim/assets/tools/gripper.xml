<!--
  One-DoF parallel gripper: two fingers on slide joints coupled by an equality constraint and
  driven by one position actuator (0 = open, 0.04 m per finger = closed). TCP between the tips.
-->
<mujoco model="gripper">
  <worldbody>
    <body name="tool">
      <geom name="palm" type="box" size="0.03 0.045 0.02" pos="0 0 0.02" mass="0.35"
            contype="2" conaffinity="1" rgba="0.3 0.3 0.32 1"/>
      <body name="finger_left" pos="0 0.04 0.07">
        <joint name="finger_left" type="slide" axis="0 -1 0" range="0 0.04" damping="5" armature="0.01"/>
        <geom name="finger_left" type="box" size="0.01 0.006 0.03" mass="0.04" contype="2"
              conaffinity="1" friction="1.2 0.02 0.001" rgba="0.8 0.8 0.8 1"/>
      </body>
      <body name="finger_right" pos="0 -0.04 0.07">
        <joint name="finger_right" type="slide" axis="0 1 0" range="0 0.04" damping="5" armature="0.01"/>
        <geom name="finger_right" type="box" size="0.01 0.006 0.03" mass="0.04" contype="2"
              conaffinity="1" friction="1.2 0.02 0.001" rgba="0.8 0.8 0.8 1"/>
      </body>
      <site name="tcp" pos="0 0 0.095" size="0.004" group="4"/>
    </body>
  </worldbody>
  <equality>
    <joint joint1="finger_right" joint2="finger_left" polycoef="0 1 0 0 0"/>
  </equality>
  <actuator>
    <position name="gripper" joint="finger_left" kp="300" kv="10" ctrlrange="0 0.04" forcerange="-40 40"/>
  </actuator>
</mujoco>
