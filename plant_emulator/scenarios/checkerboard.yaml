# Checkerboard: 10 m patches of mu 1.0 and 0.3 alternating along the road and out of phase
# between the sides, so every wheel keeps crossing jumps in both directions and the sides
# keep trading places (a common ABS robustness test beside UN R13-H's uniform ones). As on
# split_mu, use the controller option --select-low: with independent rear wheels the car
# yaws round (heading off by 10-140 deg, with the truth's inputs too).
name: checkerboard
description: Full brake from 100 km/h over alternating 10 m patches of mu 1.0 and 0.3, sides out of phase
initial_speed_kmh: 100
exit_speed_kmh: 5
road:
  mu_left: [[0, 1.0], [10, 0.3], [20, 1.0], [30, 0.3], [40, 1.0], [50, 0.3], [60, 1.0], [70, 0.3], [80, 1.0], [90, 0.3], [100, 1.0], [110, 0.3]]
  mu_right: [[0, 0.3], [10, 1.0], [20, 0.3], [30, 1.0], [40, 0.3], [50, 1.0], [60, 0.3], [70, 1.0], [80, 0.3], [90, 1.0], [100, 0.3], [110, 1.0]]
driver:
  brake_torque_front_nm: 2500
  brake_torque_rear_nm: 1500
  steering: heading_hold
gains:
  smc: [54, 24]
  smc-ndob: [17, 12]
max_time_s: 30
