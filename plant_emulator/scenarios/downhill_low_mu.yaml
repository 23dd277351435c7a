# Downhill on a slippery road: the grade's g sin(theta) pushes the car on (BD is longer than
# on the flat) and shows in the accelerometer, which the ECU must not take for braking.
name: downhill_low_mu
description: Full brake on a slippery 8 % downhill, 60 -> 5 km/h, mu 0.3
initial_speed_kmh: 60
exit_speed_kmh: 5
road:
  mu: 0.3
  grade: -0.08
driver:
  brake_torque_front_nm: 2500
  brake_torque_rear_nm: 1500
  steer_deg: 0
gains:
  smc: [51, 35]
  smc-ndob: [16, 15]
max_time_s: 30
