"""Scene templates (``scenes/*.toml``): environment boxes and named spawn points.

A template is data: ``[[box]]`` tables (name, center, size in metres, colour in
sRGB, yaw in degrees) and ``[[spawn]]`` tables (name, position on the floor,
facing = yaw in degrees, 0 faces +Z where the stage camera stands, and what the spot is
for: ``activity = "stand"`` (the default) or ``"sit"``, at a desk), plus floor regions
for characters without a spawn point: one ``[region]`` (x/z rectangle) or several named
``[[region]]`` tables, filled in order. Templates are found by name in the project's
``scenes/`` folder, or by path.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import tomllib

from crowdgen.errors import CrowdgenError, unknown_name
from crowdgen.recipe.parse import safe_path
from crowdgen.recipe.schema import NAME_RE, RecipeError

SCENES_DIR = Path(__file__).resolve().parents[2] / "scenes"
MAX_SCENE_BYTES = 1024 * 1024
MAX_BOXES = 500
MAX_SPAWNS = 1000
MAX_REGIONS = 64


@dataclass(frozen=True)
class Box:
    name: str
    center: tuple[float, float, float]
    size: tuple[float, float, float]
    colour: tuple[float, float, float] = (0.6, 0.6, 0.6)
    yaw: float = 0.0


#: What a spawn point is for, and the body pose a character placed there takes.
ACTIVITY_POSES = {"stand": "idle", "sit": "sit"}


@dataclass(frozen=True)
class Spawn:
    name: str
    position: tuple[float, float, float]
    facing: float = 0.0
    activity: str = "stand"  # one of ACTIVITY_POSES: a desk's spawn point is for sitting

    @property
    def pose(self) -> str:
        return ACTIVITY_POSES[self.activity]


@dataclass(frozen=True)
class Region:
    """A floor rectangle where characters without a spawn point stand."""

    name: str
    bounds: tuple[float, float, float, float]  # x_min, z_min, x_max, z_max (metres)


@dataclass(frozen=True)
class SceneTemplate:
    name: str
    boxes: tuple[Box, ...]
    spawns: tuple[Spawn, ...]
    regions: tuple[Region, ...] = ()  # filled in this order
    path: Path | None = None

    @property
    def region(self) -> tuple[float, float, float, float] | None:
        """The first region's bounds (the scene's main floor area), None without regions."""
        return self.regions[0].bounds if self.regions else None

    def spawn(self, name: str, where: str | None = None) -> Spawn:
        for s in self.spawns:
            if s.name == name:
                return s
        raise unknown_name(f"spawn point of scene {self.name!r}", name, [s.name for s in self.spawns], where=where)

    def named_region(self, name: str, where: str | None = None) -> Region:
        for r in self.regions:
            if r.name == name:
                return r
        raise unknown_name("scene region", name, [r.name for r in self.regions], where=where)


def recipe_scene(recipe, *, allow_outside: bool = False) -> SceneTemplate:
    """The template a recipe names; errors point at the recipe's ``scene`` line."""

    base = Path(recipe.source).resolve().parent if recipe.source else None
    try:
        return load_scene(recipe.scene, base=base, allow_outside=allow_outside)
    except CrowdgenError as exc:
        if isinstance(exc, RecipeError):
            raise
        raise RecipeError(exc.message + (f" ({exc.where})" if exc.where else ""), file=recipe.source,
                          line=recipe.scene_line, field="scene", hint=exc.hint) from None


def available_scenes() -> list[str]:
    return sorted(p.stem for p in SCENES_DIR.glob("*.toml"))


def _vec(value, n: int, what: str, where: str) -> tuple[float, ...]:
    if not isinstance(value, list) or len(value) != n or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
        raise CrowdgenError(f"{what} must be a list of {n} numbers, got {value!r}", where=where)
    out = tuple(float(v) for v in value)
    if not all(abs(v) < 1e4 for v in out):
        raise CrowdgenError(f"{what} values must be finite and below 10 km", where=where)
    return out


def _name(value, what: str, where: str) -> str:
    if not isinstance(value, str) or not NAME_RE.fullmatch(value):
        raise CrowdgenError(f"{what} must be a name of letters, digits, '-' or '_' starting with a letter, "
                            f"got {value!r}", where=where)
    return value


