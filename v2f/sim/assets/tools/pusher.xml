<!-- Rigid pusher/stamp: an aluminium shaft with a 40 mm square stamp face. TCP at the face centre. -->
<mujoco model="pusher">
  <worldbody>
    <body name="tool">
      <geom name="shaft" type="cylinder" size="0.012 0.04" pos="0 0 0.04" mass="0.12"
            contype="2" conaffinity="1" rgba="0.7 0.7 0.75 1"/>
      <geom name="face" type="box" size="0.02 0.02 0.006" pos="0 0 0.086" mass="0.06"
            contype="2" conaffinity="1" friction="0.9 0.02 0.001" rgba="0.75 0.15 0.15 1"/>
      <site name="tcp" pos="0 0 0.092" size="0.004" group="4"/>
    </body>
  </worldbody>
</mujoco>
