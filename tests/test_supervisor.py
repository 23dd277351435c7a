"""The safety supervisor: each check tripped by a hand-made case, left alone by a sound ABS
cycle, and a broken law inside the offline loop handed back to the driver."""

from __future__ import annotations

import itertools

import pytest

from abs_hil.contract.messages import VehicleEstimate
from abs_hil.controllers import BrakeCommand, Controller, Measurement
from abs_hil.controllers import supervisor as sv
from abs_hil.nodes.loop import RunConfig, simulate
from conftest import run, scenario

PERIOD_S, R_EFF_M = 0.001, 0.353
DRIVER = (2500.0, 2500.0, 1500.0, 1500.0)


def omega_at(speed_mps: float, slip: float = 0.0) -> tuple[float, ...]:
    return ((1.0 - slip) * speed_mps / R_EFF_M,) * 4


def drive(
    check: sv.Supervisor,
    seconds: float,
    torque: tuple[float, ...],
    *,
    v_est: float = 30.0,
    slip: float = 0.0,
    accel_x: float = 0.0,
    decel_mps2: float = 0.0,
    inertial_ok: bool = True,
    t0: float = 0.0,
) -> list[tuple[tuple[float, ...] | None, bool]]:
    """``seconds`` of cycles on a hand-made car; the supervisor's answer to each."""
    out = []
    for k in range(round(seconds / PERIOD_S)):
        t = t0 + k * PERIOD_S
        speed = v_est - decel_mps2 * (t - t0)
        out.append(check.check(t, omega_at(speed, slip), accel_x, inertial_ok, speed, DRIVER, torque))
    return out


def fresh(torque_output: bool = True) -> sv.Supervisor:
    return sv.Supervisor(PERIOD_S, R_EFF_M, torque_output)


def test_a_wheel_held_back_while_rolling_free_is_given_its_braking_back() -> None:
    s = fresh()
    law = (0.0, 2500.0, 1500.0, 1500.0)  # FL held at 0, rolling free; the car decelerates
    answers = drive(s, 0.4, law, accel_x=-8.0, decel_mps2=8.0)
    first = next(k for k, (given, _) in enumerate(answers) if given is not None)
    assert first * PERIOD_S == pytest.approx(sv.GIVE_BACK_S, abs=2 * PERIOD_S)
    given = [g[0] for g, _ in answers[first:]]
    steps = [b - a for a, b in itertools.pairwise(given)]
    assert steps and all(d == pytest.approx(sv.GIVE_BACK_RATE_NM_PER_S * PERIOD_S) for d in steps)
    assert all(g[1:] == law[1:] for g, _ in answers[first:])  # the other wheels are the law's
    assert not any(base for _, base in answers)
    assert s.summary()["give_backs"] == 1 and s.summary()["reason"] is None


def test_a_law_answering_in_integers_is_given_back_in_full_steps() -> None:
    """At 3 kHz the ramp steps 1.67 N m a cycle: a law's integer torques must not round them."""
    answers = []
    for law in ((0.0, 2500.0, 1500.0, 1500.0), (0, 2500, 1500, 1500)):
        s = sv.Supervisor(1.0 / 3000.0, R_EFF_M, True)
        answers.append([s.check(k / 3000.0, omega_at(30.0), -8.0, True, 30.0, DRIVER, law) for k in range(900)])
    assert answers[0] == answers[1]
    assert answers[0][-1][0] is not None and answers[0][-1][0][0] % 1.0 != 0.0


def test_the_summary_states_its_times_to_a_tenth_of_a_millisecond() -> None:
    s = sv.Supervisor(1.0 / 3000.0, R_EFF_M, True)
    law = (0.0, 2500.0, 1500.0, 1500.0)
    for k in range(1201):  # 0.4 s: given back after 0.25 s
        s.check(k / 3000.0, omega_at(30.0), -8.0 if k < 900 else 0.0, True, 30.0, DRIVER, law)
    given_s = s._memory[sv.MEMORY.given_s]
    assert s.summary()["given_back_wheel_s"] == round(float(given_s), 4) != round(float(given_s), 5)
    s2 = sv.Supervisor(1.0 / 3000.0, R_EFF_M, True)
    for k in range(3000):
        s2.check(k / 3000.0, omega_at(30.0, 0.2), 0.0, True, 30.0, DRIVER, (0.0,) * 4)
    tripped = s2._memory[sv.MEMORY.tripped_t]
    assert s2.summary()["base_braking_at_s"] == round(float(tripped), 4) != round(float(tripped), 5)


