<!--
  Compliant eraser: a holder and a felt pad on a sprung slide along the tool axis, so a wiping
  force compresses the pad by a few millimetres (stiffness and thickness are per-variant).
  TCP at the pad face centre in its rest position.
-->
<mujoco model="eraser">
  <worldbody>
    <body name="tool">
      <geom name="holder" type="box" size="0.03 0.015 0.025" pos="0 0 0.025" mass="0.1"
            contype="2" conaffinity="1" rgba="0.2 0.3 0.7 1"/>
      <body name="eraser_pad" pos="0 0 0.05">
        <joint name="eraser_slide" type="slide" axis="0 0 1" range="-0.008 0" stiffness="800"
               damping="8" springref="0" armature="0.01"/>
        <geom name="pad" type="box" size="0.025 0.012 0.01" pos="0 0 0.01" mass="0.03"
              contype="2" conaffinity="1" friction="0.6 0.02 0.001" rgba="0.9 0.9 0.85 1"/>
      </body>
      <site name="tcp" pos="0 0 0.07" size="0.004" group="4"/>
    </body>
  </worldbody>
</mujoco>
