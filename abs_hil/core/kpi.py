"""Key performance indicators (eq. 35-37, as defined in docs/physics.md) of any braking time series.

Works on plain arrays, so the offline loop and recorded CAN logs share it. The window
runs from brake onset (the first sample) until the vehicle speed first reaches the
exit speed; samples are taken as piecewise linear in between.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: A wheel whose slip falls below this while the vehicle is above the exit speed is locked.
LOCK_SLIP = -0.9


@dataclass(frozen=True)
class Kpis:
    """The KPIs of one stop."""

    bd_m: float  # braking distance, eq. 35
    stop_time_s: float  # time from brake onset to the exit speed
    iaca_nm: float  # total variation of the applied brake torque summed over wheels, eq. 36
    ise: float  # integral of the squared slip error summed over wheels [s], eq. 37
    ise_per_wheel: tuple[float, ...]  # the same per wheel, FL, FR, RL, RR
    wheel_lock: bool  # any wheel below LOCK_SLIP while above the exit speed
    reached_exit: bool  # False if the series ended before the exit speed
    max_lock_s: float = 0.0  # the longest time one wheel stayed locked above the exit speed
    lock_above_15kmh_s: float = 0.0  # ... above 15 km/h (LOCK_JUDGED_ABOVE_MPS)
    heading_deviation_deg: float = 0.0  # max |heading| until the exit speed
    max_yaw_rate_dps: float = 0.0  # max |yaw rate| until the exit speed


def exit_time(t: np.ndarray, speed: np.ndarray, v_exit: float) -> tuple[float, int, bool]:
    """Time the speed first reaches v_exit (linearly interpolated), the index of the last
    sample before it, and whether it was reached at all."""
    below = np.flatnonzero(speed <= v_exit)
    if below.size == 0:
        return float(t[-1]), len(t) - 1, False
    k = int(below[0])
    if k == 0:
        return float(t[0]), 0, True
    frac = (speed[k - 1] - v_exit) / (speed[k - 1] - speed[k])
    return float(t[k - 1] + frac * (t[k] - t[k - 1])), k - 1, True


def _clipped(t: np.ndarray, y: np.ndarray, k: int, t_end: float) -> tuple[np.ndarray, np.ndarray]:
    """Samples 0..k plus y linearly interpolated at t_end (t[k] <= t_end <= t[k+1])."""
    tt, yy = t[: k + 1], y[: k + 1]
    if k + 1 < len(t) and t_end > t[k]:
        w = (t_end - t[k]) / (t[k + 1] - t[k])
        tt = np.append(tt, t_end)
        yy = np.concatenate([yy, (y[k] + w * (y[k + 1] - y[k]))[None]])
    return tt, yy


def braking_distance(t: np.ndarray, speed: np.ndarray, v_exit: float) -> float:
    """BD = integral of the speed over ground dt from brake onset to the exit speed [m] (eq. 35):
    the path travelled (the definition writes vx: the same for a car that does not slide sideways)."""
    t_end, k, _ = exit_time(t, speed, v_exit)
    tt, vv = _clipped(t, speed, k, t_end)
    return float(np.trapezoid(vv, tt))


def integral_absolute_control_action(t: np.ndarray, brake_torque: np.ndarray, t_end: float) -> float:
    """IACA = integral of sum_k |dT_b,k/dt| dt [N m] (eq. 36): total variation of the torque."""
    k = int(np.searchsorted(t, t_end, side="right")) - 1
    _, tb = _clipped(t, brake_torque, k, t_end)
    return float(np.abs(np.diff(tb, axis=0)).sum())


def integral_squared_error(t: np.ndarray, slip: np.ndarray, slip_ref: np.ndarray, t_end: float) -> np.ndarray:
    """ISE per wheel = integral of (lam_ref - lam)^2 dt [s] (eq. 37), slip as a fraction."""
    k = int(np.searchsorted(t, t_end, side="right")) - 1
    tt, err = _clipped(t, slip_ref - slip, k, t_end)
    return np.trapezoid(err**2, tt, axis=0)


def longest_lock(t: np.ndarray, locked: np.ndarray) -> float:
    """The longest stretch [s] one wheel stayed locked (``locked`` shaped [n, 4], one row
    per sample; a locked sample counts until the next sample)."""
    if len(t) < 2:
        return 0.0
    dt = np.diff(t, append=t[-1] + (t[-1] - t[-2]))
    longest = 0.0
    for wheel in locked.T:
        run = 0.0
        for is_locked, step in zip(wheel, dt, strict=True):
            run = run + step if is_locked else 0.0
            longest = max(longest, run)
    return float(longest)


def longest_lock_above(t: np.ndarray, speed: np.ndarray, slip: np.ndarray, above: float) -> float:
    """The longest time [s] one wheel stayed locked (slip below LOCK_SLIP) while the vehicle was
    faster than ``above`` (in the unit of ``speed``)."""
    return longest_lock(t, (slip < LOCK_SLIP) & (speed > above)[:, None])


#: ``lock_above_15kmh_s`` judges locks above this speed [m/s]: below it ABS hands over.
LOCK_JUDGED_ABOVE_MPS = 15.0 / 3.6


def compute_kpis(
    t: np.ndarray,
    speed: np.ndarray,
    slip: np.ndarray,
    slip_ref: np.ndarray,
    brake_torque: np.ndarray,
    v_exit: float,
    psi: np.ndarray | None = None,
    yaw_rate: np.ndarray | None = None,
) -> Kpis:
    """All KPIs of one stop from its time series (wheel arrays shaped [n, 4]). ``speed`` is the
    speed over ground: the distance is the path travelled, and the stop ends when the car,
    not only its forward motion, has slowed to the exit speed."""
    t_end, k, reached = exit_time(t, speed, v_exit)
    per_wheel = integral_squared_error(t, slip, slip_ref, t_end)
    moving = speed[: k + 1] > v_exit
    return Kpis(
        bd_m=braking_distance(t, speed, v_exit),
        stop_time_s=t_end - float(t[0]),
        iaca_nm=integral_absolute_control_action(t, brake_torque, t_end),
        ise=float(per_wheel.sum()),
        ise_per_wheel=tuple(float(v) for v in per_wheel),
        wheel_lock=bool((slip[: k + 1][moving] < LOCK_SLIP).any()),
        reached_exit=reached,
        max_lock_s=longest_lock(t[: k + 1], (slip[: k + 1] < LOCK_SLIP) & moving[:, None]),
        lock_above_15kmh_s=longest_lock_above(t[: k + 1], speed[: k + 1], slip[: k + 1], LOCK_JUDGED_ABOVE_MPS),
        heading_deviation_deg=float(np.degrees(np.abs(psi[: k + 1]).max())) if psi is not None else 0.0,
        max_yaw_rate_dps=float(np.degrees(np.abs(yaw_rate[: k + 1]).max())) if yaw_rate is not None else 0.0,
    )


#: Estimation errors are judged above this speed (10 km/h): below it, ABS hands over.
ESTIMATION_MIN_SPEED_MPS = 10.0 / 3.6


def _error_stats(error: np.ndarray, truth: np.ndarray) -> dict:
    """p50, p99 and max of |error|, absolute and relative to the truth."""
    if error.size == 0:
        return {"samples": 0}
    absolute, relative = np.abs(error), np.abs(error) / np.maximum(np.abs(truth), 1e-9)
    pct = (50.0, 99.0)
    a50, a99 = np.percentile(absolute, pct)
    r50, r99 = np.percentile(relative, pct)
    return {
        "samples": int(error.size),
        "abs_p50": round(float(a50), 4),
        "abs_p99": round(float(a99), 4),
        "abs_max": round(float(absolute.max()), 4),
        "rel_p50": round(float(r50), 5),
        "rel_p99": round(float(r99), 5),
        "rel_max": round(float(relative.max()), 5),
    }


def abs_activity(t: np.ndarray, command: np.ndarray, driver: np.ndarray, speed: np.ndarray) -> np.ndarray:
    """The samples judged for estimation: from the first cycle the controller commanded less
    than the driver asked on any wheel (ABS active; for a controller that never does, the
    whole stop) while above 10 km/h."""
    reduced = np.flatnonzero((command < driver - 1.0).any(axis=1))
    start = float(t[reduced[0]]) if reduced.size else float(t[0])
    return (t >= start) & (speed > ESTIMATION_MIN_SPEED_MPS)


def estimation_errors(
    window: np.ndarray, v_true: np.ndarray, v_est: np.ndarray, fz_true: np.ndarray, fz_est: np.ndarray
) -> dict:
    """The estimate's errors in the window: vehicle speed [m/s] and wheel load [N] (all four
    wheels' samples pooled), p50/p99/max absolute and relative. Samples without an estimate
    (NaN: a bus that carries it every 10th cycle) are left out."""
    speed = window & np.isfinite(v_est)
    loads = window[:, None] & np.isfinite(fz_est)
    return {
        "speed": _error_stats(v_est[speed] - v_true[speed], v_true[speed]),
        "wheel_load": _error_stats(fz_est[loads] - fz_true[loads], fz_true[loads]),
    }
