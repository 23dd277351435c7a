"""The controller interface shared by the offline loop and the CAN service.

A controller sees what an ABS ECU has: the four wheel-speed sensors, the inertial sensor,
the driver's brake demand and its own nominal vehicle data. Each cycle its estimator
(estimation.py) turns them into the vehicle speed and acceleration and the wheel loads the
control laws need, and monitors the sensors; the law returns one brake torque per wheel.
It never sees the road mu or the plant's state; only the bench-only ``truth_inputs``
hands it the plant's true speed, acceleration and loads instead of its estimates.

Sensor faults, as production ABS reacts to them: one wheel sensor lost, ABS goes on with
the other three and the lost wheel, released for a moment (it may have locked before the
fault was found), takes its axle partner's command (select-low on that axle); more than one
lost, ABS is off and the driver's demand brakes (base braking).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any, ClassVar

from abs_hil.contract.messages import BrakeCommand, Measurement, Truth, VehicleEstimate
from abs_hil.controllers.estimation import ALL_WHEELS, NominalVehicle, VehicleEstimator
from abs_hil.controllers.params import load_params
from abs_hil.controllers.supervisor import Supervisor
from abs_hil.controllers.torque_model import TorqueEstimate
from abs_hil.core import hydraulics as hy
from abs_hil.core.actuators import ActuatorParams


@dataclass(frozen=True)
class ControllerConfig:
    """What a controller knows of the vehicle and how it is tuned."""

    gains: tuple[float, float] = field(default=(17.0, 12.0), metadata={"flag": "--gains"})  # K_f, K_r [1/s], eq. 29
    control_period_s: float = field(default=0.001, metadata={"flag": "--control-period"})
    wheel_inertia_kgm2: float = 0.6  # nominal J_w (Table 2)
    r_eff_m: float = 0.353  # nominal r_eff (Table 2)
    max_torque_nm: float = 4000.0  # T_max
    observer_bandwidth_hz: float = 100.0  # NDOB bandwidth (paper section 6.1)
    # the nominal tire's relative error: it is (1 + error) * eq. 2 at mu 1; 0.15 = 15 % off
    tire_model_error: float = field(default=0.0, metadata={"flag": "--tire-model-error"})
    # SMC: > 0 a sat(s/phi) layer [slip]; 0 the paper's sign function (eq. 31) always; None:
    # the sign function, but lagging_boundary_layer behind valves or a lag actuator
    boundary_layer: float | None = field(default=None, metadata={"flag": "--boundary-layer"})
    # both rear wheels get the lower (more releasing) demand
    select_low_rear: bool = field(default=False, metadata={"flag": "--select-low"})
    yaw_moment_limit: bool = True  # front axle: limit the torque difference (see controllers/axles.py)
    yaw_diff_start_nm: float = 0.0  # the front difference allowed at brake onset
    yaw_diff_rate_nm_per_s: float = 150.0  # and its growth [N m/s]
    hydraulics: ActuatorParams = field(default_factory=ActuatorParams)  # the modulator's nominal data
    # the actuator its torque commands drive, as its own model knows it: ideal (the torque as
    # commanded), lag (the nominal delay, lag and slew above: see torque_model.py), hydraulic
    actuator: str = field(default="ideal", metadata={"flag": "--actuator"})
    valve_deadband_bar: float = 3.0  # valve output: hold while the pressure estimate is this close
    valve_min_mode_s: float = 0.004  # valve output: keep a mode at least this long (the valve's own minimum)
    # the SMC's boundary layer [slip] behind an actuator that cannot follow the sign function's
    # switching: the valves (valve output) and a slew-limited caliper (lag); see smc_brake_torque
    lagging_boundary_layer: float = 0.2
    # the controller's own parameters (its Params) from this YAML; None: its defaults
    algo_params: str | None = field(default=None, metadata={"flag": "--algo-params"})
    # and single values over them, (name, value) pairs (a search's trial, --param NAME=VALUE)
    algo_values: tuple[tuple[str, float], ...] = field(default=(), metadata={"flag": "--param", "repeat": True})
    nominal: NominalVehicle = field(default_factory=NominalVehicle)  # the ECU's own vehicle data
    # bench only: the plant's true speed, acceleration and loads instead of the estimates
    truth_inputs: bool = field(default=False, metadata={"flag": "--truth-inputs"})

    def smc_boundary_layer(self, valves: bool = False) -> float:
        """The boundary layer a sliding-mode law runs with [slip]: its own if given, else
        ``lagging_boundary_layer`` behind ``valves`` or a lag actuator, which cannot follow the
        sign function's switching, else 0 (the sign function)."""
        if self.boundary_layer is not None:
            return self.boundary_layer
        return self.lagging_boundary_layer if valves or self.actuator == "lag" else 0.0

    @property
    def tire_model_scale(self) -> float:
        """The nominal tire's scale on eq. 2."""
        return 1.0 + self.tire_model_error


