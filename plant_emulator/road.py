"""The road: friction mu per side and the grade, as functions of the distance travelled.

Each side is a piecewise-constant profile ``((from_m, mu), ...)`` starting at 0 m. A wheel
reads the profile at its own position along the path: the front axle is ``front_offset_m``
ahead of the CG, the rear axle ``rear_offset_m`` behind it, so a mu jump reaches the rear
wheels a wheelbase after the front ones. The grade (rise over run: -0.08 is 8 % downhill)
is a profile of the same form, read at the CG.
"""

from __future__ import annotations

from bisect import bisect_right
from dataclasses import dataclass, field

Profile = tuple[tuple[float, float], ...]


def uniform(mu: float) -> Profile:
    return ((0.0, mu),)


@dataclass(frozen=True)
class Road:
    """Road surface: a mu profile for the left and for the right wheels."""

    left: Profile
    right: Profile
    front_offset_m: float = 0.0  # front axle ahead of the CG along the path
    rear_offset_m: float = 0.0  # rear axle behind the CG
    grade_profile: Profile = ((0.0, 0.0),)  # ((from_m, grade), ...), grade as rise over run
    _starts: tuple[tuple[float, ...], tuple[float, ...]] = field(init=False, repr=False, compare=False)

    _constant: tuple[float, float, float, float] | None = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_starts", (tuple(x for x, _ in self.left), tuple(x for x, _ in self.right)))
        constant = len(self.left) == len(self.right) == 1
        left, right = self.left[0][1], self.right[0][1]
        object.__setattr__(self, "_constant", (left, right, left, right) if constant else None)

    @classmethod
    def sides(cls, mu_left: float, mu_right: float) -> Road:
        return cls(uniform(mu_left), uniform(mu_right))

    def with_axles(self, front_offset_m: float, rear_offset_m: float) -> Road:
        return Road(self.left, self.right, front_offset_m, rear_offset_m, self.grade_profile)

    def grade(self, path_m: float) -> float:
        """The grade (rise over run) under the CG once it has travelled ``path_m`` [m]."""
        profile = self.grade_profile
        if len(profile) == 1:
            return profile[0][1]
        k = bisect_right([x for x, _ in profile], path_m) - 1
        return profile[max(k, 0)][1]

    def _at(self, side: int, x_m: float) -> float:
        profile = self.left if side == 0 else self.right
        if len(profile) == 1:
            return profile[0][1]
        k = bisect_right(self._starts[side], x_m) - 1
        return profile[max(k, 0)][1]

    def mu(self, path_m: float) -> tuple[float, float, float, float]:
        """Friction under FL, FR, RL, RR once the CG has travelled ``path_m`` [m]."""
        if self._constant is not None:  # the common case, on the plant's hot path
            return self._constant
        xf, xr = path_m + self.front_offset_m, path_m - self.rear_offset_m
        return (self._at(0, xf), self._at(1, xf), self._at(0, xr), self._at(1, xr))

    def breakpoints(self) -> list[float]:
        """CG path lengths [m] at which some wheel's mu changes."""
        points = {x - self.front_offset_m for x, _ in self.left[1:] + self.right[1:]}
        points |= {x + self.rear_offset_m for x, _ in self.left[1:] + self.right[1:]}
        points |= {x for x, _ in self.grade_profile[1:]}
        return sorted(p for p in points if p > 0.0)

    @property
    def uniform_mu(self) -> float | None:
        """The single mu of a uniform road, or None where it varies."""
        values = {m for _, m in self.left + self.right}
        return values.pop() if len(values) == 1 else None
