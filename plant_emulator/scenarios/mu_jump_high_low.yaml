# A mu jump from dry to slippery during the stop (UN R13-H Annex 6, 2.3.4 in spirit: the
# wheels must not lock when passing from a high to a low adhesion surface).
name: mu_jump_high_low
description: Full brake from 100 km/h, mu 1.0 for 30 m, then mu 0.3, to 5 km/h
initial_speed_kmh: 100
exit_speed_kmh: 5
road:
  mu: [[0, 1.0], [30, 0.3]]   # [from_m, mu]: per side by travelled distance (both sides here)
driver:
  brake_torque_front_nm: 2500
  brake_torque_rear_nm: 1500
gains:
  smc: [54, 24]
  smc-ndob: [17, 12]
max_time_s: 30
