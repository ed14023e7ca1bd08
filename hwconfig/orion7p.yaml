# orion-daemon hardware configuration for a Schilling Orion 7P on its ROV.
# Every number here is a property of this vehicle and arm, not of the code:
# change it here. Paths are relative to this file. Units: m, rad, s, Hz.
version: 1

arm:
  urdf: orion7p.urdf
  tool_frame: tool_link
  # Order = order on the wire (J1..J6). Limits from the Orion 7P data (see
  # docs/can-frames.md); acceleration and jerk are conservative for hydraulics.
  joints:
    - {name: azimuth,  min: -1.0472, max: 1.0472, velocity: 0.17, acceleration: 0.6, jerk: 3.0}
    - {name: shoulder, min: -1.5708, max: 1.5708, velocity: 0.17, acceleration: 0.6, jerk: 3.0}
    - {name: elbow,    min: -1.5708, max: 1.0472, velocity: 0.15, acceleration: 0.6, jerk: 3.0}
    - {name: roll,     min: -2.3562, max: 2.3562, velocity: 0.25, acceleration: 0.8, jerk: 4.0}
    - {name: pitch,    min: -1.5708, max: 1.5708, velocity: 0.30, acceleration: 0.8, jerk: 4.0}
    - {name: wrist,    min: -6.2832, max: 6.2832, velocity: 0.15, acceleration: 0.6, jerk: 3.0}
  jaw: {min: 0.0, max: 0.097}
  home: [0.0, 1.2, -1.2, 0.0, 1.2, 0.0]
  # vehicleMarm: arm base on the vehicle (lever arm ~1.5 m).
  mount:
    xyz: [1.3, -0.5, -0.615]
    rpy: [0.0, 0.0, 0.0]

can:
  dbc: orion7p.dbc
  buses:
    arm: {interface: socketcan, channel: can0, bitrate: 1000000}
    nav: {interface: socketcan, channel: can1, bitrate: 500000}
  master:   {bus: arm, period_s: 0.01, timeout_s: 0.1}
  feedback: {bus: arm, period_s: 0.01, timeout_s: 0.1}
  # The DVL (NAV_VELOCITY) is not fitted on every vehicle: its absence is
  # reported, but navigation stays usable on position and attitude. Position
  # sensors run at 1-10 Hz: the nav timeout follows the fixes' own interval
  # (2.5 of them, at most 3 s), so one lost fix of a 1 Hz USBL is not an
  # outage, while a 5 Hz sensor keeps the 1 s.
  nav:      {bus: nav, period_s: 0.2,  timeout_s: 1.0, optional_frames: [NAV_VELOCITY],
             timeout_intervals: 2.5, max_timeout_s: 3.0}
  command:  {bus: arm}
  status:   {bus: arm}
  reject_log_interval_s: 5.0

tasks:
  command_hz: 100.0
  compensation_hz: 50.0
  predictor_hz: 50.0
  status_hz: 10.0
  margin_hz: 50.0

control:
  socket: /run/orion-daemon/control.sock

logging:
  level: info

# Compensated mode, tuned on the co-simulation benchmark (tools/bench_compensation.py;
# docs/results/). The lookahead (latency_s + horizon_s = 0.15 s) stands for the
# delay from command to arm motion (simulated servo: ~0.22 s, measured) minus
# what the feed-forward already leads by, not the paper's 1 s. The process
# noise below is where each axis' adaptation starts (predictor.kalman
# adapt_*: it settles where the innovations match the model, 0.3x to 1000x
# of it), so a smooth sea keeps a quiet feed-forward and a rough one is
# still followed.
predictor:
  kind: kalman
  kalman:
    latency_s: 0.05
    horizon_s: 0.1
    q_accel_translation: 1.0e-5
    q_omega2: 1.0e-4
compensation:
  # Feed-forward joint velocity (J⁺ of the predicted vehicle velocity) plus a
  # proportional correction of the angle delta, through the jerk-limited
  # velocity stage; the position-interface ruckig tracker ("ruckig") chases the
  # 5 Hz target steps with time-optimal bursts (cm-level ripple).
  output: proportional
  proportional_gain: 2.0
  feedforward: true
  # Each IK solve may move the joints only as far as their velocity limits
  # allow in one compensation cycle: a target faster than the arm saturates the
  # whole arm, position before orientation (20/20/0 cm @ 10 cm/s: 11.8/7.1/5.7
  # -> 6.5/2.8/1.2 cm RMS), and costs nothing where the arm keeps up.
  ik_rate_bound: 1.0
