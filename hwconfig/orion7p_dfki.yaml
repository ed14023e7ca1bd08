# Arm-limit overlay for the calibrated "dfki" simulator profile
# (orion_daemon/sim/profile.py). Only what differs from orion7p.yaml: the
# planning limits that match the calibrated plant (sim_plant_dfki.yaml), and
# the testbed's own position source. Everything else (URDF, mount, CAN, tasks,
# the compensation tuning) is read from orion7p.yaml as shipped.
#
# velocity: the calibrated plant's joint speeds (3 x the data sheet, see
#   sim_plant_dfki.yaml). acceleration/jerk: 3 rad/s^2 and 15 rad/s^3
#   (roll/pitch 4/20), the shipped config's ratios (jerk = 5 x acceleration)
#   scaled so that a joint reaches its new speed limit in the same ~0.2 s
#   as on the shipped limits (0.17 / 0.6 ~ 0.28 s; 0.51 / 3 ~ 0.17 s).
# Fitted by tools/calibrate_plant.py (docs/results/calibration.md).
arm:
  joints:
    - {name: azimuth,  min: -1.0472, max: 1.0472, velocity: 0.51, acceleration: 3.0, jerk: 15.0}
    - {name: shoulder, min: -1.5708, max: 1.5708, velocity: 0.51, acceleration: 3.0, jerk: 15.0}
    - {name: elbow,    min: -1.5708, max: 1.0472, velocity: 0.45, acceleration: 3.0, jerk: 15.0}
    - {name: roll,     min: -2.3562, max: 2.3562, velocity: 0.75, acceleration: 4.0, jerk: 20.0}
    - {name: pitch,    min: -1.5708, max: 1.5708, velocity: 0.90, acceleration: 4.0, jerk: 20.0}
    - {name: wrist,    min: -6.2832, max: 6.2832, velocity: 0.45, acceleration: 3.0, jerk: 15.0}
# The DFKI gantry reports its own position from its axis encoders, not an
# acoustic fix: σ 1.5 mm instead of the scenarios' 3 mm. Evidence: on the
# 20/20/0 rows (no z motion) z is 1.8 x Table I at 3 mm, 0.43 x at 0.5 mm and
# 0.75 x at 1.5 mm at 5 cm/s (docs/results/calibration.md).
testbed_nav:
  sigma_position_m: 0.0015