def controller_params(cls: type[Controller], path: str | None, values: tuple[tuple[str, float], ...] = ()) -> Any:
    """The parameters ``cls`` runs with: its ``Params``' defaults, with what the YAML at
    ``path`` sets and then ``values``; parameters for a controller that takes none are a
    one-line ValueError."""
    if cls.Params is None:
        if path is not None or values:
            raise ValueError(f"{path or '--param'}: controller {cls.__name__} takes no parameters")
        return None
    return load_params(cls.Params, path, values)


class Controller(ABC):
    """An ABS controller: ``step`` once per control period, ``reset`` between runs."""

    name: ClassVar[str]
    uses_gains: ClassVar[bool] = False  # the sliding-mode laws take K_front, K_rear (eq. 29)
    #: its gains on every road (an ECU does not know the road's mu), for a law with gains
    default_gains: ClassVar[tuple[float, float] | None] = None
    #: it commands valve modes itself (the others drive valves through a ValveOutput)
    commands_valves: ClassVar[bool] = False
    #: its own parameters: a frozen dataclass of numbers with defaults (params.py), which
    #: ``ControllerConfig.algo_params`` overrides; None: it takes none
    Params: ClassVar[type | None] = None

    def __init__(self, config: ControllerConfig) -> None:
        self.config = config
        self.params = controller_params(type(self), config.algo_params, config.algo_values)
        self.estimator = VehicleEstimator(config)
        # every law runs inside it (supervisor.py); a valve command's give-back is not made
        self.supervisor = Supervisor(config.control_period_s, config.r_eff_m, config.actuator != "hydraulic")
        self.reset()

    def reset(self) -> None:
        """Forget all state (a new stop begins)."""
        self.estimator.reset()
        self.supervisor.reset()
        self.estimate: VehicleEstimate | None = None
        self._applied: tuple[float, ...] = (0.0,) * 4
        c = self.config  # a lag actuator's torque is the controller's model of it, not its command
        self._torque_model = TorqueEstimate(c.hydraulics, c.control_period_s) if c.actuator == "lag" else None
        # the modulator is in its failsafe (over the bus: the plant says it brakes on the
        # driver's demand, not on our commands), so what the wheels get is the driver's torque
        self.actuator_bypassed = False
        self.restart()

    def restart(self) -> None:  # noqa: B027 - stateless laws need no reset
        """Forget the law's own state."""

    def step(self, m: Measurement) -> BrakeCommand:
        """This cycle's brake command from this cycle's measurement: estimate, then control
        (with the reaction to lost sensors), then the supervisor's judgement of it."""
        if self.actuator_bypassed:  # over the last period the driver braked, whatever we sent
            self.applied(m.driver_torque)  # the observer and the monitoring must see what brakes
            if self._torque_model:
                self._torque_model.settle(m.driver_torque)
        estimate = self.estimate = self.estimator.update(m, self._applied, self.actuator_bypassed, self.releasable())
        overridden = False  # the supervisor changed the law's command
        if estimate.abs_off or self.supervisor.base_braking:
            command = self._base_braking(m)
        else:
            command = self.control(m, estimate, self.estimator.caps)
            e = estimate
            given, base = self.supervisor.check(
                m.t, e.omega, m.accel[0], not e.inertial_fault, e.v_ref, m.driver_torque, command.brake_torque
            )
            if base:
                command, overridden = self._base_braking(m), True
            elif given is not None:
                command, overridden = command._replace(brake_torque=given), True
        delivered = self._torque_model.advance(command.brake_torque) if self._torque_model else command.brake_torque
        if self._torque_model or overridden:
            self.applied(delivered)  # the law's observer must see what brakes, not what it asked
        else:
            self._applied = delivered
        return command

    @staticmethod
    def _base_braking(m: Measurement) -> BrakeCommand:
        """ABS off: the driver's torque, the valves at rest (inlet open, outlet closed)."""
        return BrakeCommand(m.driver_torque, (hy.APPLY,) * 4)

    @abstractmethod
    def control(self, m: Measurement, estimate: VehicleEstimate, caps: tuple[float, ...]) -> BrakeCommand:
        """The law: this cycle's command from the measurement and the estimate; ``caps`` limits
        each wheel's torque (0 on a wheel the estimator probes or has just lost the sensor
        of), and a wheel whose sensor is lost takes its axle partner's command."""

    def warm_up(self) -> None:
        """One step on a typical measurement, then ``reset``: compiled code loads now rather
        than in the first real cycle."""
        omega = 20.0 / self.config.r_eff_m
        truth = Truth(20.0, -5.0, (3000.0,) * 4)
        m = Measurement(0.0, (omega,) * 4, (-5.0, 0.0), 0.0, (1000.0,) * 4, truth)
        self.step(m)
        self.step(m._replace(t=self.config.control_period_s))
        self.reset()

    def releasable(self) -> int:
        """Which wheels' brakes the actuator could empty now, for a probe (bit i: wheel i):
        every wheel's, unless the controller models a modulator that could not."""
        return ALL_WHEELS

    def applied(self, brake_torque: tuple[float, ...]) -> None:
        """The torque the actuator is estimated to deliver for the last command (a valve
        output's pressure estimate): what the observer and the sensor monitoring must see."""
        self._applied = tuple(brake_torque)
