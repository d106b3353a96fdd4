"""Recipe → one :class:`CharacterJob` per character, with stable names, seeds and places.

A character is named ``<group>-<index>`` and seeded with
``seed_from(recipe name, group name, index)`` (plus the recipe's and the group's ``seed`` salts
where they are not 0), so editing, adding or removing one group leaves every other
character's face unchanged. Placement: a group's named spawn points in order,
else its region, else the template's unused spawn points in template order,
else the template's region (seeded positions at least ``spacing`` apart).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from crowdgen.errors import CrowdgenError, UnknownNameError
from crowdgen.face import Face
from crowdgen.face.sampling import random_face, seed_from
from crowdgen.fileio import prim_name
from crowdgen.recipe.roles import BY_NAME
from crowdgen.recipe.parse import REGION_LIMIT
from crowdgen.recipe.schema import (MAX_CHARACTERS, MAX_FACE_BYTES, MAX_GROUP_COUNT, MAX_REGION_POINTS, Group, Recipe,
                                    RecipeError)

MAX_GROW_STEPS = 40  # grow = true: enlargements tried before giving up (each ×1.02 or more)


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


def character_seed(recipe: Recipe, group: str, index: int, salt: int = 0) -> int:
    """A character's seed: from the recipe's and group's names and its index, salted by the recipe's
    ``seed`` and its group's ``seed`` (``salt``) where they are not 0."""
    parts = (recipe.name, group, index) + ((recipe.seed,) if recipe.seed else ()) + (("group", salt) if salt else ())
    return seed_from(*parts)


def _grid(bounds, spacing: float, seed: int, error) -> np.ndarray:
    """A region's candidate places, (k, 2) x/z: a grid at ``spacing`` in a seeded order."""
    x0, z0, x1, z1 = bounds
    cells = (max(x1 - x0, 0.0) / spacing + 1) * (max(z1 - z0, 0.0) / spacing + 1)
    if cells > MAX_REGION_POINTS:
        raise error(f"about {cells:.3g} places at spacing {spacing:g} m (above the cap of {MAX_REGION_POINTS:,}) "
                    "would lie", "use a smaller region or a larger spacing")
    xs, zs = np.arange(x0 + spacing / 2, x1, spacing), np.arange(z0 + spacing / 2, z1, spacing)
    grid = np.stack(np.meshgrid(xs, zs), -1).reshape(-1, 2)
    return grid[np.random.default_rng(seed).permutation(len(grid))]


def _free(grid: np.ndarray, spacing: float, taken: np.ndarray) -> np.ndarray:
    """The grid points at least ``spacing`` from every taken point, in grid order. Grid points are
    ``spacing`` apart, so none of them can rule out another: one KD-tree query over the taken ones
    gives what a point-by-point greedy pass would."""
    if not len(taken) or not len(grid):
        return grid
    d, _ = cKDTree(taken).query(grid, distance_upper_bound=spacing)
    return grid[d >= spacing - 1e-9]


def _fill(regions, n: int, spacing: float, taken: np.ndarray, seeds: list[int], error) -> np.ndarray:
    """Up to ``n`` places (x, z) from ``regions`` in order (each a seeded grid), apart from ``taken``.
    ``error(problem, hint)`` makes the RecipeError for a region above the cap of places."""
    out = np.zeros((0, 2))
    for bounds, seed in zip(regions, seeds):
        if len(out) == n:
            break
        free = _free(_grid(bounds, spacing, seed, error), spacing, np.concatenate([taken, out]))
        out = np.concatenate([out, free[: n - len(out)]])
    return out


def _scaled(regions, factor: float):
    """``regions`` enlarged by ``factor`` about the centre of their bounding box: shapes and the
    gaps between them grow in proportion, so regions that did not overlap still do not."""
    b = np.asarray(regions, dtype=np.float64)
    centre = np.array([b[:, 0].min() + b[:, 2].max(), b[:, 1].min() + b[:, 3].max()]) / 2
    c = np.tile(centre, 2)
    return [tuple(float(v) for v in np.round(c + (r - c) * factor, 4)) for r in b]


