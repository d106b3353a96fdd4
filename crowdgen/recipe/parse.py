"""Parse recipes: TOML files and the compact phrase form.

Phrase grammar (case-insensitive)::

    phrase  := [scene ":"] item ("," item)*
    item    := ["and" | "plus"] [count] (modifier? impression["-looking"])* [role]
    count   := digits | a | an | one … twenty | "a pair of" | "a couple of" | "a few"
    modifier:= very | really | extremely (weight 1.5) | slightly | somewhat | mildly (0.5)

e.g. ``office: 1 silly man, 1 smart woman, 1 confident boss`` or
``street: a boring-looking man, 2 smart hostile guards, plus 4 passers-by``.
Every error is a :class:`~crowdgen.recipe.schema.RecipeError` with file, line,
column and field.
"""
from __future__ import annotations

import math
import os
import re
import tomllib
from dataclasses import replace
from pathlib import Path

from crowdgen.body import clothing as clothing_mod
from crowdgen.errors import CrowdgenError, UnknownNameError, closest_names
from crowdgen.face import load_face_model
from crowdgen.face.catalogue import BETA_RANGE
from crowdgen.face.expressions import EXPRESSION_MODES
from crowdgen.fileio import prim_name
from crowdgen.impression.labels import IMPRESSION_TYPES, IMPRESSION_WORDS, lookup_impression, opposites_in
from crowdgen.impression.strength import parse_strength
from crowdgen.recipe import roles as roles_mod
from crowdgen.recipe.schema import (DEFAULT_ITERATIONS, DEFAULT_LAMBDA, DEFAULT_VARIETY, LAMBDA_RANGE, MAX_CHARACTERS,
                                    MAX_GROUP_COUNT, MAX_GROUPS, MAX_ITERATIONS, MAX_PHRASE_CHARS, MAX_RECIPE_BYTES,
                                    MAX_SEED, NAME_RE, WEIGHT_RANGE, Group, Placement, Recipe, RecipeError)

PROJECT_ROOT = Path(__file__).resolve().parents[2]
REGION_LIMIT = 1e4  # metres from the scene origin
MODIFIERS = {"very": 1.5, "really": 1.5, "extremely": 1.5, "slightly": 0.5, "somewhat": 0.5, "mildly": 0.5}
NUMBER_WORDS = {w: i for i, w in enumerate(
    "zero one two three four five six seven eight nine ten eleven twelve thirteen fourteen fifteen sixteen "
    "seventeen eighteen nineteen twenty".split())} | {"a": 1, "an": 1, "few": 3, "pair": 2, "couple": 2}
CONNECTORS = {"and", "plus", "also", "with"}
FILLERS = {"looking", "of"}
_PHRASE_CHARS = re.compile(r"[A-Za-z0-9 \t,;:'\-.]*")
_TOKEN = re.compile(r"[A-Za-z0-9.'\-]+")
TOP_KEYS = ("name", "scene", "phrase", "lambda", "seed", "max_iterations", "variety", "group")
GROUP_KEYS = ("name", "count", "role", "impressions", "strength", "expression", "outfit", "lambda",
              "max_iterations", "seed", "face", "locked", "spawn", "region", "spacing", "facing", "grow")
#: A phrase whose impression words all carry one kind of modifier asks for this strength.
MODIFIER_STRENGTH = {1.5: "strong", 0.5: "subtle"}


# ------------------------------------------------------------------ paths
def safe_path(value: str, base: Path | None, *, allow_outside: bool = False, what: str = "file") -> Path:
    """Resolve a path written in a recipe (relative to ``base``), refusing one that leaves
    ``base`` and the project (symlinks resolved) unless ``allow_outside``."""
    if not isinstance(value, str) or not value or "\x00" in value:
        raise CrowdgenError(f"invalid {what} path {value!r}")
    base = Path(base or Path.cwd()).resolve()
    path = (base / value).resolve()
    if not allow_outside and not any(path.is_relative_to(root) for root in (base, PROJECT_ROOT)):
        raise CrowdgenError(f"{what} path {value!r} leads outside the recipe's folder and the project",
                            hint="pass --allow-outside to use files elsewhere")
    if not path.is_file():
        raise CrowdgenError(f"{what} not found: {value!r}", where=str(path))
    return path


