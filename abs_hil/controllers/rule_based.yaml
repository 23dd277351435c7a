# Rule-based ABS: wheel-slip and wheel-deceleration thresholds on apply / hold / dump
# valves, with pressure memory and stepped re-apply: the logic of production threshold
# ABS (Bosch ABS 2 and successors; described in Burckhardt, "Fahrwerktechnik:
# Radschlupf-Regelsysteme", 1993, and Kiencke & Nielsen, "Automotive Control Systems",
# 2nd ed., section 8.3). Slip is positive here (0.10 = 10 %); accelerations are the
# wheel's circumferential acceleration r dw/dt relative to the vehicle's.
slip_hold: 0.12               # above this slip: no more pressure (hold); the tire's peak is at 0.11-0.13
slip_dump: 0.16               # above this slip: dump ...
reaccel_threshold_mps2: 40.0  # ... until the wheel re-accelerates this much faster than the car: then hold
                              # (a locked wheel's is the car's deceleration, under 10 m/s^2: it dumps on)
decel_threshold_mps2: -70.0   # -a: dump on a wheel decelerating this much faster than the car (above slip_hold)
accel_threshold_mps2: 100.0   # +a: hold while the wheel re-accelerates this much faster
reapply_fast_fraction: 0.9    # re-apply at once up to this fraction of the pressure where the last dump began ...
reapply_apply_s: 0.004        # ... then in steps: apply this long ...
reapply_hold_s: 0.008         # ... then hold this long, repeated
derivative_filter_s: 0.004    # first-order filter on the wheel acceleration
# Tuned on high_mu and low_mu with the hydraulic actuator (abs-hil simulate --controller
# rule-based --actuator hydraulic). The wheel of this model decelerates by tens of m/s^2
# whenever the pressure rises (J = 0.6 kg m^2), so -a and +a at the textbook 1-2 g would
# dump and hold long before the tire's peak; here they act only on extreme wheel motion.
