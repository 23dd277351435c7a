"""The plant's sensors and the road's grade: closed forms, repeatability, and a scenario's
``sensors:`` and ``faults:`` sections checked on load."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from test_cli import abs_hil

from conftest import scenario
from plant_emulator import vehicle
from plant_emulator.bounds import bd_min
from plant_emulator.plant import Plant
from plant_emulator.scenario import ScenarioError, load_scenario
from plant_emulator.sensors import KMH, SensorFault, SensorParams, Sensors, WheelSpeedSensorParams
from plant_emulator.vehicle import GRAVITY, VehicleParams

R_EFF = 0.353


def readings(params: SensorParams, omega_of_t, n: int = 400, period: float = 0.001, force=(0.0, 0.0)) -> np.ndarray:
    """The four wheel readings of n cycles for a true wheel speed omega_of_t(t)."""
    s = Sensors(params, R_EFF, (omega_of_t(0.0),) * 4)
    return np.array([s.read(k * period, (omega_of_t(k * period),) * 4, force, 0.0, period).omega for k in range(n)])


def test_ideal_sampling_reads_the_wheel_and_nothing_below_the_minimum_speed() -> None:
    out = readings(SensorParams(), lambda t: max(50.0 - 100.0 * t, 0.0), n=600)
    true = np.array([max(50.0 - 100.0 * k * 0.001, 0.0) for k in range(600)])
    min_omega = 0.5 * KMH / R_EFF
    moving = true >= min_omega
    assert np.allclose(out[moving, 0], true[moving], rtol=1e-12, atol=0.0) and (out[~moving] == 0.0).all()


def test_a_tone_wheel_at_constant_speed_reads_it_within_the_pitch_error() -> None:
    """Edges of a perfect tone wheel at a steady 80 rad/s are 2 pi / (48 x 80) = 1.64 ms apart;
    the reading is the angle between edges over their captured times: exact but for the 1 us
    timer. With a 0.1 % pitch error per edge, readings scatter by about sqrt(2) x 0.1 %."""
    perfect = WheelSpeedSensorParams(teeth=48, pitch_error=0.0)
    out = readings(SensorParams(wheel_speed=perfect), lambda t: 80.0)
    assert np.abs(out - 80.0).max() <= 80.0 * 1e-6 / 1.64e-3 + 1e-9  # one timer tick over an interval
    rough = WheelSpeedSensorParams(teeth=48, pitch_error=0.001)
    spread = np.std(readings(SensorParams(wheel_speed=rough), lambda t: 80.0, n=2000)[100:] / 80.0 - 1.0)
    assert 0.0005 < spread < 0.003


def test_a_tone_wheel_reading_falls_as_edges_thin_out_and_stops_below_its_minimum_speed() -> None:
    """A wheel stopping from 5 rad/s: once no edge comes, the reading is at most one pitch over
    the time since the last edge, and 0 once that is longer than a pitch at the minimum speed."""
    w = WheelSpeedSensorParams(teeth=48, pitch_error=0.0, min_speed_kmh=1.0)
    out = readings(SensorParams(wheel_speed=w), lambda t: 5.0 if t < 0.1 else 0.0, n=600)
    pitch, min_omega = 2.0 * math.pi / 48, 1.0 * KMH / R_EFF
    after = out[101:, 0]
    assert (np.diff(after) <= 1e-12).all()  # falls, never rises
    assert after[-1] == 0.0 and (after > 0.0).sum() * 0.001 <= pitch / min_omega + 0.002


def test_a_smaller_tyre_turns_faster_to_the_sensor() -> None:
    w = WheelSpeedSensorParams(tyre_radius_error=(0.0, 0.0, 0.0, -0.05))
    out = readings(SensorParams(wheel_speed=w), lambda t: 60.0, n=10)
    assert out[-1, 0] == 60.0 and out[-1, 3] == pytest.approx(60.0 / 0.95)


def test_the_accelerometer_reads_bias_then_lags_the_specific_force() -> None:
    """A step of the specific force from 0 to -9 m/s^2: the reading settles through a first
    order lag of 10 ms around the step plus the bias (noise off)."""
    p = dataclasses.replace(SensorParams().inertial, accel_noise_mps2=0.0, yaw_rate_noise_rad_s=0.0)
    s = Sensors(SensorParams(inertial=p), R_EFF, (50.0,) * 4)
    s.read(0.0, (50.0,) * 4, (0.0, 0.0), 0.0, 0.001)
    out = [s.read(k * 0.001, (50.0,) * 4, (-9.0, 0.0), 0.0, 0.001).accel[0] for k in range(1, 101)]
    bias = p.accel_bias_mps2[0]
    expected = [bias - 9.0 * (1.0 - math.exp(-k * 0.001 / p.filter_lag_s)) for k in range(1, 101)]
    assert out == pytest.approx(expected, abs=1e-9)


def test_sensor_faults_act_from_their_time() -> None:
    faults = (
        SensorFault(0.05, "FL", "dropout"),
        SensorFault(0.05, "FR", "stuck"),
        SensorFault(0.05, "RL", "noisy", 5.0),
    )
    out = readings(SensorParams(faults=faults), lambda t: 60.0 - 50.0 * t, n=100)
    assert (out[50:, 0] == 0.0).all() and (out[:50, 0] > 0.0).all()
    assert (out[50:, 1] == out[50, 1]).all()
    assert np.std(out[50:, 2] - out[50:, 3]) > 2.0 and np.std(out[:50, 2] - out[:50, 3]) == 0.0


def test_a_run_repeats_bit_for_bit_and_the_seed_changes_it() -> None:
    w = WheelSpeedSensorParams(teeth=48, noise_rad_s=0.1)

    def stop(seed: int) -> np.ndarray:
        sc = dataclasses.replace(scenario("high_mu"), sensors=SensorParams(seed=seed, wheel_speed=w))
        plant = Plant(sc)
        rows = []
        for _ in range(300):
            out = plant.outputs()
            r = plant.read_sensors(out, 0.001)
            rows.append((*r.omega, *r.accel, r.yaw_rate))
            plant.command((1000.0,) * 4)
            plant.advance(0.001)
        return np.array(rows)

    assert np.array_equal(stop(3), stop(3)) and not np.array_equal(stop(3), stop(4))


def test_a_coasting_car_on_a_grade_follows_the_closed_form() -> None:
    """No brakes, no rolling resistance, no drag, 8 % downhill: m_eff dv/dt = m g sin(theta),
    with m_eff = m + 4 J / r^2 (the wheels spin up too); the accelerometer reads 0 (nothing
    but gravity acts, and it measures no gravity) less the wheels' share."""
    p = VehicleParams(rolling_resistance=0.0, drag_area_m2=0.0)
    grade, v0, t_end, h = -0.08, 20.0, 2.0, 0.0005
    state = vehicle.initial_state(p, v0, grade)
    for _ in range(round(t_end / h)):
        state = vehicle.step(state, p, (0.0,) * 4, (1.0,) * 4, grade, 0.0, h)
    m_eff = p.mass_kg + 4.0 * p.wheel_inertia_kgm2 / p.r_eff_m**2
    expected = v0 + p.mass_kg * GRAVITY * math.sin(math.atan(-grade)) / m_eff * t_end
    assert state.vx == pytest.approx(expected, rel=1e-3)
    assert abs(state.ax) < 0.2  # the specific force: only the small tyre force that spins the wheels