# --------------------------------------------------------------- locator
class Locator:
    """Line and column of keys in TOML source (tomllib keeps no positions)."""

    _header = re.compile(r"^\s*(\[\[?)\s*([A-Za-z0-9_.\-\" ]+?)\s*\]\]?")
    _key = re.compile(r"^\s*([A-Za-z0-9_\-]+|\"[^\"]*\")\s*=\s*")

    def __init__(self, text: str, file: str | None):
        self.file = file
        self.keys: dict[tuple, tuple[int, int]] = {}
        self.groups: list[int] = []
        table: tuple = ()
        for n, line in enumerate(text.splitlines(), 1):
            h = self._header.match(line)
            if h:
                name = h.group(2).replace('"', "")
                if h.group(1) == "[[" and name == "group":
                    self.groups.append(n)
                    table = (len(self.groups) - 1,)
                elif name.startswith("group.") and self.groups:
                    table = (len(self.groups) - 1, name.split(".", 1)[1])
                else:
                    table = (name,)
                continue
            k = self._key.match(line)
            if k:
                self.keys.setdefault(table + (k.group(1).strip('"'),), (n, k.end() + 1))

    def error(self, message: str, key: str | None = None, group: int | None = None, *,
              hint: str | None = None, column_offset: int | None = None) -> RecipeError:
        """A RecipeError placed at ``key`` (of group ``group``) in the source."""
        table = () if group is None else (group,)
        line = col = None
        if key is not None and table + (key,) in self.keys:
            line, col = self.keys[table + (key,)]
        elif group is not None and group < len(self.groups):
            line, col = self.groups[group], 1
        if column_offset is not None and col is not None:
            col += column_offset
        field = key if group is None else f"group[{group}]" + (f".{key}" if key else "")
        return RecipeError(message, file=self.file, line=line, column=col, field=field, hint=hint)


# ----------------------------------------------------------------- values
def _number(loc: Locator, value, key: str, group: int | None, lo: float, hi: float, *, integer: bool = False,
            low_open: bool = False):
    kind = "an integer" if integer else "a number"
    if isinstance(value, bool) or not isinstance(value, (int, float)) or (integer and not isinstance(value, int)):
        raise loc.error(f"must be {kind}, got {value!r}", key, group)
    if not math.isfinite(value) or value < lo or value > hi or (low_open and value <= lo):
        bound = f"({lo:g}, {hi:g}]" if low_open else f"[{lo:g}, {hi:g}]"
        raise loc.error(f"{value!r} is outside {bound}", key, group,
                        hint="see the documented caps in docs/recipes.md" if value > hi else None)
    return int(value) if integer else float(value)


def _name(loc: Locator, value, key: str, group: int | None) -> str:
    if not isinstance(value, str) or not NAME_RE.fullmatch(value):
        raise loc.error(f"must be a name of up to 48 letters, digits, '-' or '_' starting with a letter, "
                        f"got {value!r}", key, group)
    return value


impression_word = lookup_impression  # the one vocabulary (crowdgen.impression.labels)


def _check_opposites(impressions: dict[str, float]) -> str | None:
    pair = opposites_in(impressions)
    return f"contradictory impressions {pair[0]!r} and {pair[1]!r} (opposites) in one group" if pair else None


def _impressions(loc: Locator, value, group: int) -> dict[str, float]:
    if isinstance(value, list):
        value = {v: 1.0 for v in value} if all(isinstance(v, str) for v in value) else value
    if not isinstance(value, dict):
        raise loc.error("must be a table type = weight or a list of types", "impressions", group)
    out = {}
    for word, weight in value.items():
        t = impression_word(word)
        if t is None:
            raise _unknown_impression(loc, word, group)
        out[t] = out.get(t, 0.0) + _number(loc, weight, "impressions", group, *WEIGHT_RANGE, low_open=True)
    problem = _check_opposites(out)
    if problem:
        raise loc.error(problem, "impressions", group)
    return out


