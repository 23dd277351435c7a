"""The sensors an ABS ECU reads, as the plant emulates them: four wheel-speed sensors and an
inertial sensor. They turn the plant's true motion into what the ECU measures, once per
control cycle, seeded so that a run repeats bit for bit.

Wheel speed, by default ideally sampled: the wheel's speed at each cycle, zero below the
sensor's minimum speed. With a tone wheel (``teeth`` > 0) the edge timing is modelled:
the wheel's angle is followed in teeth;
each tooth edge that passes is time-stamped by the ECU's capture timer (quantised to its
resolution), and the speed is the angle between the last edge and the last edge of the
previous measurement over their time difference, assuming the nominal pitch. Each edge sits
off its nominal place by a fixed random pitch error, the realistic source of wheel-speed
noise. A cycle without an edge reports at most the speed that would have produced one by
now (the reading falls as a stopping wheel's edges thin out), and nothing (0) once no edge
has come for as long as one pitch takes at the sensor's minimum speed. Such a reading
lags the wheel by about an edge interval (1.3 ms at 130 km/h on 48 teeth, 4 ms at 40 km/h):
more than a 1 kHz sliding-mode loop tolerates (docs/estimation.md shows what it costs),
which is why the tone wheel is a choice and not the default.

A tyre of another radius (worn, a spare) is modelled at the sensor: the physics rolls the
nominal tyre, the sensor reports the speed a tyre (1 + error) times the nominal radius would
turn at, which is what the ECU sees of it.

Inertial sensor: the specific force along x and y (an accelerometer measures the tire and
drag forces over the mass, so a grade shows up in it: on a slope at rest it reads the
slope's g sin(theta)) and the yaw rate, each with a bias, a first-order filter lag and
white noise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from abs_hil.core.compiled import compiled
from abs_hil.core.layout import offsets, pack, size

KMH = 1.0 / 3.6
WHEEL_NAMES = ("FL", "FR", "RL", "RR")
#: What a sensor fault does, by kind (see SensorFault).
FAULT_KINDS = ("dropout", "stuck", "noisy", "bias_step")
INERTIAL = "inertial"
#: Noise is drawn this many cycles at a time.
NOISE_BLOCK = 1024


@dataclass(frozen=True)
class WheelSpeedSensorParams:
    """The four wheel-speed sensors (one design on every wheel)."""

    # tone wheel teeth; 0: ideal sampling, the wheel's speed at each cycle (the default, see
    # the module's docstring); 48 is a common passenger-car ring (43-100 are in use)
    teeth: int = 0
    timer_resolution_s: float = 1e-6  # the ECU's edge capture timer (1 MHz is typical)
    min_speed_kmh: float = 0.5  # below this the ECU reads no signal (its edge timeout)
    pitch_error: float = 0.001  # each edge's fixed offset, std as a fraction of a pitch (assumed)
    noise_rad_s: float = 0.0  # white noise added to each reading (electrical), std
    tyre_radius_error: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)  # per wheel, -0.03 = 3 % smaller


@dataclass(frozen=True)
class InertialSensorParams:
    """The inertial sensor (an ESC unit's accelerometer and yaw-rate gyro at the CG)."""

    accel_noise_mps2: float = 0.02  # white noise per sample, std (MEMS, after the filter)
    accel_bias_mps2: tuple[float, float] = (0.05, 0.0)  # residual offset x, y after the ECU's compensation
    yaw_rate_noise_rad_s: float = 0.002  # std
    yaw_rate_bias_rad_s: float = 0.0
    filter_lag_s: float = 0.01  # first-order filter of the sensor's output (about 16 Hz)


@dataclass(frozen=True)
class SensorFault:
    """A sensor fault from ``t_s`` on: a wheel sensor drops out (reads 0), sticks (keeps the
    reading it had), turns noisy (white noise of ``size`` rad/s std), or the accelerometer's
    x bias steps by ``size`` m/s^2."""

    t_s: float
    sensor: str  # FL, FR, RL, RR or inertial
    kind: str
    size: float = 0.0


@dataclass(frozen=True)
class SensorParams:
    """Every sensor of the plant (a scenario's ``sensors:``) and its ``faults:``."""

    seed: int = 1
    wheel_speed: WheelSpeedSensorParams = field(default_factory=WheelSpeedSensorParams)
    inertial: InertialSensorParams = field(default_factory=InertialSensorParams)
    faults: tuple[SensorFault, ...] = ()


class SensorReadings(NamedTuple):
    """One cycle's sensor signals."""

    omega: tuple[float, float, float, float]  # rad/s, wheel speeds as the ECU measures them
    accel: tuple[float, float]  # m/s^2, specific force x (negative when braking), y
    yaw_rate: float  # rad/s


class WheelSlots(NamedTuple):
    """The per-wheel sensor state (one row a wheel; see core/layout.py)."""

    position: int = 1  # the wheel's angle [teeth]
    omega_true: int = 1  # the true speed at the last cycle [rad/s]
    last_edge_t: int = 1  # the last edge's capture time [s]
    last_edge_k: int = 1  # its tooth index
    reading: int = 1  # the last reading [rad/s]
    scale: int = 1  # 1 / (1 + tyre radius error)


class WheelParams(NamedTuple):
    """The wheel-sensor parameter vector."""

    teeth: int = 1
    timer: int = 1  # [s]
    timeout: int = 1  # no edge for this long: no signal [s] (one pitch at the minimum speed)
    pitch_rad: int = 1  # 2 pi / teeth
    min_omega: int = 1  # the minimum speed [rad/s]


SLOT, PARAM = offsets(WheelSlots), offsets(WheelParams)


@compiled
def edge_time(t0: float, period_s: float, n0: float, n1: float, edge_at: float, timer_s: float) -> float:
    """When the edge at ``edge_at`` [teeth] passed, between positions n0 and n1 over the cycle
    from t0, as the capture timer stamps it (floored to its resolution)."""
    t = t0 + (edge_at - n0) / (n1 - n0) * period_s
    return math.floor(t / timer_s) * timer_s


@compiled
def wheel_speed_readings(
    state: np.ndarray,
    omega_true: tuple,
    t_s: float,
    period_s: float,
    pitch_offsets: np.ndarray,
    params: np.ndarray,
) -> None:
    """Advance the four sensors over one cycle ending at ``t_s``; their readings go to
    ``state[:, reading]``. ``pitch_offsets[i, k]`` is tooth k's edge offset [teeth]."""
    teeth = int(params[PARAM.teeth])
    timer, timeout, pitch = params[PARAM.timer], params[PARAM.timeout], params[PARAM.pitch_rad]
    t0 = t_s - period_s
    for i in range(4):
        row = state[i]
        w1 = omega_true[i] * row[SLOT.scale]
        n0 = row[SLOT.position]
        n1 = n0 + 0.5 * (row[SLOT.omega_true] + w1) * period_s / pitch
        row[SLOT.position], row[SLOT.omega_true] = n1, w1
        if teeth == 0:  # ideal sampling: the speed at the cycle's end
            row[SLOT.reading] = w1 if w1 >= params[PARAM.min_omega] else 0.0
            continue
        newest_k, newest_t = -1.0, 0.0
        if n1 > n0:
            k = math.floor(n0) - 1.0
            while k <= math.floor(n1) + 1.0:
                at = k + pitch_offsets[i, int(k) % teeth]
                if n0 < at <= n1 and k > row[SLOT.last_edge_k]:
                    newest_k, newest_t = k, edge_time(t0, period_s, n0, n1, at, timer)
                k += 1.0
        if newest_k >= 0.0 and newest_t > row[SLOT.last_edge_t]:
            span = newest_k - row[SLOT.last_edge_k]
            row[SLOT.reading] = span * pitch / (newest_t - row[SLOT.last_edge_t])
            row[SLOT.last_edge_k], row[SLOT.last_edge_t] = newest_k, newest_t
        else:
            since = t_s - row[SLOT.last_edge_t]
            bound = pitch / since if since > 0.0 else row[SLOT.reading]
            if bound < row[SLOT.reading]:
                row[SLOT.reading] = bound  # no edge yet: the wheel is at most this fast
        if t_s - row[SLOT.last_edge_t] > timeout:
            row[SLOT.reading] = 0.0  # below the minimum speed: no signal


class InertialSlots(NamedTuple):
    """The inertial sensor's state and parameters (one vector; see core/layout.py)."""

    filtered: int = 3  # fx, fy, yaw rate through the filter
    started: int = 1  # the filter has its first value
    bias: int = 3  # x, y, yaw rate
    noise: int = 3  # std of each
    lag: int = 1  # the filter's time constant [s]
    wheel_noise: int = 1  # the wheel readings' white noise [rad/s]
    period: int = 1  # the period the gain is for [s]
    gain: int = 1  # the filter's gain per period


INERTIAL_SLOT = offsets(InertialSlots)


@compiled
def sensor_readings(
    state: np.ndarray,
    omega_true: tuple,
    t_s: float,
    period_s: float,
    pitch_offsets: np.ndarray,
    params: np.ndarray,
    inertial: np.ndarray,
    specific_force_x: float,
    specific_force_y: float,
    yaw_rate: float,
    bias_step_x: float,
    noise: np.ndarray,
) -> tuple[float, float, float, float, float, float, float]:
    """One cycle of every sensor: the four wheel speeds [rad/s] (see wheel_speed_readings,
    plus their white noise), the specific force x, y [m/s^2] and the yaw rate [rad/s] (bias,
    then the first-order filter, exact per period, then noise); ``noise`` holds the cycle's
    seven standard normal draws."""
    if period_s > 0.0:
        wheel_speed_readings(state, omega_true, t_s, period_s, pitch_offsets, params)
    s = INERTIAL_SLOT
    raw = (
        specific_force_x + inertial[s.bias] + bias_step_x,
        specific_force_y + inertial[s.bias + 1],
        yaw_rate + inertial[s.bias + 2],
    )
    if inertial[s.started] == 0.0:
        inertial[s.started] = 1.0  # settled before the stop
        for k in range(3):
            inertial[s.filtered + k] = raw[k]
    elif period_s > 0.0:
        if period_s != inertial[s.period]:
            inertial[s.period] = period_s
            inertial[s.gain] = 1.0 if inertial[s.lag] <= 0.0 else -math.expm1(-period_s / inertial[s.lag])
        for k in range(3):
            inertial[s.filtered + k] += (raw[k] - inertial[s.filtered + k]) * inertial[s.gain]
    w = np.empty(4)
    for i in range(4):
        reading = state[i, SLOT.reading]
        w[i] = reading + inertial[s.wheel_noise] * noise[i] if reading > 0.0 else reading
    return (
        w[0],
        w[1],
        w[2],
        w[3],
        inertial[s.filtered] + inertial[s.noise] * noise[4],
        inertial[s.filtered + 1] + inertial[s.noise + 1] * noise[5],
        inertial[s.filtered + 2] + inertial[s.noise + 2] * noise[6],
    )


class Sensors:
    """The plant's sensors for one stop: ``read`` once per control cycle, after the plant has
    advanced to the cycle's time."""

    def __init__(self, params: SensorParams, r_eff_m: float, omega0: tuple[float, ...]) -> None:
        self.params = params
        w = params.wheel_speed
        rng = np.random.default_rng(params.seed)
        teeth = max(w.teeth, 1)  # ideal sampling keeps one (unused) tooth
        self._offsets = (
            rng.normal(0.0, w.pitch_error, size=(4, teeth)) if w.pitch_error > 0.0 and w.teeth else np.zeros((4, teeth))
        )
        self._rng = rng
        pitch = 2.0 * math.pi / teeth
        min_omega = w.min_speed_kmh * KMH / r_eff_m
        self._params = pack(
            WheelParams,
            teeth=float(w.teeth),
            timer=w.timer_resolution_s,
            timeout=pitch / min_omega,
            pitch_rad=pitch,
            min_omega=min_omega,
        )
        self._state = np.zeros((4, size(WheelSlots)))
        for i in range(4):
            scale = 1.0 / (1.0 + w.tyre_radius_error[i])
            omega = omega0[i] * scale
            row = self._state[i]
            # steady rolling before the stop: the last edge (tooth 0) passed half a pitch ago
            row[SLOT.position], row[SLOT.omega_true], row[SLOT.scale] = 0.5, omega, scale
            row[SLOT.last_edge_k] = 0.0
            row[SLOT.last_edge_t] = -(0.5 - self._offsets[i, 0]) * pitch / omega if omega > 0.0 else -1.0
            row[SLOT.reading] = omega
        i = params.inertial
        self._inertial = pack(
            InertialSlots,
            filtered=0.0,
            started=0.0,
            bias=(*i.accel_bias_mps2, i.yaw_rate_bias_rad_s),
            noise=(i.accel_noise_mps2, i.accel_noise_mps2, i.yaw_rate_noise_rad_s),
            lag=i.filter_lag_s,
            wheel_noise=w.noise_rad_s,
            period=0.0,
            gain=1.0,
        )
        self._noise_block = np.empty((0, 7))
        self._noise_at = NOISE_BLOCK
        self._stuck: dict[int, float] = {}
        self.t_s = 0.0

    def read(
        self,
        t_s: float,
        omega: tuple[float, ...],
        specific_force: tuple[float, float],
        yaw_rate: float,
        period_s: float,
    ) -> SensorReadings:
        """The readings at ``t_s`` (the end of a cycle of ``period_s``; at t = 0 the readings
        of the steady rolling before the stop)."""
        if self._noise_at >= NOISE_BLOCK:  # drawn in blocks: one draw a cycle costs more than the rest
            self._noise_block, self._noise_at = self._rng.standard_normal((NOISE_BLOCK, 7)), 0
        noise = self._noise_block[self._noise_at]
        self._noise_at += 1
        step = t_s - self.t_s if t_s > self.t_s else 0.0
        self.t_s = max(self.t_s, t_s)
        faults = self.params.faults
        bias_step = sum(f.size for f in faults if f.sensor == INERTIAL and t_s >= f.t_s) if faults else 0.0
        w0, w1, w2, w3, fx, fy, r = sensor_readings(
            self._state,
            omega,
            t_s,
            step,
            self._offsets,
            self._params,
            self._inertial,
            specific_force[0],
            specific_force[1],
            yaw_rate,
            bias_step,
            noise,
        )
        wheels = [w0, w1, w2, w3]
        for fault in faults:
            if t_s < fault.t_s or fault.sensor == INERTIAL:
                continue
            i = WHEEL_NAMES.index(fault.sensor)
            if fault.kind == "dropout":
                wheels[i] = 0.0
            elif fault.kind == "stuck":
                wheels[i] = self._stuck.setdefault(i, wheels[i])
            elif fault.kind == "noisy":
                wheels[i] = max(wheels[i] + fault.size * float(noise[i]), 0.0)
        return SensorReadings((wheels[0], wheels[1], wheels[2], wheels[3]), (fx, fy), r)
