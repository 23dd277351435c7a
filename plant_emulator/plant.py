"""The plant as one object: vehicle state, actuator and road, stepped at a fine step.

A thin stateful shell around the pure physics in :mod:`plant_emulator.vehicle`; the
offline loop and the CAN plant process both drive it through ``command`` and ``advance``.
"""

from __future__ import annotations

from typing import NamedTuple

from plant_emulator import vehicle
from plant_emulator.actuators import make_actuator
from plant_emulator.driver import Driver
from plant_emulator.scenario import Scenario
from plant_emulator.tire import reference_slip_eq38

#: Default plant integration step [s]; the convergence test shows halving it moves BD < 0.1 %.
DEFAULT_PLANT_STEP_S = 0.0005


class PlantOutputs(NamedTuple):
    """What the plant exposes at one instant (true values, wheels FL, FR, RL, RR)."""

    t: float  # s
    x: float  # m, distance travelled
    vx: float  # m/s
    ax: float  # m/s^2
    yaw_rate: float  # rad/s
    psi: float  # rad, heading
    omega: tuple[float, ...]  # rad/s
    slip: tuple[float, ...]  # eq. 7
    slip_ref: tuple[float, ...]  # -lambda*(Fz), eq. 38
    fz: tuple[float, ...]  # N
    mu: tuple[float, ...]  # road friction under each wheel
    brake_torque: tuple[float, ...]  # N m, applied at the wheel
    driver_torque: tuple[float, ...]  # N m, the driver's demand
    steer: float  # rad, front road-wheel angle


class Plant:
    """A vehicle braking through one scenario."""

    def __init__(self, scenario: Scenario, actuator: str = "ideal", plant_step_s: float = DEFAULT_PLANT_STEP_S) -> None:
        if plant_step_s <= 0.0:
            raise ValueError("plant step must be positive")
        self.scenario = scenario
        self.params = scenario.vehicle
        self.plant_step_s = plant_step_s
        self.actuator = make_actuator(actuator, scenario.actuator, scenario.driver_torque_nm)
        self.driver = Driver(scenario.driver)
        self.steer_rad = self.driver.angle_rad
        self.state = vehicle.initial_state(self.params, scenario.initial_speed_mps)
        self._applied: tuple[float, ...] = (0.0,) * 4

    def command(self, brake_torque: tuple[float, ...]) -> None:
        """Hand the actuator a new brake torque command [N m]."""
        self.actuator.command(self.state.t, brake_torque)

    def command_valves(self, modes: tuple[int, ...]) -> None:
        """Hand the (hydraulic) actuator new valve modes, apply / hold / dump per wheel."""
        self.actuator.command_valves(self.state.t, modes)

    def base_braking(self) -> None:
        """ABS off: the driver's demand reaches the brakes (valves at rest for hydraulics)."""
        self.actuator.base_braking(self.state.t, self.scenario.driver_torque_nm)

    def advance(self, duration_s: float) -> None:
        """Integrate the plant over ``duration_s`` in whole plant steps."""
        n = max(1, round(duration_s / self.plant_step_s))
        h = duration_s / n
        sc, params, state = self.scenario, self.params, self.state
        steer = self.steer_rad = self.driver.steer(state.psi, state.r, duration_s)
        for _ in range(n):
            applied = self.actuator.advance(state.t, h)
            state = vehicle.step(state, params, applied, sc.road.mu(state.path), steer, h)
        self.state = state
        self._applied = applied

    def outputs(self) -> PlantOutputs:
        s, sc = self.state, self.scenario
        fz = vehicle.wheel_loads(self.params, s.ax_lt, s.ay_lt)
        return PlantOutputs(
            t=s.t,
            x=s.x,
            vx=s.vx,
            ax=s.ax,
            yaw_rate=s.r,
            psi=s.psi,
            omega=s.omega,
            slip=vehicle.slips(s, self.params, self.steer_rad),
            slip_ref=tuple(-reference_slip_eq38(f) for f in fz),
            fz=fz,
            mu=sc.road.mu(s.path),
            brake_torque=self._applied,
            driver_torque=sc.driver_torque_nm,
            steer=self.steer_rad,
        )

    @property
    def stopped(self) -> bool:
        """True once the vehicle has slowed to the scenario's exit speed."""
        return self.state.vx <= self.scenario.exit_speed_mps
