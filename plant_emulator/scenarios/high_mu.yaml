# High-friction straight-line stop: paper Table 1 (after Pretagostini et al., 2020).
name: high_mu
description: Full brake on dry asphalt, 130 -> 5 km/h, mu 1.0
initial_speed_kmh: 130
exit_speed_kmh: 5
road:
  mu: 1.0
driver:
  # A panic stop: well above the lock-up torque (about 1.3 kN m front, 0.5 kN m rear).
  brake_torque_front_nm: 2500
  brake_torque_rear_nm: 1500
  steer_deg: 0
gains:
  # Paper Table 3: K_front, K_rear [1/s]
  smc: [54, 24]
  smc-ndob: [17, 12]
max_time_s: 30
