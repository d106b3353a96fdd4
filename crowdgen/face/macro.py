"""Macro identity: MakeHuman's multilinear gender × age × ethnicity targets.

A macro face is ``V0 + Σ_k w_k(macro) · D_k`` over the ``macrodetails``
targets, where each weight is a product of piecewise-linear memberships
(female/male, baby/child/young/old, african/asian/caucasian, muscle and weight
min/average/max), as in MakeHuman's own modifier system.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, fields

import numpy as np

from crowdgen.errors import ValueRangeError, unknown_name

ETHNICITIES = ("african", "asian", "caucasian")
GENDERS = ("female", "male")
AGES = ("baby", "child", "young", "old")
LEVELS = ("min", "average", "max")
#: Age slider knots: 0 → 1 year, 0.1875 → 11, 0.5 → 25, 1 → 90 years (MakeHuman's convention).
AGE_KNOTS = (0.0, 0.1875, 0.5, 1.0)
AGE_YEARS = (1.0, 11.0, 25.0, 90.0)


@dataclass(frozen=True)
class Macro:
    """Identity controls, each in [0, 1]; ethnicity shares are normalised to sum 1."""

    gender: float = 0.5  # 0 female … 1 male
    age: float = 0.5  # 0.5 = 25 years
    african: float = 1 / 3
    asian: float = 1 / 3
    caucasian: float = 1 / 3
    muscle: float = 0.5
    weight: float = 0.5

    def __post_init__(self):
        for f in fields(self):
            value = getattr(self, f.name)
            if not isinstance(value, (int, float)) or not (0.0 <= float(value) <= 1.0):
                raise ValueRangeError(f"macro {f.name} must be a number in [0, 1], got {value!r}")
        if self.african + self.asian + self.caucasian <= 0:
            raise ValueRangeError("macro ethnicity shares (african, asian, caucasian) must not all be 0")

    @property
    def ethnicity(self) -> np.ndarray:
        e = np.array([self.african, self.asian, self.caucasian], dtype=np.float64)
        return e / e.sum()

    @property
    def age_years(self) -> float:
        return float(np.interp(self.age, AGE_KNOTS, AGE_YEARS))

    def to_dict(self) -> dict[str, float]:
        return {k: float(v) for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, data: dict) -> "Macro":
        unknown = set(data) - {f.name for f in fields(cls)}
        if unknown:
            raise unknown_name("macro parameter", sorted(unknown)[0], [f.name for f in fields(cls)])
        return cls(**{k: float(v) for k, v in data.items()})


def years_to_age(years: float) -> float:
    """Inverse of :attr:`Macro.age_years`."""
    return float(np.interp(years, AGE_YEARS, AGE_KNOTS))


def _memberships(x: float, knots: tuple[float, ...]) -> np.ndarray:
    """Hat-function memberships of ``x`` over ``knots`` (they sum to 1)."""
    eye = np.eye(len(knots))
    return np.array([np.interp(x, knots, eye[i]) for i in range(len(knots))])


def macro_target_names() -> list[str]:
    """The macrodetails targets that shape the head, in a fixed order."""
    names = [f"{e}-{g}-{a}" for e in ETHNICITIES for g in GENDERS for a in AGES]
    names += [
        f"universal-{g}-{a}-{m}muscle-{w}weight"
        for g in GENDERS for a in AGES for m in LEVELS for w in LEVELS
    ]
    return names


def macro_weights(macro: Macro) -> np.ndarray:
    """Weights of :func:`macro_target_names` for one macro setting."""
    g = np.array([1.0 - macro.gender, macro.gender])
    a = _memberships(macro.age, AGE_KNOTS)
    m = _memberships(macro.muscle, (0.0, 0.5, 1.0))
    w = _memberships(macro.weight, (0.0, 0.5, 1.0))
    ethnic = np.einsum("e,g,a->ega", macro.ethnicity, g, a).ravel()
    universal = np.einsum("g,a,m,w->gamw", g, a, m, w).ravel()
    return np.concatenate([ethnic, universal])
