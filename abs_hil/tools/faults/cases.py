"""The fault campaign's cases, what each does to the loop and what it must show beyond what
every case must (its ``checks``; see checks.py), and the campaign's settings."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from abs_hil.contract.codec import SENSOR_MESSAGES
from abs_hil.nodes.bus import BusSpec
from abs_hil.tools.faults.checks import (
    abs_goes_on,
    abs_switched_off,
    clean_run,
    controller_kill_handled,
    corruption_rejected,
    forgery_exposure,
    forgery_rejected,
    no_long_lock,
    outage_resynchronised,
    plant_kill_handled,
    run_control_ignored,
    sensor_faults_found,
    stale_demand_handled,
    third_node_rejected,
)
from abs_hil.tools.faults.summaries import CaseEvidence
from plant_emulator.sensors import SensorFault

#: A verdict: what the evidence shows that must not be (empty: the claim holds).
Check = Callable[[CaseEvidence], list[str]]


@dataclass(frozen=True)
class FaultCase:
    """One line of the campaign: what is done to the loop."""

    name: str
    fault: str
    gateway: tuple[str, ...] = ()  # abs-hil inject flags, applied in both directions
    third_node: tuple[str, str, float] | None = None  # (kind, messages, frames per second)
    kill: str | None = None  # "plant" or "controller", SIGKILLed mid-stop, then started again
    checks: tuple[Check, ...] = ()  # what must hold beyond what every case must show (checks.always)
    sensor_faults: tuple[SensorFault, ...] = ()  # the plant's sensors fail (its scenario's faults:)
    # what an attack achieved that the contract cannot stop (empty: nothing); reported, not a pass
    exposure: Check | None = None
    # the DTCs it must set (contract/diagnostics.py's fault keys), read by a tester after the stop
    dtcs: tuple[str, ...] = ()


SENSOR_IDS = ",".join(SENSOR_MESSAGES)
CASES = (
    FaultCase("baseline", "no fault", checks=(clean_run,)),
    FaultCase("drop_1pct", "1 % of frames dropped at random", ("--drop", "0.01")),
    FaultCase("drop_10pct", "10 % of frames dropped at random", ("--drop", "0.10")),
    FaultCase("burst_50ms", "every frame dropped for 50 ms", ("--burst", "50", "--burst-at", "1.2")),
    FaultCase("delay_1ms", "every frame delayed 1 ms each way", ("--delay", "1")),
    FaultCase("delay_2ms", "every frame delayed 2 ms each way", ("--delay", "2")),
    FaultCase("delay_5ms", "every frame delayed 5 ms each way", ("--delay", "5")),
    FaultCase("jitter_0_5ms", "each frame delayed 0-5 ms (uniform, order kept)", ("--jitter", "5")),
    FaultCase("duplicate_5pct", "5 % of frames sent twice", ("--duplicate", "0.05")),
    FaultCase("reorder_5pct", "5 % of frames swapped with the next", ("--reorder", "0.05")),
    FaultCase("corrupt_2pct", "one bit flipped in 2 % of frames", ("--corrupt", "0.02"), checks=(corruption_rejected,)),
    FaultCase(
        "spoof_commands",
        "third node: zero-torque brake commands with a bad E2E CRC, 1000/s",
        (),
        ("bad-crc", "BrakeTorqueCommand", 1000.0),
        checks=(third_node_rejected,),
        dtcs=("foreign_sender",),
    ),
    FaultCase(
        "stale_replay",
        "third node: wheel speeds and commands replayed 20 ms late (valid CRC, stale counter)",
        (),
        ("replay", "WheelSpeedsFront,BrakeTorqueCommand", 0.0),
        checks=(third_node_rejected,),
    ),
    FaultCase(
        "wrong_dlc",
        "third node: wheel speeds and commands cut to 6 bytes, 500/s",
        (),
        ("wrong-dlc", "WheelSpeedsFront,BrakeTorqueCommand", 500.0),
        checks=(third_node_rejected,),
    ),
    FaultCase(
        "out_of_range",
        "third node: valid E2E, wheel speed 256 rad/s and torque 4095 N m, 500/s",
        (),
        ("out-of-range", "WheelSpeedsFront,BrakeTorqueCommand", 500.0),
        checks=(third_node_rejected,),
    ),
    FaultCase(
        "flood_foreign",
        "third node: 5000 frames/s of other IDs",
        (),
        ("foreign", "", 5000.0),
        checks=(third_node_rejected,),
    ),
    FaultCase(
        "flood_bad_crc",
        "third node: 5000 frames/s of our IDs with bad CRCs",
        (),
        ("bad-crc", SENSOR_IDS + ",BrakeTorqueCommand", 5000.0),
        checks=(third_node_rejected,),
        dtcs=("e2e_crc", "foreign_sender"),
    ),
    FaultCase(
        "run_control_replayed",
        "third node: the run's RunControl start, as heard, replayed mid-stop 20/s",
        (),
        ("replay-start", "", 20.0),
        checks=(run_control_ignored,),
        dtcs=("run_control_rejected",),
    ),
    FaultCase(
        "run_control_spoofed",
        "third node with the DBC: RunControl reset of the run (valid E2E) stating a 2 ms cycle, mid-stop 20/s",
        (),
        ("forge", "RunControl", 20.0),
        checks=(run_control_ignored,),
        dtcs=("run_control_rejected",),
    ),
    FaultCase(
        "forged_commands",
        "third node with the DBC: a no-braking twin of every command (valid CRC, counter one on)",
        (),
        ("forge", "BrakeTorqueCommand", 0.0),
        checks=(forgery_rejected,),
        exposure=forgery_exposure,
    ),
    FaultCase(
        "sensor_outage_20",
        "every sensor frame lost for 100 ms (20 cycles, past the counter's span), then back",
        ("--burst", "100", "--burst-at", "1.2", "--messages", SENSOR_IDS, "--direction", "a2b"),
        checks=(outage_resynchronised,),
        dtcs=("sensor_timeout",),
    ),
    FaultCase(
        "driver_demand_lost",
        "DriverBrakeDemand lost from 1.2 s into the stop to its end",
        ("--burst", "60000", "--burst-at", "1.2", "--messages", "DriverBrakeDemand", "--direction", "a2b"),
        checks=(stale_demand_handled,),
        dtcs=("driver_demand_timeout",),
    ),
    FaultCase(
        "plant_killed",
        "plant SIGKILLed mid-stop, a new plant started 0.5 s later",
        kill="plant",
        checks=(plant_kill_handled,),
        dtcs=("sensor_timeout",),
    ),
    FaultCase(
        "controller_killed",
        "controller SIGKILLed mid-stop, a new one started 0.5 s later",
        kill="controller",
        checks=(controller_kill_handled,),
    ),
    # a blind wheel (dropout, noise) may lock longer than 150 ms at 200 Hz: docs/faults.md
    FaultCase(
        "wheel_sensor_dropout",
        "the FL wheel-speed sensor drops out (reads 0) 1 s into the stop",
        checks=(abs_goes_on,),
        sensor_faults=(SensorFault(1.0, "FL", "dropout"),),
        dtcs=("wheel_FL_signal_lost",),
    ),
    FaultCase(
        "wheel_sensor_stuck",
        "the RR wheel-speed sensor sticks at its reading 1 s into the stop",
        checks=(abs_goes_on, no_long_lock),
        sensor_faults=(SensorFault(1.0, "RR", "stuck"),),
        dtcs=("wheel_RR_stuck",),
    ),
    FaultCase(
        "wheel_sensor_noisy",
        "the FR wheel-speed sensor turns noisy (10 rad/s white noise) 1 s into the stop",
        checks=(abs_goes_on,),
        sensor_faults=(SensorFault(1.0, "FR", "noisy", 10.0),),
        dtcs=("wheel_FR_erratic",),
    ),
    FaultCase(
        "two_wheel_sensors_lost",
        "the FL and RL wheel-speed sensors drop out 1 s into the stop",
        checks=(abs_switched_off,),
        sensor_faults=(SensorFault(1.0, "FL", "dropout"), SensorFault(1.0, "RL", "dropout")),
        dtcs=("wheel_FL_signal_lost", "wheel_RL_signal_lost"),
    ),
    FaultCase(
        "inertial_bias_step",
        "the accelerometer's x offset steps by +2 m/s^2 1 s into the stop",
        checks=(sensor_faults_found,),
        sensor_faults=(SensorFault(1.0, "inertial", "bias_step", 2.0),),
        dtcs=("inertial_sensor",),
    ),
)
CASE_NAMES = tuple(case.name for case in CASES)


@dataclass(frozen=True)
class CampaignConfig:
    """How the campaign runs. The default 200 Hz leaves room for the Python gateway's
    hop (about 0.2 ms each way, p99 about 2 ms); a hardware gateway allows 1 kHz."""

    bus_a: BusSpec
    bus_b: BusSpec | None
    out_dir: Path
    scenario: str = "high_mu"
    algo: str = "smc-ndob"
    algo_params: str | None = None  # the controller's own parameters (YAML)
    rate_hz: float = 200.0
    watchdog_cycles: int = 3
    timeout_cycles: int = 3  # the plant's command timeout, in cycles
    max_command_age: int | None = 0  # the plant discards commands older than this (cycles)
    kill_after_s: float = 1.0
    restart_after_s: float = 0.5
    seed: int = 0
    dbc: str | None = None
    cases: tuple[str, ...] = CASE_NAMES
    secoc_key: str | None = None  # the nodes authenticate commands and RunControl with this key file (None: no SecOC)
    clear_dtcs: bool = True  # a tester clears the controller's DTCs before each case (else they accumulate)
