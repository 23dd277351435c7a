"""A PID controller on wheel slip: per wheel, the brake torque that holds the slip at
``target_slip``, never more than the driver asks for. The integral starts from the driver's
torque at brake onset and is held while the torque is at a limit (anti-windup). A template
for a law of one's own.

    abs-hil simulate --algo examples/controllers/pid_slip.py:PidSlip
"""

from __future__ import annotations

from dataclasses import dataclass

from abs_hil.api import BrakeCommand, Controller, Measurement, VehicleEstimate, parameter, wheel_slip


class PidSlip(Controller):
    """torque = I + Kp e + Kd de/dt, with e = target slip - slip and dI/dt = Ki e."""

    name = "pid-slip"

    @dataclass(frozen=True)
    class Params:
        target_slip: float = parameter(0.10, 0.04, 0.20)  # [-]
        kp_nm: float = parameter(8000.0, 0.0, 40000.0, "N m")  # per unit slip
        ki_nm_per_s: float = parameter(150000.0, 0.0, 1000000.0, "N m/s")  # per unit slip
        kd_nm_s: float = parameter(0.0, 0.0, 200.0, "N m s")  # per unit slip rate

    def restart(self) -> None:
        self.integral: list[float | None] = [None] * 4
        self.last_error = [0.0] * 4

    def control(self, m: Measurement, estimate: VehicleEstimate, caps: tuple[float, ...]) -> BrakeCommand:
        p, dt = self.params, self.config.control_period_s
        omega_v = estimate.v_ref / self.config.r_eff_m
        torque = []
        for i in range(4):
            demand = min(m.driver_torque[i], caps[i])
            if demand <= 0.0:  # no brake asked for: start afresh at the next onset
                self.integral[i], self.last_error[i] = None, 0.0
                torque.append(0.0)
                continue
            error = p.target_slip + wheel_slip(estimate.omega[i], omega_v)  # target - slip (slip > 0 braking)
            integral = demand if self.integral[i] is None else self.integral[i]
            rate = (error - self.last_error[i]) / dt
            self.last_error[i] = error
            raw = integral + p.kp_nm * error + p.kd_nm_s * rate
            value = min(max(raw, 0.0), demand)
            if value == raw:  # anti-windup: integrate only off the limits
                integral += p.ki_nm_per_s * error * dt
            self.integral[i] = min(max(integral, 0.0), demand)
            torque.append(value)
        return BrakeCommand(tuple(torque))
