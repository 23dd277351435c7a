"""The tire against eq. 2 and eq. 38 (closed forms)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from abs_hil.core.tire import (
    pacejka_coefficients,
    peak_force_x,
    peak_slip,
    reference_slip_eq38,
    tire_force_x,
    tire_force_x_and_slope,
    tire_force_y,
)


def eq2_by_hand(slip: float, fz: float) -> float:
    """Eq. 2 written out independently of the module: D sin(C atan(B Phi)), E = 0.1."""
    b = 22 + (fz - 1940) / 430
    c = 1.35 - (fz - 1940) / 16125
    d = 1750 + (fz - 1940) / 0.956
    phi = 0.9 * slip + 0.1 / b * math.atan(b * slip)
    return d * math.sin(c * math.atan(b * phi))


@pytest.mark.parametrize("fz", [1500.0, 1940.0, 2100.0, 2700.0, 3500.0, 4000.0])
@pytest.mark.parametrize("slip", [0.01, 0.05, 0.1123, 0.2, 0.5, 1.0])
def test_eq2_at_sample_points(slip: float, fz: float) -> None:
    assert tire_force_x(slip, fz) == pytest.approx(eq2_by_hand(slip, fz), rel=1e-12)
    assert tire_force_x(-slip, fz) == pytest.approx(-eq2_by_hand(slip, fz), rel=1e-12)


def test_coefficients_at_base_load() -> None:
    assert pacejka_coefficients(1940.0) == (22.0, 1.35, 1750.0)


@given(st.floats(-1.0, 1.0), st.floats(1000.0, 5000.0), st.floats(0.05, 1.2))
def test_odd_in_slip_and_scaled_by_mu(slip: float, fz: float, mu: float) -> None:
    assert tire_force_x(-slip, fz, mu) == pytest.approx(-tire_force_x(slip, fz, mu), abs=1e-9)
    assert tire_force_x(slip, fz, mu) == pytest.approx(mu * tire_force_x(slip, fz), rel=1e-12, abs=1e-9)
    assert abs(tire_force_x(slip, fz, mu)) <= peak_force_x(fz, mu) + 1e-9


@given(st.floats(-1.0, 1.0), st.floats(1000.0, 5000.0))
def test_slope_is_the_derivative(slip: float, fz: float) -> None:
    h = 1e-6
    numeric = (tire_force_x(slip + h, fz) - tire_force_x(slip - h, fz)) / (2 * h)
    force, slope = tire_force_x_and_slope(slip, pacejka_coefficients(fz))
    assert force == pytest.approx(tire_force_x(slip, fz))
    assert slope == pytest.approx(numeric, rel=1e-5, abs=1e-3)


@pytest.mark.parametrize("fz", np.linspace(1500.0, 4000.0, 26))
def test_peak_slip_is_the_argmax_and_matches_eq38(fz: float) -> None:
    star = peak_slip(fz)
    grid = np.linspace(0.0, 1.0, 200001)
    brute = grid[np.argmax([eq2_by_hand(s, fz) for s in grid])]
    assert star == pytest.approx(brute, abs=1e-5)
    assert tire_force_x(star, fz) == pytest.approx(peak_force_x(fz), rel=1e-12)
    assert abs(star - reference_slip_eq38(fz)) < 0.002


def test_spec_notes_argmax_values() -> None:
    assert peak_slip(2100.0) == pytest.approx(0.1120, abs=5e-5)
    assert peak_slip(3500.0) == pytest.approx(0.1265, abs=5e-5)


def test_lateral_force_signs_and_friction_ellipse() -> None:
    c = pacejka_coefficients(2700.0)
    assert tire_force_y(0.05, 2700.0, c, 1.0, 0.0) > 0.0
    assert tire_force_y(-0.05, 2700.0, c, 1.0, 0.0) == pytest.approx(-tire_force_y(0.05, 2700.0, c, 1.0, 0.0))
    full_braking = tire_force_y(0.05, 2700.0, c, 1.0, -peak_force_x(2700.0))
    assert full_braking == pytest.approx(0.0, abs=1e-9)
    assert tire_force_y(0.0, 2700.0, c, 1.0, 0.0) == 0.0