def parse_scene(data: dict, name: str, where: str, path: Path | None = None) -> SceneTemplate:
    """Validate a parsed template table."""
    allowed = {"name", "description", "box", "spawn", "region"}
    for key in data:
        if key not in allowed:
            raise unknown_name("scene key", key, allowed, where=where)
    boxes, spawns = [], []
    for key in ("box", "spawn"):
        if not isinstance(data.get(key, []), list):
            raise CrowdgenError(f"{key} must be written as [[{key}]] tables", where=where)
    for i, b in enumerate(data.get("box", [])[:MAX_BOXES + 1]):
        w = f"{where} box[{i}]"
        if not isinstance(b, dict):
            raise CrowdgenError("each [[box]] must be a table", where=w)
        size = _vec(b.get("size"), 3, "size", w)
        if min(size) <= 0:
            raise CrowdgenError("box size must be positive", where=w)
        colour = _vec(b.get("colour", [0.6, 0.6, 0.6]), 3, "colour", w)
        if not all(0 <= c <= 1 for c in colour):
            raise CrowdgenError("colour must be sRGB values in [0, 1]", where=w)
        boxes.append(Box(_name(b.get("name"), "box name", w), _vec(b.get("center"), 3, "center", w), size,
                         colour, float(_vec([b.get("yaw", 0.0)], 1, "yaw", w)[0])))
    for i, s in enumerate(data.get("spawn", [])[:MAX_SPAWNS + 1]):
        w = f"{where} spawn[{i}]"
        if not isinstance(s, dict):
            raise CrowdgenError("each [[spawn]] must be a table", where=w)
        activity = s.get("activity", "stand")
        if activity not in ACTIVITY_POSES:
            raise unknown_name("spawn activity", str(activity), ACTIVITY_POSES, where=f"{w}.activity")
        spawns.append(Spawn(_name(s.get("name"), "spawn name", w), _vec(s.get("position"), 3, "position", w),
                            float(_vec([s.get("facing", 0.0)], 1, "facing", w)[0]), activity))
    if len(boxes) > MAX_BOXES or len(spawns) > MAX_SPAWNS:
        raise CrowdgenError(f"a scene holds at most {MAX_BOXES} boxes and {MAX_SPAWNS} spawn points", where=where)
    for kind, items in (("box", boxes), ("spawn point", spawns)):
        names = [x.name for x in items]
        if len(set(names)) != len(names):
            raise CrowdgenError(f"duplicate {kind} name", where=where)
    return SceneTemplate(str(data.get("name", name)), tuple(boxes), tuple(spawns), _regions(data, where), path)


def _regions(data: dict, where: str) -> tuple[Region, ...]:
    """``[region]`` (one table, named "region" unless it has a name) or ``[[region]]`` (named tables)."""
    raw = data.get("region", [])
    tables = [raw] if isinstance(raw, dict) else raw
    if not isinstance(tables, list) or not all(isinstance(r, dict) for r in tables):
        raise CrowdgenError("regions are a [region] table or [[region]] tables with min and max", where=where)
    if len(tables) > MAX_REGIONS:
        raise CrowdgenError(f"a scene holds at most {MAX_REGIONS} regions", where=where)
    out = []
    for i, r in enumerate(tables):
        w = where if isinstance(raw, dict) else f"{where} region[{i}]"
        unknown = set(r) - {"name", "min", "max"}
        if unknown:
            raise unknown_name("region key", sorted(unknown)[0], ("name", "min", "max"), where=w)
        if "name" not in r and not isinstance(raw, dict):
            raise CrowdgenError("each [[region]] needs a name", where=w)
        lo, hi = _vec(r.get("min"), 2, "region.min", w), _vec(r.get("max"), 2, "region.max", w)
        if not (lo[0] < hi[0] and lo[1] < hi[1]):
            raise CrowdgenError("region.min must be below region.max", where=w)
        out.append(Region(_name(r.get("name", "region"), "region name", w), (lo[0], lo[1], hi[0], hi[1])))
    if len({r.name for r in out}) != len(out):
        raise CrowdgenError("duplicate region name", where=where)
    return tuple(out)


def load_scene(name_or_path: str, *, base: Path | None = None, allow_outside: bool = False) -> SceneTemplate:
    """A template by name (``scenes/<name>.toml``) or by ``.toml`` path (relative to ``base``).

    Paths must stay inside ``base`` or the project unless ``allow_outside``.
    """

    if name_or_path.endswith(".toml") or "/" in name_or_path:
        path = safe_path(name_or_path, base, allow_outside=allow_outside, what="scene template")
    else:
        path = SCENES_DIR / f"{name_or_path}.toml"
        if not path.is_file():
            raise unknown_name("scene template", name_or_path, available_scenes())
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise CrowdgenError(f"cannot read scene template: {exc.strerror}", where=str(path)) from exc
    if len(raw) > MAX_SCENE_BYTES:
        raise CrowdgenError(f"scene template is larger than {MAX_SCENE_BYTES} bytes", where=str(path))
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise CrowdgenError(f"malformed scene template: {exc}", where=str(path)) from exc
    return parse_scene(data, path.stem, str(path), path)
