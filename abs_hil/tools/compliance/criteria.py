"""The regulations' own arithmetic, each formula once, on plain numbers and arrays.

UN R13-H Annex 6 Appendix 2 (adhesion utilisation) and Appendix 3 (split adhesion), and
FMVSS 135's stopping-distance limits. Speeds in km/h where the regulation states them so.
"""

from __future__ import annotations

import numpy as np

from abs_hil.core.kpi import exit_time

#: R13-H's braking rate from 40 to 20 km/h: z = 0.566 / t (Annex 6, App. 2, 1.2.3).
K_TEST_CONSTANT = 0.566
K_TEST_SPEEDS_KMH = (40.0, 20.0)
#: R13-H's braking rate from 45 to 15 km/h: z = 0.849 / t (App. 2, 1.3; App. 3 for z_MALS).
Z_AL_CONSTANT = 0.849
Z_AL_SPEEDS_KMH = (45.0, 15.0)
#: Rolling resistance of the unbraked axle in the k test, of its static load (App. 2, 1.2.4).
ROLLING_RESISTANCE = {"driven": 0.015, "non-driven": 0.010}
#: Below this speed a locked wheel is allowed (R13-H Annex 6, 5.3.1; FMVSS 135 S7.5.2, S7.8.2).
LOCK_ALLOWED_BELOW_KMH = 15.0
#: The longest lock FMVSS 135 allows above 15 km/h [s]; R13-H's "brief periods" read the same.
MAX_LOCK_S = 0.1
#: A modulation: the brake torque falls this share of the driver's demand below its last peak
#: (and rises as much again before the next one counts).
MODULATION_SHARE = 0.1
#: "With full cycling of the anti-lock braking system" (App. 2, 1.3), our test: on every
#: directly controlled wheel the ABS held the torque at most this share of the driver's demand ...
ABS_CONTROL_BELOW = 0.9
#: ... for at least this share of the z_AL window (a cycling ABS modulates the torque, a
#: continuous one holds it below the demand; a brake that follows the demand does neither).
ABS_CONTROL_SHARE = 0.8


def crossing_time(t: np.ndarray, speed_kmh: np.ndarray, v_kmh: float) -> float | None:
    """When the speed first falls to ``v_kmh`` (linearly interpolated, as a stop's end is); None
    if it never does, or if it started below it."""
    if speed_kmh[0] < v_kmh:
        return None
    t_cross, _, reached = exit_time(t, speed_kmh, v_kmh)
    return t_cross if reached else None


def time_between(t: np.ndarray, speed_kmh: np.ndarray, v_from_kmh: float, v_to_kmh: float) -> float | None:
    """The time [s] the speed takes to fall from ``v_from_kmh`` to ``v_to_kmh`` (None: it did not)."""
    start, end = crossing_time(t, speed_kmh, v_from_kmh), crossing_time(t, speed_kmh, v_to_kmh)
    return None if start is None or end is None else end - start


def modulations(torque_nm: np.ndarray, demand_nm: float) -> int:
    """How many times one wheel's brake torque was released and reapplied: falls of at least
    ``MODULATION_SHARE`` of the driver's demand below the running peak, each counted once the
    torque has risen as much above the trough since the last (a hysteresis count of ABS
    cycles; 0 for a torque that follows the demand)."""
    step = MODULATION_SHARE * demand_nm
    if step <= 0.0 or torque_nm.size == 0:
        return 0
    count, peak, trough, falling = 0, float(torque_nm[0]), float(torque_nm[0]), False
    for x in torque_nm.tolist():
        if falling:
            trough = min(trough, x)
            if x >= trough + step:
                falling, peak = False, x
        else:
            peak = max(peak, x)
            if x <= peak - step:
                falling, trough, count = True, x, count + 1
    return count


def abs_control_share(torque_nm: np.ndarray, demand_nm: float) -> float:
    """The share of samples in which one wheel's brake torque was at most ``ABS_CONTROL_BELOW``
    of the driver's demand: the ABS, not the driver, set it."""
    if torque_nm.size == 0:
        return 0.0
    return float(np.mean(torque_nm <= ABS_CONTROL_BELOW * demand_nm))