def test_the_give_back_ends_when_the_wheel_nears_its_peak() -> None:
    s = fresh()
    law = (0.0, 2500.0, 1500.0, 1500.0)
    drive(s, 0.3, law, accel_x=-8.0)
    assert drive(s, 0.01, law, accel_x=-8.0, t0=0.3)[-1][0] is not None
    # the wheel slips 6 %: the law has it again, and a slipping wheel is not given back
    answers = drive(s, 0.5, law, accel_x=-8.0, slip=0.06, t0=0.31)
    assert all(given is None for given, _ in answers)


def test_a_wheel_in_its_abs_cycle_is_the_laws() -> None:
    """Slip near the tyre's peak while the car decelerates: what a sound ABS does, untouched."""
    s = fresh()
    answers = drive(s, 2.0, (900.0, 900.0, 600.0, 600.0), slip=0.10, accel_x=-9.0, decel_mps2=9.0)
    assert all(given is None and not base for given, base in answers)
    assert s.summary() == {"give_backs": 0, "given_back_wheel_s": 0.0, "base_braking_at_s": None, "reason": None}


def test_no_deceleration_while_the_driver_brakes_hands_the_brakes_back() -> None:
    s = fresh()
    answers = drive(s, 1.0, (0.0,) * 4, slip=0.2)  # every wheel released, nothing decelerates
    tripped = next(k for k, (_, base) in enumerate(answers) if base)
    assert tripped * PERIOD_S == pytest.approx(sv.NO_DECEL_S, abs=2 * PERIOD_S)
    assert all(base for _, base in answers[tripped:])  # latched for the stop
    assert s.summary()["reason"] == sv.REASONS[1]
    s.reset()
    assert not s.base_braking


@pytest.mark.parametrize("source", ["accelerometer", "wheels"])
def test_measured_deceleration_keeps_the_law_in_charge(source: str) -> None:
    s = fresh()
    if source == "accelerometer":  # a believed accelerometer reading the road's braking
        answers = drive(s, 1.5, (0.0,) * 4, slip=0.2, accel_x=-2.0)
    else:  # the inertial sensor faulty: the wheels show the car slowing
        answers = drive(s, 1.5, (0.0,) * 4, slip=0.2, inertial_ok=False, decel_mps2=2.0)
    assert not any(base for _, base in answers)


def test_an_unbelieved_accelerometer_does_not_vouch_for_braking() -> None:
    s = fresh()
    answers = drive(s, 1.0, (0.0,) * 4, slip=0.2, accel_x=-9.0, inertial_ok=False)
    assert any(base for _, base in answers) and s.summary()["reason"] == sv.REASONS[1]


def test_an_estimate_no_wheel_and_no_accelerometer_confirms_hands_the_brakes_back() -> None:
    """The accelerometer says the car slows at 4 m/s^2, yet the estimate stays put and every
    wheel rolls 40 % below it while the ECU releases them: the estimate releases the brakes."""
    s = fresh()
    answers = drive(s, 1.0, (100.0,) * 4, slip=0.4, accel_x=-4.0)
    tripped = next(k for k, (_, base) in enumerate(answers) if base)
    assert tripped * PERIOD_S == pytest.approx(sv.IMPLAUSIBLE_S, abs=2 * PERIOD_S)
    assert s.summary()["reason"] == sv.REASONS[2]


def test_deep_slip_under_an_estimate_the_accelerometer_confirms_is_not_implausible() -> None:
    """Every wheel 40 % below an estimate that falls as the accelerometer says: the wheels
    slip (a law that fails to release them brakes like locked wheels), the estimate is right."""
    s = fresh()
    answers = drive(s, 1.5, (100.0,) * 4, slip=0.4, accel_x=-4.0, decel_mps2=4.0)
    assert not any(base for _, base in answers)


