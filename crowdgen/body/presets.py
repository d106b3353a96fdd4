"""Role words → body presets with seeded variation within plausible ranges.

A role (``boss``, ``old woman``, ``guard`` …) fixes ranges for the macro
(gender, age in years, muscle, weight), the body (height, proportions) and a
clothing style; :func:`body_preset` draws one character from them with a seed,
deterministically. The face and the body should share the macro::

    p = body_preset("boss", seed, gender=face_macro.gender)
    macro = p.macro(face_macro)          # the face is synthesized with this macro
    body = build_body(macro, p.body_params, head_vertices, seed)
"""
from __future__ import annotations

import re
import zlib
from dataclasses import dataclass, replace

import numpy as np

from crowdgen.body.clothing import Clothing, make_clothing
from crowdgen.body.model import BodyParams
from crowdgen.errors import unknown_name
from crowdgen.face.macro import Macro, years_to_age

MALE, FEMALE, ANY = (0.85, 1.0), (0.0, 0.15), None


@dataclass(frozen=True)
class RoleSpec:
    gender: tuple[float, float] | None  # None: keep the given gender (or draw one)
    age_years: tuple[float, float]
    muscle: tuple[float, float]
    weight: tuple[float, float]
    height: tuple[float, float]
    proportions: tuple[float, float]
    styles_male: tuple[str, ...]  # clothing styles drawn uniformly
    styles_female: tuple[str, ...]
    palettes: tuple[tuple[str, str], ...] = ()  # helper-garment palette overrides (e.g. dark tops)
    pose: str = "rest"
    outfit_palette: str | None = None  # outfits: another kind's palettes (e.g. "dark")


MALE_CASUAL = ("male_casualsuit01", "male_casualsuit02", "male_casualsuit03", "male_casualsuit04",
               "male_casualsuit05", "male_casualsuit06")
FEMALE_CASUAL = ("female_casualsuit01", "female_casualsuit02")  # the sport suit's crop top: enemies only

#: The role table (ranges are MakeHuman slider values in [0, 1], ages in years). Clothing styles
#: are MakeHuman outfits (``crowdgen.body.outfits``) or helper styles (``crowdgen.body.clothing``).
ROLES: dict[str, RoleSpec] = {
    "man": RoleSpec(MALE, (22, 55), (0.40, 0.65), (0.40, 0.65), (0.40, 0.62), (0.50, 0.80),
                    MALE_CASUAL, FEMALE_CASUAL),
    "woman": RoleSpec(FEMALE, (22, 55), (0.30, 0.55), (0.35, 0.60), (0.44, 0.60), (0.50, 0.80),
                      MALE_CASUAL, FEMALE_CASUAL + ("female_elegantsuit01",)),
    "boy": RoleSpec(MALE, (7, 13), (0.40, 0.55), (0.35, 0.60), (0.42, 0.62), (0.45, 0.70),
                    ("male_casualsuit02", "male_casualsuit04", "male_casualsuit06"), ("female_casualsuit01",)),
    "girl": RoleSpec(FEMALE, (7, 13), (0.35, 0.50), (0.35, 0.60), (0.42, 0.62), (0.45, 0.70),
                     ("male_casualsuit02",), ("female_casualsuit01", "female_casualsuit02")),
    "old man": RoleSpec(MALE, (65, 85), (0.30, 0.45), (0.45, 0.70), (0.36, 0.54), (0.40, 0.60),
                        ("male_casualsuit03", "male_casualsuit05", "male_elegantsuit01"), ("female_elegantsuit01",)),
    "old woman": RoleSpec(FEMALE, (65, 85), (0.25, 0.40), (0.45, 0.75), (0.38, 0.52), (0.40, 0.60),
                          ("male_casualsuit03",), ("female_elegantsuit01", "female_casualsuit01")),
    "boss": RoleSpec(ANY, (40, 60), (0.45, 0.60), (0.50, 0.70), (0.50, 0.62), (0.60, 0.85),
                     ("male_elegantsuit01",), ("female_elegantsuit01",)),
    "guard": RoleSpec(ANY, (25, 45), (0.65, 0.90), (0.50, 0.70), (0.55, 0.68), (0.55, 0.80),
                      ("male_worksuit01",), ("male_worksuit01",)),
    "enemy": RoleSpec(ANY, (25, 50), (0.60, 0.85), (0.45, 0.70), (0.50, 0.65), (0.50, 0.75),
                      ("male_casualsuit02", "male_casualsuit04", "male_casualsuit05"), ("female_sportsuit01",),
                      outfit_palette="dark"),
    "passer-by": RoleSpec(ANY, (18, 70), (0.30, 0.70), (0.30, 0.75), (0.38, 0.60), (0.30, 0.70),
                          MALE_CASUAL, FEMALE_CASUAL),
}
#: Other words for the roles (matched as whole words, longest first).
ALIASES = {
    "lady": "woman", "gentleman": "man", "guy": "man", "male": "man", "female": "woman", "person": "passer-by",
    "passerby": "passer-by", "passer by": "passer-by", "pedestrian": "passer-by", "bystander": "passer-by",
    "elderly man": "old man", "elderly woman": "old woman", "grandfather": "old man", "grandmother": "old woman",
    "old lady": "old woman", "manager": "boss", "executive": "boss", "ceo": "boss", "chief": "boss",
    "soldier": "guard", "security guard": "guard", "policeman": "guard", "police officer": "guard",
    "villain": "enemy", "thug": "enemy", "criminal": "enemy", "kid": "boy", "schoolboy": "boy", "schoolgirl": "girl",
}