def braking_rate(constant: float, time_s: float) -> float:
    """R13-H's braking rate z = constant / t: 0.566 / t from 40 to 20 km/h, 0.849 / t from 45 to
    15 km/h (Annex 6, App. 2, 1.2.3 and 1.3)."""
    return constant / time_s


def mean_of_fastest(times_s: list[float], spread: float = 0.05) -> float:
    """t_m: the mean of (up to) three times within [t_min, 1.05 t_min] (App. 2, 1.2.3.2)."""
    t_min = min(times_s)
    near = sorted(t for t in times_s if t <= (1.0 + spread) * t_min)[:3]
    return sum(near) / len(near)


def dynamic_axle_loads(
    static_front_n: float, static_rear_n: float, cg_height_m: float, wheelbase_m: float, z: float
) -> tuple[float, float]:
    """F_fdyn = F_f + h/E z P g, F_rdyn = F_r - h/E z P g [N] (App. 2, 1.2.5 and 1.4)."""
    transfer = cg_height_m / wheelbase_m * z * (static_front_n + static_rear_n)
    return static_front_n + transfer, static_rear_n - transfer


def axle_adhesion(
    axle: str,
    z_m: float,
    static_front_n: float,
    static_rear_n: float,
    cg_height_m: float,
    wheelbase_m: float,
    unbraked_rolling_resistance: float,
) -> float:
    """k of the braked axle: (z_m P g - R F_unbraked) / F_dyn (App. 2, 1.2.4-1.2.8), rounded to
    three decimals as 1.2.6 says."""
    weight = static_front_n + static_rear_n
    front_dyn, rear_dyn = dynamic_axle_loads(static_front_n, static_rear_n, cg_height_m, wheelbase_m, z_m)
    unbraked, braked_dyn = (static_rear_n, front_dyn) if axle == "front" else (static_front_n, rear_dyn)
    return round((z_m * weight - unbraked_rolling_resistance * unbraked) / braked_dyn, 3)


def vehicle_adhesion(
    k_front: float,
    k_rear: float,
    z_al: float,
    static_front_n: float,
    static_rear_n: float,
    cg_height_m: float,
    wheelbase_m: float,
) -> float:
    """k_M = (k_f F_fdyn + k_r F_rdyn) / (P g), the axle loads at z_AL (App. 2, 1.4)."""
    front_dyn, rear_dyn = dynamic_axle_loads(static_front_n, static_rear_n, cg_height_m, wheelbase_m, z_al)
    return (k_front * front_dyn + k_rear * rear_dyn) / (static_front_n + static_rear_n)


def split_braking_rate_limit(k_high: float, k_low: float) -> float:
    """The least braking rate on split adhesion: 0.75 (4 k_L + k_H) / 5, and at least k_L
    (Annex 6, 5.3.5 and App. 3)."""
    return max(0.75 * (4.0 * k_low + k_high) / 5.0, k_low)


def fmvss_stopping_distance_limit(speed_kmh: float, quadratic: float) -> float:
    """FMVSS 135's stopping distance S <= 0.10 V + c V^2 [m], V in km/h: c = 0.0060 for the cold
    effectiveness test (S7.5: 70 m from 100 km/h), 0.0075 with the ABS failed (S7.8: 85 m)."""
    return 0.10 * speed_kmh + quadratic * speed_kmh**2


def first_time_reaching(t: np.ndarray, values: np.ndarray, level: float, after_s: float) -> float | None:
    """The first time at or after ``after_s`` that ``values`` reach ``level`` (None: never)."""
    hits = np.flatnonzero((t >= after_s) & (values >= level))
    return None if hits.size == 0 else float(t[hits[0]])


def moving_mean(values: np.ndarray, samples: int) -> np.ndarray:
    """The mean of the last ``samples`` values at each sample (fewer at the start)."""
    cumulative = np.concatenate([[0.0], np.cumsum(values)])
    idx = np.arange(1, len(values) + 1)
    lo = np.maximum(idx - samples, 0)
    return (cumulative[idx] - cumulative[lo]) / (idx - lo)


def kmh(speed_mps: np.ndarray | float) -> np.ndarray | float:
    """m/s to km/h."""
    return speed_mps * 3.6
