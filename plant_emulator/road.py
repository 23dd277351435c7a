"""Road friction: mu per wheel as a function of the distance travelled."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Road:
    """Road surface. For now one constant mu per side (left, right) over the whole stop."""

    mu_left: float
    mu_right: float

    def mu(self, path_m: float) -> tuple[float, float, float, float]:
        """Friction under FL, FR, RL, RR once the CG has travelled ``path_m`` [m]."""
        return (self.mu_left, self.mu_right, self.mu_left, self.mu_right)

    @property
    def uniform_mu(self) -> float | None:
        """The single mu of a uniform road, or None where sides differ."""
        return self.mu_left if self.mu_left == self.mu_right else None
