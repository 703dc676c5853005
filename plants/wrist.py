"""The Nancy wrist as MJCF, from its physical values (plants/params.py).

Kinematic chain: forearm (fixed) -> wrist hinge about +z (armature G^2 J_m, viscous and Coulomb friction)
-> flange -> F/T sensor site -> plate -> hand (the limb's mass, M_h of (5.1)).
"""
from __future__ import annotations

from plants.params import WristParams


def wrist_mjcf(p: WristParams) -> str:
    lk = p.link
    plate_i = lk.plate_inertia_z
    return f"""
<mujoco model="nancy_wrist">
  <compiler angle="radian"/>
  <option timestep="{p.physics_dt}" integrator="implicitfast" gravity="0 0 -9.81"/>
  <worldbody>
    <body name="forearm">
      <body name="flange">
        <joint name="wrist" type="hinge" axis="0 0 1" armature="{p.armature:.9g}"
               damping="{lk.viscous_friction}" frictionloss="{lk.coulomb_friction}"
               limited="true" range="{-lk.stop_angle} {lk.stop_angle}"/>
        <inertial pos="0 0 0.005" mass="{lk.flange_mass + lk.sensor_mass}"
                  diaginertia="{lk.flange_inertia_z} {lk.flange_inertia_z} {lk.flange_inertia_z}"/>
        <body name="plate" pos="0 0 0.02">
          <site name="ft_sensor" pos="0 0 0"/>
          <inertial pos="{lk.plate_com} 0 0.003" mass="{lk.plate_mass}" diaginertia="{plate_i / 2} {plate_i / 2} {plate_i}"/>
          <body name="hand" pos="{lk.grip_radius} 0 0.03">
            <inertial pos="0 0 0" mass="{p.limb.hand_mass}" diaginertia="1e-4 1e-4 1e-4"/>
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
"""
