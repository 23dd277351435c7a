"""The host fails safe around a law's own code (a plug-in's, once they load): what ``step``
raises ends the offline stop with one line naming it; over the bus the service stays up,
withholds the command, lights the lamp and serves the next run; a command that may not be
sent (not finite, negative, over the contract's range, the wrong shape) is never encoded and
is counted by its cause (abs_hil/controllers/guard.py)."""

from __future__ import annotations

import dataclasses
import math
import threading

import numpy as np
import pytest
from test_bus import service_cfg
from test_service_rules import Ecu

from abs_hil.cli import main
from abs_hil.controllers import CONTROLLERS, BrakeCommand
from abs_hil.controllers import guard as g
from abs_hil.controllers.guard import ControllerError, refusal
from abs_hil.nodes.loop import TORQUE_LIMIT_NM, RunConfig, simulate
from abs_hil.nodes.plant_node import PlantNodeConfig
from abs_hil.tools.runner import run_in_process
from conftest import scenario

SMC_NDOB = CONTROLLERS["smc-ndob"]
#: The laws below as a user names them (a file's class, loaded as the plug-in host loads any).
RAISES_AT_100, NAN_FROM_50 = f"{__file__}:RaisesAt100", f"{__file__}:NanFrom50"


class Counting(SMC_NDOB):
    """SMC+NDOB that counts its steps in each run."""

    def restart(self) -> None:
        super().restart()
        self.steps = 0

    def step(self, m):
        self.steps += 1
        return super().step(m)


class RaisesAt100(Counting):
    """Its 100th step of each run raises."""

    def step(self, m):
        if self.steps == 99:
            raise ZeroDivisionError("a user's bug")
        return super().step(m)


class NanFrom50(Counting):
    """It asks for NaN on the front left from its 50th step."""

    def step(self, m):
        command = super().step(m)
        return command if self.steps < 50 else command._replace(brake_torque=(math.nan, *command.brake_torque[1:]))


@pytest.mark.parametrize(
    ("command", "output", "cause"),
    [
        (BrakeCommand((100.0, 200.0, 300.0, 400.0)), "torque", None),
        (BrakeCommand(tuple(np.array([0.0, 1.0, 2.0, 4000.0]))), "torque", None),  # numpy floats, the limit itself
        (BrakeCommand((100.0, 200.0, 300.0, 400.0), (0, 1, 2, 0)), "valve", None),
        (BrakeCommand((0.0,) * 4, tuple(np.array([0, 1, 2, 1]))), "valve", None),
        (None, "torque", g.NOT_A_COMMAND),
        ((1.0, 2.0, 3.0, 4.0), "torque", g.NOT_A_COMMAND),
        (BrakeCommand((1.0, 2.0, 3.0)), "torque", g.NOT_A_COMMAND),
        (BrakeCommand(("1", 2.0, 3.0, 4.0)), "torque", g.NOT_A_COMMAND),
        (BrakeCommand((math.nan, 2.0, 3.0, 4.0)), "torque", g.NOT_FINITE),
        (BrakeCommand((1.0, math.inf, 3.0, 4.0)), "torque", g.NOT_FINITE),
        (BrakeCommand((1.0, 2.0, -0.5, 4.0)), "torque", g.NEGATIVE),
        (BrakeCommand((1.0, 2.0, 3.0, 4000.5)), "torque", g.ABOVE_LIMIT),
        (BrakeCommand((0.0,) * 4), "valve", g.NOT_A_COMMAND),  # no valve modes
        (BrakeCommand((0.0,) * 4, (0, 1, 3, 0)), "valve", g.BAD_VALVE_MODE),
        (BrakeCommand((0.0,) * 4, (0, 1.0, 2, 0)), "valve", g.BAD_VALVE_MODE),
        (BrakeCommand((0.0,) * 4, (0, True, 2, 0)), "valve", g.BAD_VALVE_MODE),
    ],
)
def test_the_guard_names_what_may_not_be_sent(command, output: str, cause: str | None) -> None:
    assert refusal(command, output, TORQUE_LIMIT_NM) == cause
    assert TORQUE_LIMIT_NM == 4000.0  # the contract's range


