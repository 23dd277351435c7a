# Low-friction straight-line stop: paper Table 1 (after Pretagostini et al., 2020).
name: low_mu
description: Full brake on a slippery road, 40 -> 1 km/h, mu 0.3
initial_speed_kmh: 40
exit_speed_kmh: 1
road:
  mu: 0.3
driver:
  # A panic stop: well above the lock-up torque on mu 0.3 (about 0.3 kN m per wheel).
  brake_torque_front_nm: 2500
  brake_torque_rear_nm: 1500
  steer_deg: 0
gains:
  # Paper Table 3: K_front, K_rear [1/s]
  smc: [51, 35]
  smc-ndob: [16, 15]
max_time_s: 30