def _unknown_impression(loc: Locator, word: str, group: int | None, column_offset: int | None = None,
                        key: str = "impressions") -> RecipeError:
    near = closest_names(word.lower(), IMPRESSION_WORDS)
    hint = (f"did you mean {', '.join(repr(n) for n in near)}? " if near else "") + \
        f"impression types: {', '.join(IMPRESSION_TYPES)}"
    return loc.error(f"unknown impression word {word!r}", key, group, hint=hint, column_offset=column_offset)


def _unknown_role(loc: Locator, word: str, group: int | None, column_offset: int | None = None,
                  key: str = "role") -> RecipeError:
    try:
        roles_mod.get_role(word)
    except UnknownNameError as exc:
        return loc.error(f"unknown role word {word!r}", key, group, hint=exc.hint, column_offset=column_offset)
    raise AssertionError(word)  # pragma: no cover


# ----------------------------------------------------------------- phrase
def parse_phrase(text: str, *, loc: Locator | None = None, key: str | None = None,
                 base_column: int = 1) -> tuple[str | None, list[Group]]:
    """``(scene or None, groups)`` of a phrase. Columns in errors count from ``base_column``."""
    loc = loc or Locator("", None)
    line = loc.keys.get((key,), (None, None))[0] if key else None
    if key and line is not None:
        base_column = loc.keys[(key,)][1] + 1  # past the opening quote

    def err(message: str, pos: int, hint: str | None = None) -> RecipeError:
        return RecipeError(message, file=loc.file, line=line if key else 1, column=base_column + pos,
                           field=key or "phrase", hint=hint)

    if not isinstance(text, str):
        raise RecipeError(f"a phrase must be a string, got {text!r}", file=loc.file, field=key or "phrase")
    if len(text) > MAX_PHRASE_CHARS:
        raise err(f"phrase is longer than {MAX_PHRASE_CHARS} characters", 0)
    bad = _PHRASE_CHARS.match(text).end()
    if bad < len(text):
        raise err(f"unexpected character {text[bad]!r} in phrase", bad,
                  "a phrase holds words, numbers, commas and one 'scene:' prefix")
    scene = None
    start = 0
    m = re.match(r"\s*([A-Za-z][A-Za-z0-9_\-]*)\s*:", text)
    if m:
        scene, start = m.group(1).lower(), m.end()
    if ":" in text[start:]:
        raise err("only one 'scene:' prefix is allowed", text.index(":", start))
    groups: list[Group] = []
    for item in re.finditer(r"[^,;]+", text[start:]):
        if not item.group().strip():
            continue
        tokens = [(t.group(), start + item.start() + t.start()) for t in _TOKEN.finditer(item.group())]
        cut = [0] + [k for k in range(1, len(tokens) - 1) if tokens[k][0].lower() in CONNECTORS
                     and _is_count(tokens[k + 1][0].lower())] + [len(tokens)]
        for a, b in zip(cut, cut[1:]):
            if tokens[a:b]:
                groups.append(_phrase_item(tokens[a:b], err))
    if not groups:
        raise err("the phrase names no characters", start, "e.g. 'office: 1 silly man, 1 smart woman'")
    # unique group names: repeated descriptions get -2, -3, …
    seen: dict[str, int] = {}
    named = []
    for g in groups:
        seen[g.name] = seen.get(g.name, 0) + 1
        named.append(g if seen[g.name] == 1 else Group(**{**g.__dict__, "name": f"{g.name}-{seen[g.name]}"}))
    return scene, named


def _is_count(word: str) -> bool:
    return word.isdigit() or (word in NUMBER_WORDS and word not in ("few", "pair", "couple"))


