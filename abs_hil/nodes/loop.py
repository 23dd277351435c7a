"""The offline closed loop: plant and controller in one process, no bus, deterministic.

Each control period: read the plant's sensors, run the controller (its estimator, then its
law), hand the command to the actuator, integrate the plant for one period at its finer
step. One row per period is recorded: the state at the period's start with the torque
applied just before it, and the controller's estimate of it.
"""

from __future__ import annotations

import math
import operator
import time
from array import array
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from abs_hil.contract.codec import Quantiser, signal_maximum
from abs_hil.contract.messages import Truth, VehicleEstimate
from abs_hil.controllers import (
    TORQUE_ON_HYDRAULIC,
    BrakeCommand,
    ControllerConfig,
    Measurement,
    controller_class,
    gains_for,
    make_controller,
    params_of,
    torque_on_hydraulic,
)
from abs_hil.controllers.guard import failure, refusal
from abs_hil.core.kpi import Kpis, abs_activity, compute_kpis, estimation_errors
from abs_hil.nodes.stats import StepTiming
from plant_emulator.bounds import bd_min
from plant_emulator.plant import DEFAULT_PLANT_STEP_S, Plant, PlantOutputs
from plant_emulator.scenario import Scenario
from plant_emulator.sensors import SensorReadings

#: The most torque a command may ask for [N m]: the contract's range (a command beyond it is
#: refused, controllers/guard.py).
TORQUE_LIMIT_NM = signal_maximum("BrakeTorqueCommand", "BrakeTorque_FL")

WHEEL_SERIES = ("omega", "slip", "slip_ref", "brake_torque", "command", "fz", "mu")
SCALAR_SERIES = ("t", "x", "y", "vx", "speed", "ax", "yaw_rate", "psi", "steer")
#: The controller's estimate, recorded beside the truth (NaN where none was seen).
ESTIMATE_SERIES = ("v_est", "fz_est")
#: What a summary calls the controller's inputs.
INPUTS = ("estimated", "truth inputs")
OUTPUT_WHEEL_SERIES = tuple(name for name in WHEEL_SERIES if name != "command")  # the plant's, per wheel
_scalars_of = operator.attrgetter(*SCALAR_SERIES)
_wheels_of = operator.attrgetter(*OUTPUT_WHEEL_SERIES)


@dataclass(frozen=True)
class RunConfig:
    """How one offline run is set up."""

    controller: str = "smc-ndob"
    actuator: str = "ideal"
    gains: tuple[float, float] | None = None  # None: the controller's own (default_gains)
    paper_gains: bool = False  # with no gains given, the scenario's (the paper's per-road Table 3)
    control_period_s: float = 0.001
    plant_step_s: float = DEFAULT_PLANT_STEP_S
    tire_model_error: float = 0.0  # relative error of the controller's nominal tire, e.g. 0.15
    boundary_layer: float | None = None  # SMC's; None: by the actuator (ControllerConfig.smc_boundary_layer)
    quantise: bool = False  # pass measurements and commands through the DBC's encoding, as the bus does
    output: str | None = None  # "torque" or "valve"; None: valve for the hydraulic actuator
    select_low_rear: bool = False
    algo_params: str | None = None  # the controller's own parameters (YAML); None: its defaults
    algo_values: tuple[tuple[str, float], ...] = ()  # and single values over them
    truth_inputs: bool = False  # bench only: the controller gets the plant's truth, not its estimates

    @property
    def resolved_output(self) -> str:
        return self.output or ("valve" if self.actuator == "hydraulic" else "torque")


@dataclass
class RunResult:
    """A finished run: its series (arrays, wheel ones shaped [n, 4]), KPIs and timing."""

    scenario: Scenario
    config: RunConfig
    gains: tuple[float, float] | None
    series: dict[str, np.ndarray]
    kpis: Kpis
    bd_min_m: float
    wall_s: float
    extra: dict = field(default_factory=dict)

    def summary(self) -> dict:
        """The JSON summary printed by ``simulate`` and ``run``."""
        k = self.kpis
        return {
            "scenario": self.scenario.name,
            "controller": self.config.controller,
            "actuator": self.config.actuator,
            "gains": list(self.gains) if self.gains else None,
            "bd_m": round(k.bd_m, 4),
            "bd_min_m": round(self.bd_min_m, 4),
            "bd_ratio": round(k.bd_m / self.bd_min_m, 5),
            "ise": round(k.ise, 6),
            "ise_per_wheel": [round(v, 6) for v in k.ise_per_wheel],
            "iaca_nm": round(k.iaca_nm, 1),
            "stop_time_s": round(k.stop_time_s, 4),
            "sim_s": round(float(self.series["t"][-1]), 4),
            "wall_s": round(self.wall_s, 4),
            "wheel_lock": k.wheel_lock,
            "max_lock_s": round(k.max_lock_s, 4),
            "lock_above_15kmh_s": round(k.lock_above_15kmh_s, 4),
            "heading_deviation_deg": round(k.heading_deviation_deg, 3),
            "max_yaw_rate_dps": round(k.max_yaw_rate_dps, 3),
            "reached_exit": k.reached_exit,
            "below_bound": k.bd_m < self.bd_min_m,
            "output": self.config.resolved_output,
            "control_period_s": self.config.control_period_s,
            "plant_step_s": self.config.plant_step_s,
            "tire_model_error": self.config.tire_model_error,
            "quantised": self.config.quantise,
            "inputs": INPUTS[self.config.truth_inputs],
            "estimation": self.estimation_errors(),
            **self.extra,
        }

    def estimation_errors(self) -> dict | None:
        """The controller's estimation errors during ABS activity above 10 km/h (None with truth
        inputs, where it estimates nothing)."""
        if self.config.truth_inputs:
            return None
        s = self.series
        window = abs_activity(s["t"], s["command"], np.asarray(self.scenario.driver_torque_nm), s["vx"])
        return estimation_errors(window, s["vx"], s["v_est"], s["fz"], s["fz_est"])


