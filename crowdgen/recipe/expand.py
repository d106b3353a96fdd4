"""Recipe → one :class:`CharacterJob` per character, with stable names, seeds and places.

A character is named ``<group>-<index>`` and seeded with
``seed_from(recipe name, group name, index)`` (plus the recipe's ``seed`` salt
when it is not 0), so editing, adding or removing one group leaves every other
character's face unchanged. Placement: a group's named spawn points in order,
else its region, else the template's unused spawn points in template order,
else the template's region (seeded positions at least ``spacing`` apart).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from crowdgen.errors import CrowdgenError, UnknownNameError
from crowdgen.face import Face
from crowdgen.face.sampling import random_face, seed_from
from crowdgen.fileio import prim_name
from crowdgen.recipe.roles import BY_NAME
from crowdgen.recipe.schema import (MAX_CHARACTERS, MAX_FACE_BYTES, MAX_GROUP_COUNT, MAX_REGION_POINTS, Group, Recipe,
                                    RecipeError)


@dataclass(frozen=True)
class CharacterJob:
    """Everything needed to make and place one character."""

    name: str  # "<group>-<index>"
    group: str
    index: int
    seed: int
    role: str
    impressions: dict[str, float] = field(default_factory=dict)
    lam: float = 0.5
    max_iterations: int = 60
    face_file: str | None = None
    locked: tuple[tuple[str, float], ...] = ()  # (attribute, β) pairs, sorted
    strength: str | float = "clear"  # the target level (crowdgen.impression.strength)
    expression: str = "resting"  # "resting" or "none"
    outfit: str | None = None  # None: the body role's choice
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw: float = 0.0
    spawn: str | None = None  # spawn point name, None when placed in a region
    pose: str = "idle"  # the body's pose: what its spawn point is for ("sit" at a desk), else standing

    @property
    def prim_name(self) -> str:
        return prim_name(self.name)


def character_seed(recipe: Recipe, group: str, index: int) -> int:
    parts = (recipe.name, group, index) + ((recipe.seed,) if recipe.seed else ())
    return seed_from(*parts)


def _region_points(region, n: int, spacing: float, taken: list, seed: int, what: str) -> list[np.ndarray]:
    """``n`` seeded floor points (x, z) in ``region`` at least ``spacing`` from each other and ``taken``."""

    x0, z0, x1, z1 = region
    cells = (max(x1 - x0, 0.0) / spacing + 1) * (max(z1 - z0, 0.0) / spacing + 1)
    if cells > MAX_REGION_POINTS:
        raise RecipeError(f"{what}: the region holds about {cells:.3g} places at spacing {spacing:g} m, above the "
                          f"cap of {MAX_REGION_POINTS:,}", hint="use a smaller region or a larger spacing")
    xs, zs = np.arange(x0 + spacing / 2, x1, spacing), np.arange(z0 + spacing / 2, z1, spacing)
    grid = np.stack(np.meshgrid(xs, zs), -1).reshape(-1, 2)
    rng = np.random.default_rng(seed)
    grid = grid[rng.permutation(len(grid))]
    out: list[np.ndarray] = []
    others = np.array(taken, dtype=np.float64).reshape(-1, 2)
    for p in grid:
        if len(out) == n:
            break
        if len(others) and np.min(np.linalg.norm(others - p, axis=1)) < spacing - 1e-9:
            continue
        out.append(p)
        others = np.vstack([others, p])
    if len(out) < n:
        raise RecipeError(f"{what}: the region holds only {len(out)} of {n} characters at spacing {spacing:g} m",
                          hint="enlarge the region, lower spacing or use fewer characters")
    return out


def expand(recipe: Recipe, template=None) -> list[CharacterJob]:
    """The jobs of a recipe, in recipe order. ``template`` (a SceneTemplate) places them;
    without it every character stands at the origin."""
    if recipe.n_characters > MAX_CHARACTERS or any(not 1 <= g.count <= MAX_GROUP_COUNT for g in recipe.groups):
        raise RecipeError(f"group counts must be in [1, {MAX_GROUP_COUNT}] and the recipe at most "
                          f"{MAX_CHARACTERS} characters", file=recipe.source)
    places, pending, used, taken = _named_places(recipe, template)
    if template is not None:
        _automatic_places(recipe, template, pending, used, taken, places)
    jobs: list[CharacterJob] = []
    for g in recipe.groups:
        for i in range(g.count):
            position, yaw, spawn = places[(g.name, i)]
            jobs.append(CharacterJob(
                name=f"{g.name}-{i}", group=g.name, index=i, seed=character_seed(recipe, g.name, i), role=g.role,
                impressions=dict(g.impressions), lam=recipe.lam if g.lam is None else g.lam,
                max_iterations=recipe.max_iterations if g.max_iterations is None else g.max_iterations,
                face_file=g.face, locked=g.locked, strength="clear" if g.strength is None else g.strength,
                expression=g.expression or "resting", outfit=g.outfit,
                position=tuple(float(v) for v in position), yaw=float(yaw), spawn=spawn,
                pose=template.spawn(spawn).pose if spawn is not None and template is not None else "idle"))
    return jobs


def _named_places(recipe: Recipe, template):
    """The characters placed on the spawn points their group names (or at the origin without a
    template): ``(places {(group, index): (position, yaw, spawn)}, characters still to place,
    spawn names used, (x, z) taken)``."""
    used: set[str] = set()
    taken: list = []  # (x, z) of placed characters
    pending: list[tuple[Group, int]] = []  # characters waiting for automatic placement
    places: dict[tuple[str, int], tuple[tuple[float, float, float], float, str | None]] = {}
    for g in recipe.groups:
        p = g.placement
        if template is not None:
            for name in p.spawn:
                try:
                    template.spawn(name)
                except UnknownNameError as exc:
                    raise RecipeError(exc.message, file=recipe.source, line=g.line, field=f"group {g.name!r}.spawn",
                                      hint=exc.hint) from None
            if p.spawn and len(p.spawn) < g.count and p.region is None:
                raise RecipeError(f"{len(p.spawn)} spawn points for {g.count} characters", file=recipe.source,
                                  line=g.line, field=f"group {g.name!r}.spawn",
                                  hint="name one spawn point per character, or add a region")
        for i in range(g.count):
            if template is None:
                places[(g.name, i)] = ((0.0, 0.0, 0.0), p.facing or 0.0, None)
            elif i < len(p.spawn):
                s = template.spawn(p.spawn[i])
                if s.name in used:
                    raise RecipeError(f"spawn point {s.name!r} is used twice", file=recipe.source, line=g.line,
                                      field=f"group {g.name!r}.spawn")
                used.add(s.name)
                taken.append((s.position[0], s.position[2]))
                places[(g.name, i)] = (s.position, s.facing if p.facing is None else p.facing, s.name)
            else:
                pending.append((g, i))
    return places, pending, used, taken


def _automatic_places(recipe: Recipe, template, pending, used: set, taken: list, places: dict) -> None:
    """Place the pending characters: on the scene's free spawn points in order, then (groups with a
    region, or when the spawn points run out) on seeded points of the region, apart from the others."""
    free = [s for s in template.spawns if s.name not in used]
    by_region: list[tuple[Group, int]] = []
    for g, i in pending:
        if g.placement.region is None and free:
            s = free.pop(0)
            taken.append((s.position[0], s.position[2]))
            places[(g.name, i)] = (s.position, s.facing if g.placement.facing is None else g.placement.facing,
                                   s.name)
        else:
            by_region.append((g, i))
    for gname in dict.fromkeys(g.name for g, _ in by_region):
        members = [(g, i) for g, i in by_region if g.name == gname]
        g = members[0][0]
        region = g.placement.region or template.region
        if region is None:
            raise RecipeError(f"group {g.name!r} needs {len(members)} more places than the scene's spawn points",
                              file=recipe.source, line=g.line,
                              hint=f"scene {template.name!r} has no [region]; give the group a region")
        pts = _region_points(region, len(members), g.placement.spacing, taken,
                             seed_from(recipe.name, g.name, "placement"), f"group {g.name!r}")
        for (g_, i), (x, z) in zip(members, pts):
            taken.append((x, z))
            places[(g_.name, i)] = ((round(float(x), 4), 0.0, round(float(z), 4)), g_.placement.facing or 0.0, None)


def input_face(job: CharacterJob, model, seed: int | None = None):
    """The face a character starts from: its ``face_file``, or a seeded face of its role."""
    import json

    if job.face_file:
        try:
            with open(job.face_file, "rb") as fh:
                raw = fh.read(MAX_FACE_BYTES + 1)
            if len(raw) > MAX_FACE_BYTES:
                raise CrowdgenError(f"input face file is larger than {MAX_FACE_BYTES} bytes", where=job.face_file)
            data = json.loads(raw.decode("utf-8"))
            if not isinstance(data, dict):
                raise TypeError(f"expected a JSON object, got {type(data).__name__}")
            face = Face.from_dict(data.get("face", data))
            if not 0.0 <= face.skin_tone <= 1.0:  # also refuses NaN
                raise CrowdgenError(f"skin_tone must be in [0, 1], got {face.skin_tone}", where=job.face_file)
        except CrowdgenError:
            raise
        except (OSError, ValueError, TypeError, AttributeError, KeyError, OverflowError, RecursionError) as exc:
            message = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc).splitlines()[0][:200]
            raise CrowdgenError(f"cannot read input face: {message}", where=job.face_file,
                                hint="an input face is the face.json of `crowdgen face random`") from None
        for name, beta in face.attributes.items():
            model.check_beta(name, beta)
        return face
    seed = job.seed if seed is None else seed
    return random_face(model, seed, **BY_NAME[job.role].sample(seed))
