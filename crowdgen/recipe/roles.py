"""Role and demographic words → macro presets with seeded variation.

Each role fixes ranges for the macro identity (gender 0 female … 1 male, age in
years, muscle, weight); a character draws uniformly inside them from its own
seed, ethnicity mix and the few random attribute edits come from
:func:`crowdgen.face.sampling.random_face`. The table is printed by
``crowdgen recipe roles`` and documented in ``docs/recipes.md``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from crowdgen.errors import unknown_name
from crowdgen.face.macro import years_to_age
from crowdgen.face.sampling import seed_from


@dataclass(frozen=True)
class Role:
    """A macro preset: ranges (lo, hi) drawn uniformly per character."""

    name: str
    plural: str
    gender: tuple[float, float] = (0.0, 1.0)
    years: tuple[float, float] = (20.0, 60.0)
    muscle: tuple[float, float] = (0.4, 0.6)
    weight: tuple[float, float] = (0.4, 0.6)
    description: str = ""

    def sample(self, seed: int) -> dict[str, float]:
        """Macro values for one character (a stream independent of the face's own)."""

        rng = np.random.default_rng(seed_from(seed, "role", self.name))
        lo = np.array([self.gender[0], self.years[0], self.muscle[0], self.weight[0]])
        hi = np.array([self.gender[1], self.years[1], self.muscle[1], self.weight[1]])
        g, years, muscle, weight = rng.uniform(lo, hi)
        if self.gender == (0.0, 1.0):  # either gender: a clear man or woman, not androgynous
            g = float(rng.integers(0, 2)) * 0.9 + 0.05
        return {"gender": round(float(g), 4), "age": round(years_to_age(years), 4),
                "muscle": round(float(muscle), 4), "weight": round(float(weight), 4)}


MALE, FEMALE = (0.85, 1.0), (0.0, 0.15)
ROLES: tuple[Role, ...] = (
    Role("person", "people", description="anyone, 20–60 years"),
    Role("character", "characters", description="same as person"),
    Role("adult", "adults", years=(25, 55), description="anyone, 25–55 years"),
    Role("man", "men", gender=MALE, years=(22, 55)),
    Role("woman", "women", gender=FEMALE, years=(22, 55)),
    Role("young man", "young men", gender=MALE, years=(18, 28)),
    Role("young woman", "young women", gender=FEMALE, years=(18, 28)),
    Role("old man", "old men", gender=MALE, years=(65, 85)),
    Role("old woman", "old women", gender=FEMALE, years=(65, 85)),
    Role("boy", "boys", gender=MALE, years=(10, 16)),
    Role("girl", "girls", gender=FEMALE, years=(10, 16)),
    Role("child", "children", years=(8, 13), description="either gender, 8–13 years"),
    Role("kid", "kids", years=(8, 13), description="same as child"),
    Role("teenager", "teenagers", years=(14, 19)),
    Role("student", "students", years=(18, 26)),
    Role("worker", "workers", years=(22, 60), muscle=(0.5, 0.7)),
    Role("colleague", "colleagues", years=(24, 60)),
    Role("boss", "bosses", years=(40, 62), weight=(0.5, 0.7), description="either gender, 40–62 years"),
    Role("guard", "guards", gender=(0.6, 1.0), years=(25, 45), muscle=(0.6, 0.9), weight=(0.5, 0.65)),
    Role("soldier", "soldiers", gender=(0.5, 1.0), years=(20, 35), muscle=(0.65, 0.9)),
    Role("enemy", "enemies", years=(20, 50), muscle=(0.55, 0.85), description="either gender, 20–50 years"),
    Role("villain", "villains", years=(30, 60)),
    Role("passer-by", "passers-by", years=(18, 75), description="background characters, 18–75 years"),
    Role("pedestrian", "pedestrians", years=(18, 75)),
)
BY_NAME: dict[str, Role] = {r.name: r for r in ROLES}
#: Every word (singular or plural, multi-word roles with a space) → role.
ROLE_WORDS: dict[str, Role] = {w: r for r in ROLES for w in (r.name, r.plural)}
ROLE_WORDS.update({"passerby": BY_NAME["passer-by"], "passersby": BY_NAME["passer-by"],
                   "bystander": BY_NAME["passer-by"], "bystanders": BY_NAME["passer-by"]})
MAX_ROLE_WORDS = max(len(w.split()) for w in ROLE_WORDS)


def get_role(word: str, where: str | None = None) -> Role:
    """The role of a (singular or plural) word; unknown words raise with suggestions."""
    role = ROLE_WORDS.get(word.strip().lower())
    if role is None:
        raise unknown_name("role word", word, ROLE_WORDS, where=where)
    return role


def describe(role: Role) -> str:
    """One table row: gender, age and build ranges in words."""
    g = {MALE: "male", FEMALE: "female", (0.0, 1.0): "either"}.get(role.gender, f"{role.gender[0]:.2f}–{role.gender[1]:.2f}")
    return (f"{role.name} / {role.plural}: gender {g}, {role.years[0]:g}–{role.years[1]:g} years, "
            f"muscle {role.muscle[0]:g}–{role.muscle[1]:g}, weight {role.weight[0]:g}–{role.weight[1]:g}")
