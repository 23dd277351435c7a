# Uphill on a dry road: the grade helps braking, and the accelerometer reads it as braking
# the tyres do not do.
name: uphill_high_mu
description: Full brake on a dry 10 % uphill, 130 -> 5 km/h, mu 1.0
initial_speed_kmh: 130
exit_speed_kmh: 5
road:
  mu: 1.0
  grade: 0.10
driver:
  brake_torque_front_nm: 2500
  brake_torque_rear_nm: 1500
  steer_deg: 0
gains:
  smc: [54, 24]
  smc-ndob: [17, 12]
max_time_s: 30
