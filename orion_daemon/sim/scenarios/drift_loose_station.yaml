# A work-class ROV whose own station keeping is loose (a current, a slow
# controller): the same kind of seeded drift as drift_station_keeping.yaml,
# but slow (natural periods of 100-140 s on x/y/z) and six times wider, inside
# a +/-60/60/30 cm box, so that the wander takes the arm to the edge of its
# workspace at the working pose and it saturates. At that pose the arm's
# nearest wall is +x of the vehicle, 22 cm away (COMP_MARGIN at engagement);
# seed 306 is the first from 302 up whose drift passes it by more than 10 cm
# (x reaches +46 cm at 102 s). The benchmark of the station-keeping coupling
# (tools/bench_station_keeping.py) runs it with and without the vehicle
# consuming COMP_MARGIN. Nav as drift_station_keeping but without its 3 s
# outage (compensation fades out in an outage, the tool following the
# vehicle until it glides back, which would mask what the station keeping
# changes).
name: drift_loose_station
description: "Slow, wide station-keeping drift: the arm saturates without re-centring"
duration_s: 120.0
seed: 306
vehicle:
  type: drift
  sigma_m: [0.3, 0.3, 0.15]
  sigma_deg: [1.0, 1.0, 1.5]
  period_s: [120.0, 140.0, 100.0, 8.0, 9.0, 30.0]
  box_m: [0.6, 0.6, 0.3]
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
  outlier_probability: 0.01
  outlier_position_m: 0.5
  outlier_angle_rad: 0.05
  quantum_position_m: 0.001
  dvl:
    rate_hz: 8.0
    sigma_mps: 0.005
    latency_s: 0.02
master:
  # the working pose of drift_station_keeping.yaml (see the reasoning there)
  q0: [0.0, 0.2, -0.6, 0.0, 1.0, 0.0]
  jaw: 0.05
  comp: false
  switches:
    - {t_s: 2.0, comp: true}     # operator engages compensation once nav is flowing
