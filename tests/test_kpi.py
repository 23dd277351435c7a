"""KPIs (eq. 35-37) on series with known integrals."""

from __future__ import annotations

import numpy as np
import pytest

from abs_hil.core.kpi import braking_distance, compute_kpis, exit_time, integral_absolute_control_action


def test_braking_distance_of_a_constant_deceleration() -> None:
    t = np.linspace(0.0, 5.0, 5001)
    v = 30.0 - 6.0 * t
    assert exit_time(t, v, 3.0)[0] == pytest.approx(4.5)
    assert braking_distance(t, v, 3.0) == pytest.approx((30.0**2 - 3.0**2) / 12.0, rel=1e-12)


def test_iaca_is_the_total_variation() -> None:
    t = np.arange(6) * 0.1
    tb = np.array([[0, 0, 0, 0], [100, 0, 0, 0], [50, 0, 0, 0], [150, 10, 0, 0], [150, 0, 0, 0], [0, 0, 0, 0.0]])
    assert integral_absolute_control_action(t, tb, t_end=0.4) == pytest.approx(100 + 50 + 100 + 10 + 10)


def test_ise_lock_flag_and_window() -> None:
    t = np.linspace(0.0, 2.0, 2001)
    v = 20.0 - 10.0 * t  # reaches 5 m/s at 1.5 s
    slip_ref = np.full((t.size, 4), -0.1)
    slip = slip_ref.copy()
    slip[:, 0] -= 0.1  # FL 0.1 off all the time
    slip[t > 1.6, 1] = -1.0  # FR locks only below the exit speed
    k = compute_kpis(t, v, slip, slip_ref, np.zeros((t.size, 4)), v_exit=5.0)
    assert k.ise_per_wheel[0] == pytest.approx(0.01 * 1.5, rel=1e-9)
    assert k.ise_per_wheel[1:] == (0.0, 0.0, 0.0)
    assert k.ise == pytest.approx(k.ise_per_wheel[0])
    assert not k.wheel_lock
    slip[(t > 0.5) & (t < 0.6), 2] = -0.95
    assert compute_kpis(t, v, slip, slip_ref, np.zeros((t.size, 4)), v_exit=5.0).wheel_lock


def test_series_that_never_reaches_exit() -> None:
    t = np.linspace(0.0, 1.0, 11)
    v = np.full(11, 10.0)
    k = compute_kpis(t, v, np.zeros((11, 4)), np.zeros((11, 4)), np.zeros((11, 4)), v_exit=1.0)
    assert not k.reached_exit
    assert k.bd_m == pytest.approx(10.0)


def test_offline_bd_matches_the_plants_own_distance() -> None:
    from conftest import run

    r = run("high_mu", "smc-ndob")
    s = r.series
    t_end, _, _ = exit_time(s["t"], s["speed"], r.scenario.exit_speed_mps)
    x_end = np.interp(t_end, s["t"], s["x"])
    assert r.kpis.bd_m == pytest.approx(x_end, rel=1e-4)
