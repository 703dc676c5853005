"""Sign conventions, stated once and converted here only.

* Joint angle q: positive about the wrist axis (+z of the F/T sensor frame, right-handed).
* The F/T sensor (and the `Wrench` message) reports the wrench the tool side (plate + hand) applies to
  the sensor, in the sensor frame: ATI's convention for a tool-side load.
* The thesis writes the robot as M q'' + C q' + G = tau - tau_e (2.4) and the human limb as
  f = C_h x' + K_h (x - x_h) + delta (5.2, ch. 5-6): f is the force the *robot exerts on the
  environment* (the human), i.e. minus the push the human gives the robot.
  So with the sensor between wrist and plate: f = -(torque the human applies about the axis)
  = -Wrench.torque_z (quasi-static: the plate's own inertia is part of the reading, as on Nancy).

Rates: the control period is CONTROL_PERIOD_S unless a scenario says otherwise.
"""

# s: 1 kHz, the EPOS2's velocity and position loop rate (docs/reference/epos2.md §1.11) and the thesis's sample time
CONTROL_PERIOD_S = 0.001
# s: an arm on the rig (two EPOS2 nodes and the F/T board need 1034 us of a 1 Mbit/s bus, so 1 ms is refused)
ARM_CONTROL_PERIOD_S = 0.00125


def interaction_force(sensor_torque_z: float) -> float:
    """Thesis f (N m, robot on human) from the sensor's Tz (N m, tool on sensor)."""
    return -sensor_torque_z


def human_torque(f: float) -> float:
    """Torque the human applies to the robot about the joint axis from the thesis f."""
    return -f