def _words() -> list[tuple[str, str]]:
    pairs = [(r, r) for r in ROLES] + list(ALIASES.items())
    return sorted(pairs, key=lambda p: -len(p[0]))


def role_from_text(text: str, default: str | None = "passer-by") -> str | None:
    """The role named in a phrase (``"a confident-looking boss"`` → ``"boss"``)."""
    low = text.lower()
    for word, role in _words():
        if re.search(rf"(?<![a-z]){re.escape(word)}(?![a-z])", low):
            return role
    return default


@dataclass(frozen=True)
class BodyPreset:
    role: str
    gender: float
    age: float  # Macro.age slider value
    muscle: float
    weight: float
    body_params: BodyParams

    def macro(self, base: Macro | None = None) -> Macro:
        """``base`` (ethnicity kept) with the preset's gender, age, muscle and weight."""
        return replace(base or Macro(), gender=self.gender, age=self.age, muscle=self.muscle, weight=self.weight)


def body_preset(role: str, seed: int, *, gender: float | None = None, pose: str | None = None,
                outfit: str | None = None) -> BodyPreset:
    """One seeded draw of a role (a role word or alias). ``gender`` is kept for roles
    without a fixed gender; without it those roles draw one. ``outfit`` (an outfit or helper
    style name) replaces the role's choice; its colours are still drawn from the seed."""
    key = ALIASES.get(role.lower().strip(), role.lower().strip())
    if key not in ROLES:
        raise unknown_name("role", role, list(ROLES) + list(ALIASES))
    spec = ROLES[key]
    rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, zlib.crc32(key.encode())])
    u = lambda r: float(rng.uniform(*r))  # noqa: E731 - one draw per range, in a fixed order
    g = u(spec.gender) if spec.gender else (float(gender) if gender is not None else float(rng.uniform() < 0.5))
    draws = dict(age=years_to_age(u(spec.age_years)), muscle=u(spec.muscle), weight=u(spec.weight),
                 height=u(spec.height), proportions=u(spec.proportions))
    styles = spec.styles_male if g >= 0.5 else spec.styles_female
    style = styles[int(rng.integers(len(styles)))]
    clothing: Clothing = make_clothing(outfit or style, rng, dict(spec.palettes), spec.outfit_palette)
    params = BodyParams(height=draws["height"], proportions=draws["proportions"], muscle=draws["muscle"],
                        weight=draws["weight"], clothing=clothing, pose=pose or spec.pose)
    return BodyPreset(key, g, draws["age"], draws["muscle"], draws["weight"], params)
