
<mujoco model="nancy_wrist">
  <compiler angle="radian"/>
  <option timestep="0.001" integrator="implicitfast" gravity="0 0 -9.81"/>
  <worldbody>
    <body name="forearm">
      <body name="flange">
        <joint name="wrist" type="hinge" axis="0 0 1" armature="0.04127535"
               damping="0.05" frictionloss="0.08"
               limited="true" range="-2.0 2.0"/>
        <inertial pos="0 0 0.005" mass="0.2"
                  diaginertia="2e-05 2e-05 2e-05"/>
        <body name="plate" pos="0 0 0.02">
          <site name="ft_sensor" pos="0 0 0"/>
          <inertial pos="0.05 0 0.003" mass="0.2" diaginertia="0.000165 0.000165 0.00033"/>
          <body name="hand" pos="0.08 0 0.03">
            <inertial pos="0 0 0" mass="0.4" diaginertia="1e-4 1e-4 1e-4"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="motor" joint="wrist" gear="1"/>
  </actuator>
  <sensor>
    <force name="ft_force" site="ft_sensor"/>
    <torque name="ft_torque" site="ft_sensor"/>
  </sensor>
</mujoco>
