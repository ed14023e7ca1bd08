# Simulated Orion 7P calibrated to the seed paper's testbed (the "dfki" profile).
#
# The seed paper measured its method on the real Orion 7P at the DFKI gantry
# testbed (Table I). tools/calibrate_plant.py fits this plant so that the
# paper's method in our simulator (PAPER_TUNED, one parameter set for every
# row) reproduces those figures; the fit, its residuals and the evidence for
# each value are in docs/results/calibration.md. The mock-up profile
# (sim_plant.yaml) stays the conservative arm every tuning is judged on.
#
# Fitted (one value for the whole arm or for one joint, never per row):
#   kp 30 1/s, tau_s 0.05 s: Table I's x/y imply a total loop lag of
#     0.42-0.57 s; the paper's own speed loop and the 5 Hz fixes take ~0.4 s of
#     it, leaving ~0.1 s for the arm's servo (1/kp + tau = 0.083 s). Evidence:
#     x on the 10/10/10 rows goes 1.38/1.55/1.74 x Table I (kp 5, tau 0.1) ->
#     1.04/1.10/1.10 (kp 30, tau 0.05); an ideal servo (kp 90, tau 0.01)
#     gives 1.02/1.02/1.02, so the x column bounds the servo lag from below
#     only weakly and kp 30 is the value at which it stops mattering.
#   kp per joint, shoulder 60 1/s and elbow 10 1/s (the others 30): at the
#     working pose the shoulder carries the tip's z and the elbow (with the
#     pitch joint) its x, so their servos are told apart by the z and x
#     columns. With one kp 30 for all, the 20/20/0 rows (horizontal circles,
#     20 cm) come out low on x and on the z that couples into them (row sums
#     0.75-0.82 x Table I) while the 10/10/10 rows are at 1.09-1.13. An elbow
#     at kp 10 lags on the wide circles (20/20/0 sums 0.91-0.99) and couples
#     their reach changes into z (0.74-0.91 x on z); a shoulder at kp 60 then
#     takes back some of the z lag on the rows that move in z (10/10/10 @ 2 z
#     1.76 -> 1.72 x). tools/calibrate_plant.py: 17/24 cells and 7/8 row sums
#     with one kp, 20/24 and 8/8 with these (elbow 15: 18/24, 8/8; elbow 20:
#     17/24, 7/8; docs/results/calibration.md). The joints of one hydraulic
#     arm differ in cylinder, valve flow and load, so their position loops
#     need not share a bandwidth; these two values are what Table I says.
#   max_velocity 3 x the data-sheet limits (0.17/0.17/0.15/0.25/0.30/0.15):
#     the 20/20/0 @ 20 cm/s row needs the tip to keep up at 20 cm/s; with x1
#     the sum x+y+z is 2.9 x Table I, with x2 2.0 x, with x3 0.81-1.04 x
#     (docs/results/calibration.md). Hydraulic arms of this class are quoted
#     at their rated (loaded) speed; unloaded in water the DFKI arm evidently
#     moved faster.
#   deadband 0.01 and backlash 0.2 deg: not identifiable from Table I (the
#     2 cm/s row, the only one where they could show, is set by the
#     navigation noise and the paper's own loop); left at the mock-up's values.
# Everything else as sim_plant.yaml.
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
    max_velocity: 0.51
    kp: 30.0
    ki: 0.0
    deadband: 0.01
    tau_s: 0.05
    backlash_rad: 0.0034906585039886592
    encoder_counts_per_rev: 65536
  - name: shoulder
    min: -1.5707963267948966   # -90°
    max: 1.5707963267948966    # +90°
    max_velocity: 0.51
    kp: 60.0      # fitted per joint: see the header
    ki: 0.0
    deadband: 0.01
    tau_s: 0.05
    backlash_rad: 0.0034906585039886592
    encoder_counts_per_rev: 65536
  - name: elbow
    min: -1.5707963267948966   # -90°
    max: 1.0471975511965976    # +60°
    max_velocity: 0.45
    kp: 10.0      # fitted per joint: see the header
    ki: 0.0
    deadband: 0.01
    tau_s: 0.05
    backlash_rad: 0.0034906585039886592
    encoder_counts_per_rev: 65536
  - name: roll
    min: -2.356194490192345    # -135°
    max: 2.356194490192345     # +135°
    max_velocity: 0.75
    kp: 30.0
    ki: 0.0
    deadband: 0.01
    tau_s: 0.05
    backlash_rad: 0.0034906585039886592
    encoder_counts_per_rev: 65536
  - name: pitch
    min: -1.5707963267948966   # -90°
    max: 1.5707963267948966    # +90°
    max_velocity: 0.90
    kp: 30.0
    ki: 0.0
    deadband: 0.01
    tau_s: 0.05
    backlash_rad: 0.0034906585039886592
    encoder_counts_per_rev: 65536
  - name: wrist
    min: -6.283185307179586    # ±360° (continuous on the real arm)
    max: 6.283185307179586
    max_velocity: 0.45
    kp: 30.0
    ki: 0.0
    deadband: 0.01
    tau_s: 0.05
    backlash_rad: 0.0034906585039886592
    encoder_counts_per_rev: 65536
