"""Recipe data: a scene template name, groups of characters, placement, caps.

A :class:`Recipe` is what both the TOML form and the compact phrase form parse
to; :func:`crowdgen.recipe.expand.expand` turns it into one job per character.
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field

from crowdgen.errors import CrowdgenError

#: Documented caps (docs/recipes.md): characters per group, per recipe, groups, optimizer steps.
MAX_GROUP_COUNT = 10_000
MAX_CHARACTERS = 10_000
MAX_GROUPS = 64
MAX_ITERATIONS = 2000
MAX_SEED = 2**62  # the recipe's and a group's seed salt
DEFAULT_ITERATIONS = 60
DEFAULT_LAMBDA = 0.5
LAMBDA_RANGE = (0.0, 10.0)
WEIGHT_RANGE = (0.0, 10.0)  # impression weights: 0 < w ≤ 10
#: Two characters closer in identity than this fraction of the median distance between
#: two random faces are too alike: the later one is resampled (crowdgen.jobs.variety).
DEFAULT_VARIETY = 0.12
MAX_RECIPE_BYTES = 256 * 1024
MAX_PHRASE_CHARS = 4000
#: Candidate places (grid points) a placement region may hold: area / spacing² (a 100 m square at 0.1 m).
MAX_REGION_POINTS = 1_000_000
MAX_FACE_BYTES = 4 * 1024 * 1024  # an input face file (face.json of `crowdgen face random`: ~15 KB)
NAME_RE = re.compile(r"[A-Za-z][A-Za-z0-9_-]{0,47}")


class RecipeError(CrowdgenError):
    """A recipe that cannot be used; knows the file, line, column and field at fault."""

    def __init__(self, message: str, *, file: str | None = None, line: int | None = None,
                 column: int | None = None, field: str | None = None, hint: str | None = None):
        self.file, self.line, self.column, self.field = file, line, column, field
        where = file or "<recipe>"
        if line is not None:
            where += f":{line}" + (f":{column}" if column is not None else "")
        if field:
            message = f"{field}: {message}"
        super().__init__(message, where=where, hint=hint)


@dataclass(frozen=True)
class Placement:
    """Where a group stands: named spawn points (in order) or a floor region.

    ``region`` is ``(x_min, z_min, x_max, z_max)`` in metres on the floor (the recipe's
    ``region = { min = [x, z], max = [x, z] }``), or the name of one of the scene's regions
    (``region = "pavement-far"``). ``grow``: when the group's regions hold fewer places than it
    needs, they are enlarged about their centre until it fits, instead of an error."""

    spawn: tuple[str, ...] = ()
    region: tuple[float, float, float, float] | str | None = None  # x_min, z_min, x_max, z_max (m), or a name
    spacing: float = 0.8  # minimum distance between characters placed in a region
    facing: float | None = None  # yaw in degrees (0 faces +Z, the camera); default: the spawn's
    grow: bool = False  # enlarge the group's regions to fit it (crowdgen.recipe.expand)


@dataclass(frozen=True)
class Group:
    """``count`` characters sharing a role and target impressions.

    The fields are the recipe's ``[[group]]`` keys (``lam`` is the key ``lambda``; ``locked``
    and ``placement`` gather ``locked``, ``spawn``, ``region``, ``spacing``, ``facing`` and ``grow``).
    Built in Python, a group is checked as a recipe file's is when it is built
    (:func:`crowdgen.recipe.parse.validate_recipe`); ``impressions`` may then also be a word
    (``"hostile"``, ``"hostile+smart"``) or a list of words, and ``locked`` a dict."""

    name: str
    count: int = 1
    role: str = "person"
    impressions: dict[str, float] = field(default_factory=dict)  # type → weight
    lam: float | None = None  # identity weight λ (the recipe key ``lambda``); None → the recipe's
    max_iterations: int | None = None
    face: str | None = None  # input face JSON (path as written in the recipe)
    locked: tuple[tuple[str, float], ...] = ()  # (attribute, β) set and kept fixed by the optimizer
    strength: str | float | None = None  # subtle, clear, strong, SDs or "p90"; None → clear
    expression: str | None = None  # "resting" or "none"; None → resting
    outfit: str | None = None  # a MakeHuman outfit or helper style (crowdgen.body.clothing); None → the role's
    seed: int = 0  # extra salt for this group's character seeds; 0 → names (and the recipe's seed) only
    placement: Placement = field(default_factory=Placement)
    line: int | None = None  # where the group was written (for messages)


@dataclass(frozen=True)
class Recipe:
    """A scene recipe: template, groups and defaults."""

    name: str
    scene: str
    groups: tuple[Group, ...]
    lam: float = DEFAULT_LAMBDA
    seed: int = 0  # extra salt; 0 → seeds depend on names only
    max_iterations: int = DEFAULT_ITERATIONS
    variety: float = DEFAULT_VARIETY
    source: str | None = None  # file path, or None for a phrase
    scene_line: int | None = None  # where the scene was named (for messages)

    @property
    def n_characters(self) -> int:
        return sum(g.count for g in self.groups)