def default_gains(scenario: Scenario, controller: str, paper_gains: bool = False) -> tuple[float, float]:
    """A controller's gains: its own, one set for every road, since an ECU does not know the
    road; with ``paper_gains`` the scenario's (the paper's per-road Table 3 values, a bench
    comparison). A controller without gains gets SMC+NDOB's, which it does not use."""
    own = controller_class(controller).default_gains or ControllerConfig().gains
    return scenario.gains.get(controller, own) if paper_gains else own


def measurement(out: PlantOutputs, sensors: SensorReadings) -> Measurement:
    """What the controller gets: the sensors' readings, the driver's demand, and the truth
    the bench carries beside them."""
    truth = Truth(out.vx, out.ax, out.fz)
    return Measurement(out.t, sensors.omega, sensors.accel, sensors.yaw_rate, out.driver_torque, truth)


def controller_config(cfg: RunConfig, gains: tuple[float, float]) -> ControllerConfig:
    """The controller's tuning; its vehicle and actuator data are its own nominal ones
    (ControllerConfig's: the modulator's nominal data), not the plant's, so that a scenario's
    or a sweep's ``actuator:`` changes the plant only and is the ECU's model error, as its
    ``vehicle:`` is. Which kind of actuator it drives it knows."""
    return ControllerConfig(
        gains=gains,
        control_period_s=cfg.control_period_s,
        tire_model_error=cfg.tire_model_error,
        boundary_layer=cfg.boundary_layer,
        select_low_rear=cfg.select_low_rear,
        actuator=cfg.actuator,
        algo_params=cfg.algo_params,
        algo_values=cfg.algo_values,
        truth_inputs=cfg.truth_inputs,
    )


NO_ESTIMATE = (math.nan,) * 5


class Recorder:
    """One row per control period: the plant's outputs and the command issued then, kept as
    flat float arrays (8 bytes a value, 336 bytes a row) rather than Python objects, since a
    long realtime run records every cycle."""

    def __init__(self) -> None:
        self._scalar_rows = array("d")  # SCALAR_SERIES, row after row
        self._wheel_rows = array("d")  # OUTPUT_WHEEL_SERIES, four values each, row after row
        self._commands = array("d")
        self._estimates = array("d")  # v_est, fz_est x 4
        self.rows = 0

    def add(self, out: PlantOutputs, command: tuple[float, ...], estimate: VehicleEstimate | None = None) -> None:
        self._scalar_rows.extend(_scalars_of(out))
        omega, slip, slip_ref, brake_torque, fz, mu = _wheels_of(out)
        self._wheel_rows.extend(omega + slip + slip_ref + brake_torque + fz + mu)  # one extend: each costs ~0.5 us
        self._commands.extend(command)
        self._estimates.extend(NO_ESTIMATE if estimate is None else (estimate.v_ref, *estimate.fz))
        self.rows += 1

    def set_estimate(self, row: int, v_ref: float | None = None, fz: tuple[float, ...] | None = None) -> None:
        """Record the controller's estimate of an earlier row (it comes over the bus later)."""
        at = row * len(NO_ESTIMATE)
        if v_ref is not None:
            self._estimates[at] = v_ref
        if fz is not None:
            self._estimates[at + 1 : at + 5] = array("d", fz)

    def series(self) -> dict[str, np.ndarray]:
        scalars = np.array(self._scalar_rows, dtype=float).reshape(self.rows, len(SCALAR_SERIES))
        wheels = np.array(self._wheel_rows, dtype=float).reshape(self.rows, len(OUTPUT_WHEEL_SERIES), 4)
        series = {name: np.ascontiguousarray(scalars[:, k]) for k, name in enumerate(SCALAR_SERIES)}
        series |= {name: np.ascontiguousarray(wheels[:, k]) for k, name in enumerate(OUTPUT_WHEEL_SERIES)}
        series["command"] = np.array(self._commands, dtype=float).reshape(self.rows, 4)
        estimates = np.array(self._estimates, dtype=float).reshape(self.rows, 5)
        series["v_est"], series["fz_est"] = (
            np.ascontiguousarray(estimates[:, 0]),
            np.ascontiguousarray(estimates[:, 1:]),
        )
        return {name: series[name] for name in (*SCALAR_SERIES, *WHEEL_SERIES, *ESTIMATE_SERIES)}


