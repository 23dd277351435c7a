# Wet asphalt: a uniform mu of 0.6.
name: wet
description: Full brake on wet asphalt, 100 -> 5 km/h, mu 0.6
initial_speed_kmh: 100
exit_speed_kmh: 5
road:
  mu: 0.6
driver:
  brake_torque_front_nm: 2500
  brake_torque_rear_nm: 1500
gains:
  smc: [54, 24]
  smc-ndob: [17, 12]
max_time_s: 30
