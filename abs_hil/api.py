"""The public controller API: everything a controller of one's own needs, in one module
(docs/controllers.md shows a complete one).

A controller subclasses ``Controller`` and defines ``control(m, estimate, caps)``, which
returns this cycle's ``BrakeCommand``. The host calls ``step(m)`` once per control period
(``ControllerConfig.control_period_s``): the ECU's estimator turns the measurement into a
``VehicleEstimate`` (vehicle speed, acceleration and wheel loads, and the sensor monitoring's
verdicts), ``control`` is called with it, and the supervisor checks the answer (an ABS may
take braking away from the driver only to keep a wheel from locking). ``restart()`` clears
the law's own state between stops. Wheels are in FL, FR, RL, RR order.

What each field means, with its unit:

- ``Measurement``: ``t`` [s] since the stop began; ``omega`` [rad/s] the wheel-speed
  sensors; ``accel`` [m/s^2] the inertial sensor's specific force x (negative when braking)
  and y; ``yaw_rate`` [rad/s]; ``driver_torque`` [N m] the driver's brake demand per wheel;
  ``truth`` (bench only, None on an ECU's bus); ``held`` bit i: wheel i's reading is held
  over a lost frame.
- ``VehicleEstimate``: ``v_ref`` [m/s] and ``a_ref`` [m/s^2] the vehicle's speed and
  acceleration; ``fz`` [N] the wheel loads; ``omega`` [rad/s] the wheel speeds, tyre
  tolerance compensated; ``wheel_faults`` bit i: wheel i's sensor is lost;
  ``inertial_fault``; ``abs_off`` (the host brakes on the driver's demand, ``control`` is
  not called); ``degraded`` (a wheel sensor lost or suspect).
- ``caps`` [N m]: each wheel's torque limit this cycle (0 where the estimator probes a
  wheel or has just lost its sensor).
- ``BrakeCommand``: ``brake_torque`` [N m] per wheel, each in [0, ``max_torque_nm``]; and,
  from a controller that commands valves (``commands_valves = True``), ``valve_modes``
  (``APPLY``, ``HOLD``, ``DUMP``). A command that is not finite, negative, above the limit
  or of the wrong shape is never sent: the host counts it and the plant's watchdog decides.
- ``ControllerConfig``: what the ECU knows of its vehicle and actuator (nominal wheel inertia
  ``wheel_inertia_kgm2``, radius ``r_eff_m``, ``max_torque_nm``, the ``actuator`` kind,
  ``control_period_s``) and ``algo_params``, the YAML of the controller's own parameters.

A controller's own parameters are a frozen dataclass named ``Params`` on the class, each
field a float with a default, ``parameter(default, low, high, unit)`` for one that ``tune``
may search; ``--algo-params FILE.yaml`` overrides them and the controller reads them as
``self.params``. A torque controller drives the hydraulic modulator through the host's valve
output (its own pressure estimate), unchanged.
"""

from __future__ import annotations

from abs_hil.contract.messages import BrakeCommand, Measurement, Truth, VehicleEstimate
from abs_hil.controllers.base import Controller, ControllerConfig
from abs_hil.controllers.estimation import NominalVehicle, VehicleEstimator
from abs_hil.controllers.params import parameter
from abs_hil.core.hydraulics import APPLY, DUMP, HOLD
from abs_hil.core.slip import wheel_slip

#: The version of this API; a change that breaks a controller written against it raises it.
API_VERSION = 1

__all__ = [
    "API_VERSION",
    "APPLY",
    "DUMP",
    "HOLD",
    "BrakeCommand",
    "Controller",
    "ControllerConfig",
    "Measurement",
    "NominalVehicle",
    "Truth",
    "VehicleEstimate",
    "VehicleEstimator",
    "parameter",
    "wheel_slip",
]