def test_offline_a_law_that_raises_ends_the_stop_naming_it(capsys) -> None:
    with pytest.raises(ControllerError, match=r"^RaisesAt100\.step at t = 0\.099 s raised ZeroDivisionError: a user"):
        simulate(scenario("high_mu"), RunConfig(controller=RAISES_AT_100))
    assert main(["simulate", "--controller", RAISES_AT_100]) == 1
    err = capsys.readouterr().err.strip()
    line = "abs-hil simulate: RaisesAt100.step at t = 0.099 s raised ZeroDivisionError: a user's bug"
    assert err.splitlines() == [line]


def test_offline_a_command_that_may_not_be_sent_is_never_applied() -> None:
    """From its 50th cycle on every command is refused: the driver brakes (the wheels lock, as
    the plant's fallback would have them), each refusal counted."""
    summary = simulate(scenario("low_mu"), RunConfig(controller=NAN_FROM_50)).summary()
    cycles = round(summary["sim_s"] / summary["control_period_s"])
    assert set(summary["commands_refused"]) == {g.NOT_FINITE}
    assert cycles - 52 <= summary["commands_refused"][g.NOT_FINITE] <= cycles - 48
    assert summary["reached_exit"] and summary["wheel_lock"]
    assert not any(math.isnan(v) for v in (summary["bd_m"], summary["iaca_nm"]))


def test_over_the_bus_the_service_withholds_lights_the_lamp_and_serves_the_next_run() -> None:
    with Ecu() as ecu:
        ecu.service.controller = RaisesAt100(ecu.service.controller.config)
        for run in range(2):
            ecu.start()
            answered = 0
            for step in range(150):
                ecu.cycle(step)
                answered += sum(d.name == "BrakeTorqueCommand" for d in ecu.sent())
            assert answered == 99, run  # 99 answered, then nothing for the rest of the run
            status = ecu.status()
            assert status["WarningLamp"] == 1 and status["ControllerState"] == 0  # passive, lamp lit
            ecu.run_control("stop")
        s = ecu.service.summary()
        assert s["user_code_errors"] == {"step": 2} and s["commands_refused"] == {}
        ecu.service.controller = SMC_NDOB(ecu.service.controller.config)  # a law that works: all answered
        ecu.start()
        for step in range(150):
            ecu.cycle(step)
        assert sum(d.name == "BrakeTorqueCommand" for d in ecu.sent()) == 150  # every cycle answered again


def test_over_the_bus_a_refused_command_is_never_encoded_and_counted() -> None:
    with Ecu() as ecu:
        ecu.service.controller = NanFrom50(ecu.service.controller.config)
        ecu.start()
        sent = 0
        for step in range(80):
            ecu.cycle(step)
            sent += sum(d.name == "BrakeTorqueCommand" for d in ecu.sent())
        assert sent == 49 and ecu.service.summary()["commands_refused"] == {g.NOT_FINITE: 31}


def test_a_law_that_raises_in_a_lockstep_stop_leaves_the_plant_to_the_driver() -> None:
    """The whole loop: the plant waits out each unanswered cycle and brakes on the driver's
    torque; the stop ends at its exit speed and the service counted the one error."""
    plant = PlantNodeConfig(rate_hz=200.0, lockstep_timeout_s=0.005)
    service = dataclasses.replace(service_cfg("low_mu"), algo=RAISES_AT_100)
    outcome = run_in_process(scenario("low_mu"), service, plant, threading.Event())
    summary = outcome.summary
    assert summary["controller_node"]["user_code_errors"] == {"step": 1}
    assert summary["reached_exit"] and summary["plant"]["missing_commands"] > 0
