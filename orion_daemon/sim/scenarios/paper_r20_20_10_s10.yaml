# Seed paper, Table I: movement radius 20/20/10 cm at 10 cm/s.
# Reading (orion_daemon/sim/vehicle.py): x and y in quadrature (a circle of the
# given radius), z in phase with x, all at omega = speed / max radius
# = 0.500 rad/s (period 12.6 s), so the largest axis peaks at
# exactly 10 cm/s and no axis exceeds it.
name: paper_r20_20_10_s10
description: "Gantry sinusoid 20/20/10 cm @ 10 cm/s (paper Table I)"
duration_s: 60.0
seed: 102
vehicle:
  type: sinusoid
  radius_m: [0.2, 0.2, 0.1]
  speed_mps: 0.1
  phase_rad: [0.0, 1.5707963267948966, 0.0]
nav:
  rate_hz: 5.0                 # the paper's position update rate
  latency_s: 0.05
  sigma_position_m: 0.003
  sigma_angle_rad: 0.0         # the gantry does not rotate
  quantum_position_m: 0.001
master:
  # Working pose, not the mock-up's "home" (shoulder +1.57, elbow -1.57, pitch +1.57):
  # home puts elbow and pitch within 0.001 rad of their limits and the tool only
  # 0.62 m out, and a +/-20 cm vehicle box is not reachable from it. This pose puts
  # the tool at (0.79, 0, -0.61) m in the arm base frame (1.0 m from the base,
  # tool axis tilted 61 deg below horizontal), Jacobian condition number 6.9, and
  # every corner of a +/-20/20/10 cm box is reachable holding the tool's
  # orientation with >= 0.38 rad to every joint limit (hwconfig/orion7p.urdf).
  q0: [0.0, 0.5, -0.7, 0.0, 0.7, 0.0]
  jaw: 0.05
  comp: false
  switches:
    - {t_s: 2.0, comp: true}     # operator engages compensation once nav is flowing
table_row:
  radius_cm: [20, 20, 10]
  speed_cm_s: 10
  deviation_cm: [3.3, 2.53, 0.99]   # paper's compensated deviation x/y/z
