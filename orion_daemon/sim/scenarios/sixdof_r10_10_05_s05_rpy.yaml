# A vehicle that also rolls, pitches and yaws: the 10/10/5 cm @ 5 cm/s gantry
# sinusoid (same reading as the paper_* files) plus roll 2 deg / 8 s,
# pitch 1.5 deg / 11 s, yaw 1 deg / 17 s. With the ~1.5 m lever arm of the
# arm mount, 2 deg of roll alone moves the tool by ~5 cm.
name: sixdof_r10_10_05_s05_rpy
description: "Sinusoid 10/10/5 cm @ 5 cm/s plus roll/pitch/yaw of 2/1.5/1 deg"
duration_s: 60.0
seed: 201
vehicle:
  type: sinusoid6dof
  radius_m: [0.10, 0.10, 0.05]
  speed_mps: 0.05
  phase_rad: [0.0, 1.5707963267948966, 0.0]
  angular_amplitude_deg: [2.0, 1.5, 1.0]
  angular_period_s: [8.0, 11.0, 17.0]
  angular_phase_rad: [0.0, 0.7, 1.9]
nav:
  rate_hz: 5.0
  latency_s: 0.05
  sigma_position_m: 0.003
  sigma_angle_rad: 0.00087     # 0.05 deg
  quantum_position_m: 0.001
  dvl:
    rate_hz: 8.0
    sigma_mps: 0.005
    latency_s: 0.02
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