def _phrase_item(tokens: list[tuple[str, int]], err) -> Group:
    """One group of a phrase (``2 very hostile guards``): count, impression words, role."""
    words = [w.lower().rstrip(".") for w, _ in tokens]
    count, i = _phrase_count(words, tokens, err)
    role, rest = _phrase_role([(words[k], tokens[k][1]) for k in range(i, len(words))], err)
    impressions = _phrase_impressions(rest, err)
    problem = _check_opposites(impressions)
    if problem:
        raise err(problem, tokens[0][1])
    name = "-".join(list(impressions) + [role.name.replace(" ", "-")])
    # "very hostile": one modifier on every type is the strength; mixed ones keep their relative weights
    kinds = set(impressions.values())
    strength = MODIFIER_STRENGTH.get(next(iter(kinds))) if len(kinds) == 1 else None
    if strength is not None:
        impressions = dict.fromkeys(impressions, 1.0)
    return Group(name=name, count=count, role=role.name, impressions=impressions, strength=strength)


def _phrase_count(words: list[str], tokens: list[tuple[str, int]], err) -> tuple[int, int]:
    """(count, index of the first word after it): a number, a number word, ``a pair of``; 1 if none."""
    i = 0
    while i < len(words) and words[i] in CONNECTORS:
        i += 1
    if i == len(words):
        raise err("expected a count and a role, e.g. '2 guards'", tokens[0][1])
    count = 1
    w, pos = words[i], tokens[i][1]
    if w.isdigit():
        count, i = int(w), i + 1
    elif w in NUMBER_WORDS:
        count, i = NUMBER_WORDS[w], i + 1
        if w in ("a", "an") and i < len(words) and words[i] in ("pair", "couple", "few"):
            count, i = NUMBER_WORDS[words[i]], i + 1
        if i < len(words) and words[i] == "of":
            i += 1
    elif re.fullmatch(r"[-+]?\d+(\.\d*)?", w):
        raise err(f"count must be a whole number, got {w!r}", pos)
    if count <= 0:
        raise err(f"count must be at least 1, got {count}", pos)
    if count > MAX_GROUP_COUNT:
        raise err(f"count {count} is above the cap of {MAX_GROUP_COUNT} characters per group", pos,
                  "see the documented caps in docs/recipes.md")
    return count, i


def _phrase_role(rest: list[tuple[str, int]], err):
    """(the role the last words name, the words before them); ``person`` when no role word ends the
    group, unless the last word is neither a role, an impression nor a modifier (then an error)."""
    for n in range(min(roles_mod.MAX_ROLE_WORDS, len(rest)), 0, -1):
        phrase = " ".join(x for x, _ in rest[-n:])
        if phrase in roles_mod.ROLE_WORDS:
            return roles_mod.ROLE_WORDS[phrase], rest[:-n]
    if rest and impression_word(rest[-1][0]) is None and rest[-1][0] not in MODIFIERS | dict.fromkeys(FILLERS):
        word, at = rest[-1]
        try:
            roles_mod.get_role(word)
        except UnknownNameError as exc:
            hint = exc.hint
            near = closest_names(word, IMPRESSION_WORDS)
            if near and not closest_names(word, roles_mod.ROLE_WORDS):
                hint = f"did you mean {', '.join(repr(x) for x in near)}?"
            raise err(f"unknown role word {word!r}", at, hint) from None
    return roles_mod.BY_NAME["person"], rest


def _phrase_impressions(rest: list[tuple[str, int]], err) -> dict[str, float]:
    """Impression type → weight of the impression words (a modifier weights the word after it)."""
    impressions: dict[str, float] = {}
    weight = 1.0
    for word, at in rest:
        if word in MODIFIERS:
            weight = MODIFIERS[word]
            continue
        if word in CONNECTORS or word in FILLERS:
            continue
        t = impression_word(word)
        if t is None:
            near = closest_names(word, IMPRESSION_WORDS)
            hint = (f"did you mean {', '.join(repr(x) for x in near)}? " if near else "") + \
                f"impression types: {', '.join(IMPRESSION_TYPES)}"
            raise err(f"unknown impression word {word!r}", at, hint)
        impressions[t] = impressions.get(t, 0.0) + weight
        weight = 1.0
    return impressions


