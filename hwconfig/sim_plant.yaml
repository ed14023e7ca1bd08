# Simulated Orion 7P plant for orion-sim (orion_daemon/sim/plant.py).
#
# Sources: /work/shared/reference/orion7p-facts.md. Joint limits and velocity
# limits are the facts table's (the same as hwconfig/orion7p.urdf); the
# mock-up's motion-planning config lists lower velocity limits for elbow,
# roll and pitch (0.13, 0.085, 0.26 rad/s) — use those for a more
# conservative arm. Everything hydraulic is a guess from the modelling
# literature, made configurable:
#   deadband 1 % of full valve command (literature: 0.5–2 %)
#   tau_s 0.1 s valve-to-velocity lag (literature: 0.05–0.2 s)
#   backlash 0.2° = 0.00349 rad (literature: 0.1–0.5°)
#   kp 5 1/s: full valve at 2° error on a 0.17 rad/s joint; with tau 0.1 s the
#     linear loop has a damping ratio of 0.71
#   encoder 65536 counts/rev (16 bit absolute): 0.0055° per count
# Angles rad, velocities rad/s, times s, jaw m.
internal_rate_hz: 1000.0
command_timeout_s: 0.2      # arm holds position when commands stop for this long
feedback_latency_s: 0.002   # telemetry delay of measured() (2 sub-steps)
encoder: actuator           # servo and telemetry read the actuator side of the backlash

jaw:
  min: 0.0
  max: 0.097                # jaw opening 97 mm
  speed_mps: 0.05           # guess

joints:
  - name: azimuth
    min: -1.0471975511965976   # -60°
    max: 1.0471975511965976    # +60°
    max_velocity: 0.17
    kp: 5.0
    ki: 0.0
    deadband: 0.01
    tau_s: 0.1
    backlash_rad: 0.0034906585039886592
    encoder_counts_per_rev: 65536
  - name: shoulder
    min: -1.5707963267948966   # -90°
    max: 1.5707963267948966    # +90°
    max_velocity: 0.17
    kp: 5.0
    ki: 0.0
    deadband: 0.01
    tau_s: 0.1
    backlash_rad: 0.0034906585039886592
    encoder_counts_per_rev: 65536
  - name: elbow
    min: -1.5707963267948966   # -90°
    max: 1.0471975511965976    # +60°
    max_velocity: 0.15
    kp: 5.0
    ki: 0.0
    deadband: 0.01
    tau_s: 0.1
    backlash_rad: 0.0034906585039886592
    encoder_counts_per_rev: 65536
  - name: roll
    min: -2.356194490192345    # -135°
    max: 2.356194490192345     # +135°
    max_velocity: 0.25
    kp: 5.0
    ki: 0.0
    deadband: 0.01
    tau_s: 0.1
    backlash_rad: 0.0034906585039886592
    encoder_counts_per_rev: 65536
  - name: pitch
    min: -1.5707963267948966   # -90°
    max: 1.5707963267948966    # +90°
    max_velocity: 0.30
    kp: 5.0
    ki: 0.0
    deadband: 0.01
    tau_s: 0.1
    backlash_rad: 0.0034906585039886592
    encoder_counts_per_rev: 65536
  - name: wrist
    min: -6.283185307179586    # ±360° (continuous on the real arm)
    max: 6.283185307179586
    max_velocity: 0.15
    kp: 5.0
    ki: 0.0
    deadband: 0.01
    tau_s: 0.1
    backlash_rad: 0.0034906585039886592
    encoder_counts_per_rev: 65536
