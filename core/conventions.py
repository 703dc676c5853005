"""Sign conventions, stated once and converted here only.

* Joint angle q: positive about the wrist axis (+z of the F/T sensor frame, right-handed).
* The F/T sensor (and the `Wrench` message) reports the wrench the tool side (plate + hand) applies to
  the sensor, in the sensor frame: ATI's convention for a tool-side load.
* The thesis writes the robot as M q'' + C q' + G = tau - tau_e (2.4) and the human limb as
  f = C_h x' + K_h (x - x_h) + delta (5.2, ch. 5-6): f is the force the *robot exerts on the
  environment* (the human), i.e. minus the push the human gives the robot.
  So with the sensor between wrist and plate: f = -(torque the human applies about the axis)
  = -Wrench.torque_z (quasi-static: the plate's own inertia is part of the reading, as on Nancy).
"""


def interaction_force(sensor_torque_z: float) -> float:
    """Thesis f (N m, robot on human) from the sensor's Tz (N m, tool on sensor)."""
    return -sensor_torque_z


def human_torque(f: float) -> float:
    """Torque the human applies to the robot about the joint axis from the thesis f."""
    return -f