def _region_places(regions, n: int, spacing: float, taken: np.ndarray, seeds: list[int], *, grow: bool,
                   error) -> np.ndarray:
    """``n`` places in ``regions``; with ``grow`` the regions are enlarged (deterministic steps,
    ×1.02 to ×4 in size each, from how many places were short) until they hold ``n``."""
    factor, scaled = 1.0, list(regions)
    for _ in range(MAX_GROW_STEPS):
        pts = _fill(scaled, n, spacing, taken, seeds, error)
        if len(pts) == n:
            return pts
        if not grow:
            raise error(f"only {len(pts)} of {n} characters fit at spacing {spacing:g} m",
                        "in a TOML recipe, set grow = true on the group to enlarge the region until it fits; or give "
                        "the group a larger region, lower its spacing or use fewer characters")
        factor *= float(np.clip(np.sqrt(n / max(len(pts), 1)) * 1.02, 1.02, 4.0))
        scaled = _scaled(regions, factor)
        if np.abs(scaled).max() > REGION_LIMIT:
            break
    raise error(f"{n} characters at spacing {spacing:g} m do not fit even grown to ±{REGION_LIMIT:g} m",
                "lower the spacing or use fewer characters")


def expand(recipe: Recipe, template=None) -> list[CharacterJob]:
    """The jobs of a recipe, in recipe order. ``template`` (a SceneTemplate) places them;
    without it every character stands at the origin."""
    for g in recipe.groups:
        if not 1 <= g.count <= MAX_GROUP_COUNT:
            raise RecipeError(f"count {g.count} is outside [1, {MAX_GROUP_COUNT}] (the cap per group)",
                              file=recipe.source, line=g.line, field=f"group {g.name!r}.count")
    if recipe.n_characters > MAX_CHARACTERS:
        raise RecipeError(f"{recipe.n_characters} characters is above the cap of {MAX_CHARACTERS} per recipe",
                          file=recipe.source, field="group", hint="split the crowd into several recipes")
    places, pending, used, taken = _named_places(recipe, template)
    if template is not None:
        _automatic_places(recipe, template, pending, used, taken, places)
    jobs: list[CharacterJob] = []
    for g in recipe.groups:
        for i in range(g.count):
            position, yaw, spawn = places[(g.name, i)]
            jobs.append(CharacterJob(
                name=f"{g.name}-{i}", group=g.name, index=i, seed=character_seed(recipe, g.name, i, g.seed),
                role=g.role,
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
    region, or when the spawn points run out) on seeded points of the group's region or the scene's
    regions in order, apart from the others."""
    free = [s for s in template.spawns if s.name not in used]
    by_region: dict[str, list[tuple[Group, int]]] = {}  # group name → its characters, in recipe order
    for g, i in pending:
        if g.placement.region is None and free:
            s = free.pop(0)
            taken.append((s.position[0], s.position[2]))
            places[(g.name, i)] = (s.position, s.facing if g.placement.facing is None else g.placement.facing,
                                   s.name)
        else:
            by_region.setdefault(g.name, []).append((g, i))
    placed = np.array(taken, dtype=np.float64).reshape(-1, 2)
    for members in by_region.values():
        g = members[0][0]
        regions = _group_regions(recipe, template, g, len(members))
        base = seed_from(recipe.name, g.name, "placement")  # the first region's, as with one region
        seeds = [base] + [seed_from(recipe.name, g.name, "placement", k) for k in range(1, len(regions))]

        def error(problem: str, hint: str, g=g) -> RecipeError:
            own = g.placement.region is not None
            where = "in its region" if own else f"in the regions of scene {template.name!r}"
            return RecipeError(f"{problem} {where}", file=recipe.source, line=g.line,
                               field=f"group {g.name!r}." + ("region" if own else "count"), hint=hint)

        pts = _region_places(regions, len(members), g.placement.spacing, placed, seeds, grow=g.placement.grow,
                             error=error)
        placed = np.concatenate([placed, pts])
        facing = g.placement.facing or 0.0
        for (g_, i), (x, z) in zip(members, pts.tolist()):
            places[(g_.name, i)] = ((round(x, 4), 0.0, round(z, 4)), facing, None)
    taken[:] = [tuple(p) for p in placed.tolist()]


def _group_regions(recipe: Recipe, template, g: Group, n: int) -> list[tuple[float, float, float, float]]:
    """The floor rectangles a group fills, in order: its own region (a rectangle or a scene region's
    name), else the scene's regions."""
    r = g.placement.region
    if isinstance(r, str):
        try:
            return [template.named_region(r).bounds]
        except UnknownNameError as exc:
            raise RecipeError(exc.message, file=recipe.source, line=g.line, field=f"group {g.name!r}.region",
                              hint=exc.hint) from None
    if r is not None:
        return [r]
    if not template.regions:
        raise RecipeError(f"group {g.name!r} needs {n} more places than the scene's spawn points",
                          file=recipe.source, line=g.line,
                          hint=f"scene {template.name!r} has no [region]; give the group a region")
    return [x.bounds for x in template.regions]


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
