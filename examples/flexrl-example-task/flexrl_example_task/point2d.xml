<!-- A point mass on a plane, pushed along x and y by two motors; the target is at the
     origin. Its own model: nothing here comes from dm_control. -->
<mujoco model="point2d">
  <option timestep="0.01"/>
  <worldbody>
    <light pos="0 0 3"/>
    <geom name="floor" type="plane" size=".4 .4 .02" rgba=".2 .3 .4 1"/>
    <site name="target" pos="0 0 .01" size=".02" rgba=".2 .8 .2 .6"/>
    <body name="point" pos="0 0 .02">
      <joint name="x" type="slide" axis="1 0 0" damping="0.5"/>
      <joint name="y" type="slide" axis="0 1 0" damping="0.5"/>
      <geom name="point" type="sphere" size=".02" mass="0.3" rgba=".9 .5 .1 1"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="x" joint="x" gear="1" ctrlrange="-1 1" ctrllimited="true"/>
    <motor name="y" joint="y" gear="1" ctrlrange="-1 1" ctrllimited="true"/>
  </actuator>
</mujoco>