def test_the_grade_moves_the_bound_and_halving_the_step_moves_the_stop_by_under_a_tenth_percent() -> None:
    down, flat = scenario("downhill_low_mu"), dataclasses.replace(scenario("downhill_low_mu"))
    flat = dataclasses.replace(flat, road=dataclasses.replace(flat.road, grade_profile=((0.0, 0.0),)))
    assert bd_min(down) > 1.3 * bd_min(flat)  # 0.78 m/s^2 of 2.9 pushes the car on
    from abs_hil.nodes.loop import RunConfig, simulate

    coarse = simulate(down, RunConfig(truth_inputs=True)).kpis.bd_m
    fine = simulate(down, RunConfig(truth_inputs=True, plant_step_s=0.00025)).kpis.bd_m
    assert abs(fine - coarse) / fine < 0.001


BAD_SECTIONS = {
    "sensors: {wheel_speed: {teeth: 4.5}}": "sensors.wheel_speed.teeth",
    "sensors: {wheel_speed: {tyre_radius_error: [0, 0, 0]}}": "sensors.wheel_speed.tyre_radius_error",
    "sensors: {wheel_speed: {tyre_radius_error: [0, 0, 0, 0.3]}}": "sensors.wheel_speed.tyre_radius_error[3]",
    "sensors: {inertial: {accel_bias_mps2: 0.1}}": "sensors.inertial.accel_bias_mps2",
    "sensors: {inertial: {filter_lag_s: -1}}": "sensors.inertial.filter_lag_s",
    "sensors: {gyro: {}}": "sensors.gyro",
    "faults: {t_s: 1}": "faults",
    "faults: [{t_s: 1, sensor: XX, kind: dropout}]": "faults[0].sensor",
    "faults: [{t_s: 1, sensor: FL, kind: bias_step}]": "faults[0].kind",
    "faults: [{sensor: FL, kind: dropout}]": "faults[0].t_s",
    "faults: [{t_s: 1, sensor: FR, kind: noisy, size: -2}]": "faults[0].size",
}


@pytest.mark.parametrize("section", list(BAD_SECTIONS))
def test_a_malformed_sensors_or_faults_section_is_one_line_naming_the_key(section: str, tmp_path: Path) -> None:
    path = tmp_path / "bad.yaml"
    text = Path("plant_emulator/scenarios/high_mu.yaml").read_text(encoding="utf-8")
    path.write_text(text + section + "\n", encoding="utf-8")
    with pytest.raises(ScenarioError) as exc:
        load_scenario(str(path))
    assert f": {BAD_SECTIONS[section]}: " in str(exc.value) and "\n" not in str(exc.value)
    p = abs_hil("simulate", "--scenario", str(path))
    assert p.returncode == 2 and p.stderr.count("\n") == 1 and BAD_SECTIONS[section] in p.stderr