# -------------------------------------------------------------------- TOML
def _toml_error(exc: tomllib.TOMLDecodeError, file: str | None) -> RecipeError:
    text = str(exc)
    m = re.search(r"\(at line (\d+), column (\d+)\)", text)
    if m:
        return RecipeError("malformed TOML: " + text[: m.start()].strip(), file=file, line=int(m.group(1)),
                           column=int(m.group(2)))
    m = re.search(r"\(at end of document\)", text)
    return RecipeError("malformed TOML: " + (text[: m.start()].strip() if m else text), file=file)


def parse_toml(text: str, file: str | None = None, *, base: Path | None = None,
               allow_outside: bool = False, default_name: str = "recipe") -> Recipe:
    """A recipe from TOML text (``file`` names it in messages; paths are relative to ``base``)."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise _toml_error(exc, file) from None
    loc = Locator(text, file)
    for key in data:
        if key not in TOP_KEYS:
            near = closest_names(key, TOP_KEYS)
            raise loc.error(f"unknown key {key!r}", key,
                            hint=(f"did you mean {near[0]!r}? " if near else "") + f"keys: {', '.join(TOP_KEYS)}")
    name = _name(loc, data.get("name", default_name), "name", None)
    scene = None
    groups: list[Group] = []
    if "phrase" in data:
        scene, groups = parse_phrase(data["phrase"], loc=loc, key="phrase")
    if "scene" in data:
        scene = _name(loc, data["scene"], "scene", None) if "/" not in str(data["scene"]) and not str(
            data["scene"]).endswith(".toml") else str(data["scene"])
    if scene is None:
        raise loc.error("a recipe needs a scene (scene = \"office\" or a 'scene:' phrase prefix)", "scene")
    lam = _number(loc, data.get("lambda", DEFAULT_LAMBDA), "lambda", None, *LAMBDA_RANGE)
    seed = _number(loc, data.get("seed", 0), "seed", None, 0, MAX_SEED, integer=True)
    iters = _number(loc, data.get("max_iterations", DEFAULT_ITERATIONS), "max_iterations", None, 0, MAX_ITERATIONS,
                    integer=True)
    variety = _number(loc, data.get("variety", DEFAULT_VARIETY), "variety", None, 0.0, 10.0)
    tables = data.get("group", [])
    if not isinstance(tables, list) or not all(isinstance(g, dict) for g in tables):
        raise loc.error("groups are written as [[group]] tables", "group")
    offset = len(groups)
    for k, g in enumerate(tables[: MAX_GROUPS + 1]):
        groups.append(_group(loc, g, k, base, allow_outside))
    scene_line = loc.keys.get(("scene",), loc.keys.get(("phrase",), (None,)))[0]
    return _finish(loc, Recipe(name=name, scene=scene, groups=tuple(groups), lam=lam, seed=seed, max_iterations=iters,
                               variety=variety, source=file, scene_line=scene_line), offset)


def _group(loc: Locator, g: dict, k: int, base: Path | None, allow_outside: bool) -> Group:
    for key in g:
        if key not in GROUP_KEYS:
            near = closest_names(key, GROUP_KEYS)
            raise loc.error(f"unknown key {key!r}", key, k,
                            hint=(f"did you mean {near[0]!r}? " if near else "") + f"keys: {', '.join(GROUP_KEYS)}")
    if "name" not in g:
        raise loc.error("every group needs a name", None, k)
    name = _name(loc, g["name"], "name", k)
    count = g.get("count", 1)
    if isinstance(count, int) and not isinstance(count, bool) and count <= 0:
        raise loc.error(f"count must be at least 1, got {count}", "count", k)
    count = _number(loc, count, "count", k, 1, MAX_GROUP_COUNT, integer=True)
    role = g.get("role", "person")
    if not isinstance(role, str) or role.strip().lower() not in roles_mod.ROLE_WORDS:
        raise _unknown_role(loc, str(role), k)
    role = roles_mod.ROLE_WORDS[role.strip().lower()].name
    impressions = _impressions(loc, g.get("impressions", {}), k)
    lam = _number(loc, g["lambda"], "lambda", k, *LAMBDA_RANGE) if "lambda" in g else None
    iters = _number(loc, g["max_iterations"], "max_iterations", k, 0, MAX_ITERATIONS,
                    integer=True) if "max_iterations" in g else None
    seed = _number(loc, g.get("seed", 0), "seed", k, 0, MAX_SEED, integer=True)
    face = None
    if "face" in g:
        try:
            face = str(safe_path(g["face"], base, allow_outside=allow_outside, what="input face"))
        except CrowdgenError as exc:
            raise loc.error(exc.message, "face", k, hint=exc.hint) from None
    locked = _locked(loc, g.get("locked", {}), k)
    strength = None
    if g.get("strength") is not None:
        try:
            parse_strength(g["strength"], where="strength")
        except CrowdgenError as exc:
            raise loc.error(exc.message, "strength", k, hint=exc.hint) from None
        strength = g["strength"]
    expression = g.get("expression")
    if expression is not None and expression not in EXPRESSION_MODES:
        raise loc.error(f"must be one of {', '.join(repr(m) for m in EXPRESSION_MODES)}, got {expression!r}",
                        "expression", k)
    outfit = g.get("outfit")
    if outfit is not None and (not isinstance(outfit, str) or outfit not in clothing_mod.STYLE_NAMES):
        near = closest_names(str(outfit), clothing_mod.STYLE_NAMES)
        raise loc.error(f"unknown outfit {outfit!r}", "outfit", k,
                        hint=(f"did you mean {near[0]!r}? " if near else "")
                        + f"outfits: {', '.join(clothing_mod.STYLE_NAMES)}")
    spawn = g.get("spawn", [])
    spawn = [spawn] if isinstance(spawn, str) else spawn
    if not isinstance(spawn, list) or not all(isinstance(s, str) for s in spawn):
        raise loc.error("must be a spawn point name or a list of them", "spawn", k)
    region = None
    if isinstance(g.get("region"), str):  # one of the scene's regions, by name (checked on expansion)
        region = _name(loc, g["region"], "region", k)
    elif "region" in g:
        r = g["region"]
        shape = "must be { min = [x, z], max = [x, z] } (metres) or the name of one of the scene's regions"
        ok = isinstance(r, dict) and set(r) == {"min", "max"} and all(
            isinstance(r.get(x), list) and len(r[x]) == 2 and all(
                isinstance(v, (int, float)) and not isinstance(v, bool) for v in r[x]) for x in ("min", "max"))
        if not ok:
            raise loc.error(shape, "region", k)
        if not all(math.isfinite(v) and abs(v) <= REGION_LIMIT for x in ("min", "max") for v in r[x]):
            raise loc.error(f"coordinates must be finite and within ±{REGION_LIMIT:g} m, got min {r['min']}, "
                            f"max {r['max']}", "region", k)
        if not (r["min"][0] < r["max"][0] and r["min"][1] < r["max"][1]):
            raise loc.error(f"min must be below max on both axes, got min {r['min']}, max {r['max']}", "region", k)
        region = (float(r["min"][0]), float(r["min"][1]), float(r["max"][0]), float(r["max"][1]))
    spacing = _number(loc, g.get("spacing", 0.8), "spacing", k, 0.1, 20.0)
    facing = _number(loc, g["facing"], "facing", k, -360.0, 360.0) if "facing" in g else None
    grow = g.get("grow", False)
    if not isinstance(grow, bool):
        raise loc.error(f"must be true or false, got {grow!r}", "grow", k)
    return Group(name=name, count=count, role=role, impressions=impressions, lam=lam, max_iterations=iters,
                 face=face, locked=locked, strength=strength, expression=expression, outfit=outfit, seed=seed,
                 placement=Placement(tuple(spawn), region, spacing, facing, grow),
                 line=loc.groups[k] if k < len(loc.groups) else None)


def _locked(loc: Locator, value, k: int) -> tuple[tuple[str, float], ...]:
    """``{ attribute = β }``: attributes set to β and kept fixed (names checked against the face model)."""

    if not isinstance(value, dict):
        raise loc.error("must be a table attribute = β, e.g. { \"mouth-angles-up\" = 0.3 }", "locked", k)
    if not value:
        return ()

    names = load_face_model().attribute_names
    out = []
    for name, beta in sorted(value.items()):
        if name not in names:
            near = closest_names(name, names)
            raise loc.error(f"unknown attribute {name!r}", "locked", k,
                            hint=(f"did you mean {', '.join(repr(n) for n in near)}? " if near else "")
                            + "list them with `crowdgen attributes list`")
        out.append((name, _number(loc, beta, "locked", k, *BETA_RANGE)))
    return tuple(out)


def _finish(loc: Locator, recipe: Recipe, offset: int) -> Recipe:
    """Checks over the whole recipe: group caps and unique names."""
    if not recipe.groups:
        raise loc.error("the recipe has no groups ([[group]] tables or a phrase)", "group")
    if len(recipe.groups) > MAX_GROUPS:
        raise loc.error(f"more than {MAX_GROUPS} groups", "group")
    if recipe.n_characters > MAX_CHARACTERS:
        raise loc.error(f"{recipe.n_characters} characters is above the cap of {MAX_CHARACTERS} per recipe",
                        "group", hint="split the crowd into several recipes")
    seen: dict[str, int] = {}
    for k, g in enumerate(recipe.groups):
        key = prim_name(g.name)
        if key in seen:
            where = k - offset if k >= offset else None
            raise loc.error(f"group name {g.name!r} is used twice (or differs only by '-'/'_')", "name",
                            where, hint="give each group its own name")
        seen[key] = k
    return recipe


# --------------------------------------------------------- Python objects
def validate_recipe(recipe, *, allow_outside: bool = False) -> Recipe:
    """Check a :class:`Recipe` (built in Python, or parsed) exactly as a recipe file is checked:
    the same keys, ranges, vocabulary (synonyms, no opposites), roles, names, paths and caps.
    Returns it normalised (types for synonyms, roles by name); :class:`RecipeError` naming the
    field (``group[1].impressions``) otherwise. Paths are relative to the recipe file, or to the
    current folder for a recipe built in Python."""
    if not isinstance(recipe, Recipe):
        raise RecipeError(f"expected a crowdgen.recipe.Recipe, got {type(recipe).__name__}", field="recipe")
    loc = Locator("", recipe.source or "<Recipe>")
    base = Path(recipe.source).resolve().parent if recipe.source else Path.cwd()
    name = _name(loc, recipe.name, "name", None)
    scene = recipe.scene
    if not isinstance(scene, (str, os.PathLike)) or not str(scene):
        raise loc.error(f"must be a scene name or a scene .toml path, got {scene!r}", "scene")
    scene = str(scene) if ("/" in str(scene) or str(scene).endswith(".toml")) else _name(loc, scene, "scene", None)
    lam = _number(loc, recipe.lam, "lambda", None, *LAMBDA_RANGE)
    seed = _number(loc, recipe.seed, "seed", None, 0, MAX_SEED, integer=True)
    iters = _number(loc, recipe.max_iterations, "max_iterations", None, 0, MAX_ITERATIONS, integer=True)
    variety = _number(loc, recipe.variety, "variety", None, 0.0, 10.0)
    if not isinstance(recipe.groups, (tuple, list)):
        raise loc.error(f"must be a tuple of Group, got {type(recipe.groups).__name__}", "group")
    groups = []
    for k, g in enumerate(recipe.groups[: MAX_GROUPS + 1]):
        checked = _group(loc, _group_data(loc, g, k), k, base, allow_outside)
        groups.append(replace(checked, line=g.line))
    return _finish(loc, replace(recipe, name=name, scene=scene, groups=tuple(groups), lam=lam, seed=seed,
                                max_iterations=iters, variety=variety), 0)


def _group_data(loc: Locator, g, k: int) -> dict:
    """A :class:`Group` as the ``[[group]]`` table it stands for (what :func:`_group` checks)."""
    if not isinstance(g, Group):
        raise loc.error(f"must be a crowdgen.recipe.Group, got {type(g).__name__}", None, k)
    impressions = g.impressions
    if isinstance(impressions, str):
        impressions = [w for w in re.split(r"[+,]", impressions) if w.strip()]
    elif isinstance(impressions, tuple):
        impressions = list(impressions)
    data = {"name": g.name, "count": g.count, "role": g.role, "impressions": impressions}
    if g.lam is not None:
        data["lambda"] = g.lam
    if g.max_iterations is not None:
        data["max_iterations"] = g.max_iterations
    if g.strength is not None:
        data["strength"] = g.strength
    if g.expression is not None:
        data["expression"] = g.expression
    if g.outfit is not None:
        data["outfit"] = g.outfit
    if g.seed:
        data["seed"] = g.seed
    if g.face is not None:
        data["face"] = os.fspath(g.face) if isinstance(g.face, os.PathLike) else g.face
    try:
        data["locked"] = dict(g.locked)
    except (TypeError, ValueError):
        raise loc.error("must be a dict attribute → β (or pairs of them)", "locked", k) from None
    p = g.placement
    if not isinstance(p, Placement):
        raise loc.error(f"must be a crowdgen.recipe.Placement, got {type(p).__name__}", "placement", k)
    if p.spawn:
        data["spawn"] = p.spawn if isinstance(p.spawn, str) else list(p.spawn)
    if isinstance(p.region, str):
        data["region"] = p.region
    elif p.region is not None:
        r = p.region
        if not isinstance(r, (tuple, list)) or len(r) != 4:
            raise loc.error(f"must be (x_min, z_min, x_max, z_max) in metres, got {r!r}", "region", k)
        data["region"] = {"min": [r[0], r[1]], "max": [r[2], r[3]]}
    data["spacing"] = p.spacing
    if p.facing is not None:
        data["facing"] = p.facing
    if p.grow is not False:
        data["grow"] = p.grow
    return data


# ------------------------------------------------------------------ entry
def parse_text(text: str, file: str | None = None, **kw) -> Recipe:
    """TOML if the text has ``key =`` lines or ``[tables]``, else a phrase."""
    if re.search(r"^\s*(\[|[A-Za-z0-9_\-\"]+\s*=)", text, re.M):
        return parse_toml(text, file, **kw)
    scene, groups = parse_phrase(text.strip())
    if scene is None:
        raise RecipeError("a phrase needs a scene prefix, e.g. 'office: 1 silly man'", file=file, line=1, column=1,
                          field="phrase")
    return _finish(Locator("", file), Recipe(name=scene, scene=scene, groups=tuple(groups), source=file,
                                             scene_line=1), 0)


def load_recipe(arg: str, *, allow_outside: bool = False) -> Recipe:
    """A recipe from a file path (``.toml``) or a phrase given on the command line."""
    path = Path(arg)
    looks_like_file = arg.endswith(".toml") or (len(arg) < 4096 and "," not in arg and ":" not in arg and path.exists())
    if looks_like_file:
        if not path.is_file():
            raise RecipeError("no such recipe file", file=arg,
                              hint="give a .toml recipe or a phrase like 'office: 1 silly man, 1 smart woman'")
        try:
            size = path.stat().st_size
            if size > MAX_RECIPE_BYTES:
                raise RecipeError(f"recipe file is larger than {MAX_RECIPE_BYTES} bytes", file=arg)
            raw = path.read_bytes()
            text = raw.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise RecipeError(f"recipe is not UTF-8 text (byte {exc.start})", file=arg) from None
        except OSError as exc:
            raise RecipeError(f"cannot read recipe: {exc.strerror}", file=arg) from None
        stem = path.stem if NAME_RE.fullmatch(path.stem) else "recipe"
        return parse_toml(text, arg, base=path.resolve().parent, allow_outside=allow_outside, default_name=stem)
    return parse_text(arg)