def result_from(
    scenario: Scenario, cfg: RunConfig, gains: tuple[float, float] | None, series: dict[str, np.ndarray], wall_s: float
) -> RunResult:
    """KPIs of a recorded stop, the same whether it ran offline, over a bus, or from a log."""
    kpis = compute_kpis(
        series["t"],
        series["speed"],
        series["slip"],
        series["slip_ref"],
        series["brake_torque"],
        scenario.exit_speed_mps,
        series.get("psi"),
        series.get("yaw_rate"),
    )
    return RunResult(scenario, cfg, gains, series, kpis, bd_min(scenario), wall_s)


def check_output(cfg: RunConfig) -> None:
    """The hydraulic actuator takes valve modes: a torque output cannot drive it."""
    if torque_on_hydraulic(cfg.actuator, cfg.resolved_output, cfg.controller):
        raise ValueError(f"{TORQUE_ON_HYDRAULIC}: use --output valve (the default for it)")


def valve_switch_rate(plant: Plant, stop_time_s: float) -> float | None:
    """Valve switches per second per wheel over the stop (None without valves)."""
    switches = getattr(plant.actuator, "switches", None)
    return None if switches is None or stop_time_s <= 0.0 else round(switches / stop_time_s / 4.0, 2)


def apply_and_advance(plant: Plant, command: BrakeCommand | None, period_s: float) -> None:
    """One control period of the plant under a command, the step the offline loop and the
    plant node share: the valve modes for a hydraulic actuator, the torques for the others;
    None (or no valve modes for valves) is base braking, ABS off."""
    if command is None or (plant.actuator.takes_valves and command.valve_modes is None):
        plant.base_braking()
    elif plant.actuator.takes_valves:
        plant.command_valves(command.valve_modes)
    else:
        plant.command(command.brake_torque)
    plant.advance(period_s)


def simulate(scenario: Scenario, cfg: RunConfig = RunConfig()) -> RunResult:
    """Run one stop offline until the exit speed (or the scenario's time limit)."""
    check_output(cfg)
    gains = cfg.gains or default_gains(scenario, cfg.controller, cfg.paper_gains)
    controller = make_controller(cfg.controller, controller_config(cfg, gains), cfg.resolved_output)
    plant = Plant(scenario, cfg.actuator, cfg.plant_step_s)
    quantiser = Quantiser(control_period_s=cfg.control_period_s) if cfg.quantise else None
    recorder = Recorder()
    refused: Counter[str] = Counter()
    timing = StepTiming(cfg.control_period_s)
    n_max = int(scenario.max_time_s / cfg.control_period_s)
    start = time.perf_counter()
    for _ in range(n_max + 1):
        out = plant.outputs()
        m = measurement(out, plant.read_sensors(out, cfg.control_period_s))
        if quantiser:
            m = quantiser.measurement(m)
        began = time.perf_counter()
        try:
            command = controller.step(m)
        except Exception as exc:  # the law's own code (a plug-in's): the stop ends, naming it
            raise failure(controller, "step", exc, m.t) from exc
        timing.add(time.perf_counter() - began)
        cause = refusal(command, cfg.resolved_output, TORQUE_LIMIT_NM)
        if cause is not None:  # never applied: the cycle goes unanswered, the driver brakes
            refused[cause] += 1
            command = None
        elif quantiser:
            command = quantiser.command(command)
        recorder.add(out, m.driver_torque if command is None else command.brake_torque, controller.estimate)
        if plant.stopped:
            break
        apply_and_advance(plant, command, cfg.control_period_s)
    wall_s = time.perf_counter() - start
    result = result_from(scenario, cfg, gains_for(cfg.controller, gains), recorder.series(), wall_s)
    result.extra["valve_switches_per_s"] = valve_switch_rate(plant, result.kpis.stop_time_s)
    result.extra["sensor_monitoring"] = controller.estimator.diagnostics()
    result.extra["supervisor"] = controller.supervisor.summary()
    result.extra["params"] = params_of(controller)
    result.extra["step_time"] = timing.summary()  # the law's own cost per cycle, against the cycle
    result.extra["commands_refused"] = dict(sorted(refused.items()))  # by cause (controllers/guard.py)
    return result
