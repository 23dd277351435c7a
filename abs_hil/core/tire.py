"""Tire forces: the paper's Pacejka longitudinal model (eq. 2) and a lateral companion.

Slip follows docs/physics.md: ``slip = (omega - omega_v) / |omega_v|``, negative when braking,
-1 for a locked wheel. Eq. 2 is written for the slip magnitude; evaluated at the signed
slip it is odd, so ``Fx < 0`` while braking. Eq. 2 has no road friction; the road scales
it: ``Fx = mu * Fx_eq2(slip, Fz)`` (docs/physics.md).
"""

from __future__ import annotations

import math

from abs_hil.core.compiled import compiled

#: Eq. 2 curvature factor E_x (S_hx = S_vx = 0).
CURVATURE_E = 0.1
#: Load at which eq. 2's coefficients take their base values [N].
FZ_BASE_N = 1940.0


#: Eq. 2's stiffness B [-], shape C [-] and peak D [N] at one wheel load.
PacejkaCoefficients = tuple[float, float, float]


@compiled
def pacejka_coefficients(fz_n: float) -> PacejkaCoefficients:
    """B_x, C_x, D_x of eq. 2 as functions of the wheel load Fz [N] (eq. 2)."""
    dfz = fz_n - FZ_BASE_N
    return 22.0 + dfz / 430.0, 1.35 - dfz / 16125.0, 1750.0 + dfz / 0.956


@compiled
def _phi(slip: float, b: float) -> float:
    """Eq. 2's composite slip Phi_x (S_hx = 0)."""
    return (1.0 - CURVATURE_E) * slip + CURVATURE_E / b * math.atan(b * slip)


@compiled
def tire_force_x(slip: float, fz_n: float, mu: float = 1.0) -> float:
    """Longitudinal tire force Fx [N] at signed slip and load Fz [N], scaled by road mu (eq. 2)."""
    b, c, d = pacejka_coefficients(fz_n)
    return mu * d * math.sin(c * math.atan(b * _phi(slip, b)))


@compiled
def tire_force_x_and_slope(slip: float, coeffs: PacejkaCoefficients, mu: float = 1.0) -> tuple[float, float]:
    """Fx [N] and dFx/dslip [N] of eq. 2 with precomputed coefficients (implicit wheel update)."""
    b, c, d = coeffs
    bl = b * slip
    bphi = b * ((1.0 - CURVATURE_E) * slip + CURVATURE_E / b * math.atan(bl))
    angle = c * math.atan(bphi)
    dphi = (1.0 - CURVATURE_E) + CURVATURE_E / (1.0 + bl * bl)
    slope = mu * d * math.cos(angle) * c * b * dphi / (1.0 + bphi * bphi)
    return mu * d * math.sin(angle), slope


@compiled
def peak_force_x(fz_n: float, mu: float = 1.0) -> float:
    """Largest |Fx| eq. 2 can give at load Fz [N]: mu * D_x (C_x > 1 in eq. 2's load range)."""
    return mu * pacejka_coefficients(fz_n)[2]


def peak_slip(fz_n: float) -> float:
    """Slip magnitude at eq. 2's force peak, solved exactly: C*atan(B*Phi) = pi/2.

    This is the true argmax that eq. 38 fits (docs/physics.md); Newton on Phi(slip), which is
    monotone, converges in a few steps.
    """
    b, c, _ = pacejka_coefficients(fz_n)
    phi_star = math.tan(math.pi / (2.0 * c)) / b
    slip = phi_star
    for _ in range(50):
        residual = _phi(slip, b) - phi_star
        step = residual / ((1.0 - CURVATURE_E) + CURVATURE_E / (1.0 + (b * slip) ** 2))
        slip -= step
        if abs(step) < 1e-14:
            break
    return slip


@compiled
def reference_slip_eq38(fz_n: float) -> float:
    """Optimal slip magnitude lambda*(Fz) fitted by the paper (eq. 38); docs/physics.md: the
    controller's reference is its negative, ``lam_ref = -reference_slip_eq38(Fz)``."""
    return ((1.03e-12 * fz_n - 5.377e-9) * fz_n + 1.548e-5) * fz_n + 0.09355


#: Lateral model, not in the paper: cornering stiffness per unit load [1/rad] and shape
#: factor of a Pacejka-type lateral curve, typical of a passenger-car tire.
CORNERING_STIFFNESS_PER_FZ = 16.0
LATERAL_SHAPE_C = 1.3


@compiled
def tire_force_y(slip_angle_rad: float, fz_n: float, coeffs: PacejkaCoefficients, mu: float, force_x_n: float) -> float:
    """Lateral tire force Fy [N]: a Pacejka-shaped curve with eq. 2's peak D_x, reduced by a
    friction ellipse for the longitudinal force already in use (combined slip).

    Positive slip angle (wheel pointing left of its travel) gives a force to the left.
    """
    d_nominal = coeffs[2]
    d = mu * d_nominal
    if d <= 0.0:
        return 0.0
    b = CORNERING_STIFFNESS_PER_FZ * fz_n / (LATERAL_SHAPE_C * d_nominal)
    pure = d * math.sin(LATERAL_SHAPE_C * math.atan(b * slip_angle_rad))
    usage = force_x_n / d
    return pure * math.sqrt(max(0.0, 1.0 - usage * usage))
