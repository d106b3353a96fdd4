"""Target strength: how far a type's score should rise, in SDs of the photographed population.

The impression scores are read in standard deviations of what the models say about the 804
OMI photographs (:mod:`crowdgen.impression.ensemble`), so "clear" means the same distance for
every type: +1.5 SD above the input face moves a face from the population's median to about
its 93rd percentile.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from statistics import NormalDist

from crowdgen.errors import CrowdgenError
#: Named strengths: how far above the input face a type's score should go, in standard deviations
#: of the photographed population (OMI). "slightly" and "very" in recipe phrases map to subtle and strong.
STRENGTHS = {"subtle": 0.75, "clear": 1.5, "strong": 2.5}
DEFAULT_STRENGTH = "clear"
MAX_STRENGTH_SD = 4.0


@dataclass(frozen=True)
class Strength:
    """A target level: ``sd`` population SDs above the input face, or the absolute
    ``percentile`` of the photographed population (a level a face may already be at)."""

    sd: float | None = None
    percentile: float | None = None

    @property
    def label(self) -> str:
        if self.percentile is not None:
            return f"p{self.percentile:g}"
        named = [k for k, v in STRENGTHS.items() if v == self.sd]
        return named[0] if named else f"{self.sd:g} SD"

    def needed(self, z_input: float) -> float:
        """How far (in SD) the score must rise from ``z_input``: ≤ 0 when the level is already met."""
        if self.percentile is not None:
            return float(NormalDist().inv_cdf(self.percentile / 100.0)) - float(z_input)
        return float(self.sd)

    def to_json(self) -> dict:
        return {"label": self.label, "sd": self.sd, "percentile": self.percentile}


def parse_strength(value, where: str = "strength") -> Strength:
    """``"clear"``, ``1.5`` (SD above the input), ``"p90"`` / ``"90%"`` (absolute percentile) → :class:`Strength`."""
    if isinstance(value, Strength):
        return value
    if value is None:
        value = DEFAULT_STRENGTH
    hint = (f"use one of {', '.join(STRENGTHS)}, a number of population SDs above the input "
            f"(0 < SD ≤ {MAX_STRENGTH_SD:g}) or a percentile such as p90")
    if isinstance(value, str):
        text = value.strip().lower()
        if text in STRENGTHS:
            return Strength(sd=STRENGTHS[text])
        if text.startswith("p") or text.endswith("%"):
            try:
                q = float(text.strip("p%"))
            except ValueError:
                raise CrowdgenError(f"strength {value!r} is not a percentile", where=where, hint=hint) from None
            if not 1.0 <= q <= 99.0:
                raise CrowdgenError(f"strength percentile must be between 1 and 99, got {q:g}", where=where, hint=hint)
            return Strength(percentile=q)
        try:
            value = float(text)
        except ValueError:
            raise CrowdgenError(f"unknown strength {value!r}", where=where, hint=hint) from None
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise CrowdgenError(f"strength must be a name, a number or a percentile, got {type(value).__name__}",
                            where=where, hint=hint)
    sd = float(value)
    if not math.isfinite(sd) or not 0.0 < sd <= MAX_STRENGTH_SD:
        raise CrowdgenError(f"strength must be > 0 and ≤ {MAX_STRENGTH_SD:g} SD, got {value!r}", where=where, hint=hint)
    return Strength(sd=sd)