def test_a_wheel_held_back_for_its_axle_partner_is_not_given_back() -> None:
    """Split mu: the high-mu front wheel held to its low-mu partner's torque (the yaw moment
    limitation), the partner near its peak: held for the car's stability, not given back."""
    s = fresh()
    law = (800.0, 300.0, 600.0, 600.0)
    for k in range(600):
        t = k * PERIOD_S
        omega = (30.0 / R_EFF_M, 0.88 * 30.0 / R_EFF_M, 0.9 * 30.0 / R_EFF_M, 0.9 * 30.0 / R_EFF_M)
        given, base = s.check(t, omega, -6.0, True, 30.0, DRIVER, law)
        assert given is None and not base


def test_a_standing_car_or_the_drivers_own_torque_is_not_judged() -> None:
    s = fresh()
    assert not any(base for _, base in drive(s, 1.0, (0.0,) * 4, v_est=2.0, slip=0.2))  # below 3 m/s
    assert all(given is None and not base for given, base in drive(s, 1.0, DRIVER, slip=0.0))


def test_a_valve_command_is_not_given_back() -> None:
    s = fresh(torque_output=False)
    answers = drive(s, 0.6, (0.0, 2500.0, 1500.0, 1500.0), accel_x=-8.0, decel_mps2=8.0)
    assert all(given is None for given, _ in answers)


class NeverBrakes(Controller):
    """A broken law: it takes all braking away, always."""

    name = "never-brakes"

    def control(self, m: Measurement, estimate: VehicleEstimate, caps: tuple[float, ...]) -> BrakeCommand:
        return BrakeCommand((0.0,) * 4)


class Timid(Controller):
    """A law that asks a fifth of the driver's torque: the wheels roll free the whole stop."""

    name = "timid"

    def control(self, m: Measurement, estimate: VehicleEstimate, caps: tuple[float, ...]) -> BrakeCommand:
        return BrakeCommand(tuple(0.2 * d for d in m.driver_torque))  # type: ignore[arg-type]


def test_a_wheel_given_back_again_and_again_hands_the_car_to_the_driver() -> None:
    s = fresh()
    law = (0.0, 2500.0, 1500.0, 1500.0)
    t = 0.0
    for _ in range(sv.GIVE_BACK_LIMIT):  # given back, nears its peak, released by the law again
        drive(s, sv.GIVE_BACK_S + 0.01, law, accel_x=-8.0, t0=t)
        drive(s, 0.01, law, accel_x=-8.0, slip=0.06, t0=t + sv.GIVE_BACK_S + 0.01)
        t += sv.GIVE_BACK_S + 0.02
        assert not s.base_braking
    answers = drive(s, sv.GIVE_BACK_S + 0.01, law, accel_x=-8.0, t0=t)
    assert answers[-1][1] and s.summary()["reason"] == sv.REASONS[3]
    assert s.summary()["give_backs"] == sv.GIVE_BACK_LIMIT


@pytest.mark.parametrize("law", [NeverBrakes, Timid])
@pytest.mark.parametrize("actuator", ["ideal", "lag"])
def test_a_broken_law_is_handed_back_to_the_driver(law: type[Controller], actuator: str) -> None:
    """The stop is reached, and it costs no more than locked wheels plus the distance the
    car covers at its initial speed until the supervisor hands the brakes back."""
    r = simulate(scenario("high_mu"), RunConfig(controller=f"{__file__}:{law.__name__}", actuator=actuator))
    locked = run("high_mu", "none", actuator)
    sup = r.summary()["supervisor"]
    assert r.kpis.reached_exit and sup["reason"] is not None, sup
    assert sup["base_braking_at_s"] <= 2.0
    v0 = scenario("high_mu").initial_speed_mps
    assert r.kpis.bd_m <= locked.kpis.bd_m + v0 * sup["base_braking_at_s"]
    print(law.name, actuator, r.kpis.bd_m, locked.kpis.bd_m, sup)


def test_the_builtin_laws_need_no_intervention_on_the_papers_stops() -> None:
    for name in ("high_mu", "low_mu"):
        for controller in ("smc", "smc-ndob", "rule-based"):
            sup = run(name, controller).summary()["supervisor"]
            assert sup["give_backs"] == 0 and sup["reason"] is None, (name, controller, sup)
