# A work-class ROV holding station: smooth seeded random drift on all six axes
# (damped stochastic oscillator, bounded by the station-keeping box), plus a
# wave-driven heave and roll. Realistic nav: 5 Hz fixes with 5 mm noise,
# 0.1 s latency with jitter, 2 % dropouts, one 3 s outage, rare outliers; DVL at 8 Hz.
name: drift_station_keeping
description: "Station-keeping drift, all 6 axes, with nav dropouts and outliers"
duration_s: 60.0
seed: 301
vehicle:
  type: drift
  sigma_m: [0.05, 0.05, 0.03]
  sigma_deg: [1.0, 1.0, 1.5]
  period_s: [20.0, 20.0, 15.0, 8.0, 9.0, 30.0]
  box_m: [0.15, 0.15, 0.10]
  box_deg: [3.0, 3.0, 4.0]
  sines:
    - {axis: z, amplitude: 0.03, period_s: 7.5}
    - {axis: roll, amplitude: 0.5, period_s: 6.0, phase_rad: 1.0}
nav:
  rate_hz: 5.0
  latency_s: 0.1
  latency_jitter_s: 0.02
  sigma_position_m: 0.005
  sigma_angle_rad: 0.0017      # 0.1 deg
  dropout_probability: 0.02
  outages:
    - {start_s: 30.0, duration_s: 3.0}
  outlier_probability: 0.01
  outlier_position_m: 0.5
  outlier_angle_rad: 0.05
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
