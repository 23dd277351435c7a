# Split mu (UN R13-H Annex 6, 2.3.6 in spirit): left wheels on dry asphalt, right wheels on
# a slippery surface; the brake's yaw moment pulls the car towards the dry side and a
# driver who holds the heading steers against it. Use the controller option --select-low
# for select-low on the rear axle; driver.steering: fixed keeps the wheel straight.
name: split_mu
description: Full brake from 80 km/h, mu 1.0 on the left and 0.3 on the right, heading-holding driver
initial_speed_kmh: 80
exit_speed_kmh: 5
road:
  mu_left: 1.0
  mu_right: 0.3
driver:
  brake_torque_front_nm: 2500
  brake_torque_rear_nm: 1500
  steering: heading_hold
gains:
  smc: [54, 24]
  smc-ndob: [17, 12]
max_time_s: 30
