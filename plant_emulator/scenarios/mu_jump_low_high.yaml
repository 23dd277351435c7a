# A mu jump from slippery to dry (UN R13-H Annex 6, 2.3.5 in spirit: the deceleration must
# rise to the high-adhesion level within a reasonable time, without wheel lock).
name: mu_jump_low_high
description: Full brake from 80 km/h, mu 0.3 for 20 m, then mu 1.0, to 5 km/h
initial_speed_kmh: 80
exit_speed_kmh: 5
road:
  mu: [[0, 0.3], [20, 1.0]]
driver:
  brake_torque_front_nm: 2500
  brake_torque_rear_nm: 1500
gains:
  smc: [54, 24]
  smc-ndob: [17, 12]
max_time_s: 30
