# A space-saver spare on the rear right (its radius 5 % smaller, so it turns 5 % faster) and
# a worn tyre on the front left (2 % smaller): the ECU must not take the spare's speed for
# the car's.
name: spare_tyre
description: Full brake on a dry road with a 5 % smaller spare tyre rear right and a worn tyre front left, 100 -> 5 km/h
initial_speed_kmh: 100
exit_speed_kmh: 5
road:
  mu: 1.0
driver:
  brake_torque_front_nm: 2500
  brake_torque_rear_nm: 1500
  steer_deg: 0
gains:
  smc: [54, 24]
  smc-ndob: [17, 12]
sensors:
  wheel_speed:
    tyre_radius_error: [-0.02, 0.0, 0.0, -0.05]
max_time_s: 30
