"""Wheel loads: the static split of the weight plus longitudinal and lateral load transfer,
written once for the plant (its true vehicle) and the controller's estimator (its nominal
vehicle data) alike."""

from __future__ import annotations

from abs_hil.core.compiled import compiled

GRAVITY = 9.81  # [m/s^2]


@compiled
def transferred_wheel_loads(
    mass_kg: float,
    cg_height_m: float,
    lf_m: float,
    lr_m: float,
    tw_m: float,
    roll_share_front: float,
    fz_min_n: float,
    g_normal_mps2: float,
    ax_mps2: float,
    ay_mps2: float,
) -> tuple[float, float, float, float]:
    """Fz of FL, FR, RL, RR [N]: the weight's normal part (``g_normal``) split by the CG's
    position, plus the load the specific forces ax, ay transfer through the CG height (the
    lateral share split between the axles by ``roll_share_front``); at least ``fz_min_n``."""
    ell = lf_m + lr_m
    front = mass_kg * (g_normal_mps2 * lr_m - ax_mps2 * cg_height_m) / (2.0 * ell)
    rear = mass_kg * (g_normal_mps2 * lf_m + ax_mps2 * cg_height_m) / (2.0 * ell)
    lateral = mass_kg * ay_mps2 * cg_height_m / (2.0 * tw_m)
    df, dr = lateral * roll_share_front, lateral * (1.0 - roll_share_front)
    lo = fz_min_n
    return max(front - df, lo), max(front + df, lo), max(rear - dr, lo), max(rear + dr, lo)
