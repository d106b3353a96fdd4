"""An opened project: a recipe, its characters, each with its inputs, the face on screen and a history.

A character's synthesis is the job ``crowdgen build`` runs for it (:func:`Project.spec`: the same
seed, budget, impressions, strength and locks, from the same input face), so saving its inputs back
into the recipe (:meth:`Project.save`) makes the build reproduce it; the result also goes into the
character cache under the build's key. Files the studio writes: face files in ``faces/`` beside the
recipe (marked as the studio's; any other file is never replaced), the recipe itself (only on Save,
atomically, the previous text kept as ``<recipe>.studio-bak``).
"""
from __future__ import annotations

import dataclasses
import functools
import json
import threading
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable

import numpy as np

from crowdgen.errors import CrowdgenError
from crowdgen.export.gltf import glb_bytes
from crowdgen.face import load_face_model
from crowdgen.face.expressions import EXPRESSION_MODES, with_resting_expression
from crowdgen.face.model import appearance_for
from crowdgen.fileio import write_atomic
from crowdgen.impression import IMPRESSION_TYPES
from crowdgen.impression.labels import opposites_in
from crowdgen.jobs.assemble import AssemblySettings, AssemblyTask, assemble
from crowdgen.jobs.build import built_recipe, job_spec
from crowdgen.jobs.cache import ResultCache
from crowdgen.jobs.spec import CharacterResult, JobSpec, job_key, synthesis_job
from crowdgen.mesh import face_parts, part_sources
from crowdgen.recipe import expand, load_recipe
from crowdgen.recipe.expand import character_seed
from crowdgen.recipe.parse import parse_toml, validate_recipe
from crowdgen.recipe.scenes import recipe_scene
from crowdgen.recipe.schema import LAMBDA_RANGE, MAX_SEED, NAME_RE, WEIGHT_RANGE
from crowdgen.studio import edit, recipe_text
from crowdgen.synthesis.api import face_theta, locked_theta
from crowdgen.synthesis.targets import parse_strength

STUDIO_MARK = "crowdgen studio"
FACES_DIR = "faces"
BACKUP_SUFFIX = ".studio-bak"
#: Opened when no recipe is given: one character to edit (nothing to save into).
DEFAULT_PHRASE = "office: 1 person"


class UnknownCharacter(CrowdgenError):
    """A character name the recipe does not have (HTTP 404)."""


@dataclass
class Snapshot:
    """One state of a character: its inputs and the face on screen. ``result`` is the build's result for
    these inputs (None after an edit, until the next synthesis)."""

    inputs: edit.Inputs
    theta: np.ndarray
    expression: dict = field(default_factory=dict)
    moved: dict = field(default_factory=dict)  # attribute → β the synthesis moved it by (what sliders add)
    result: CharacterResult | None = None
    validator: dict | None = None  # type → the independent validator's change (SD) input → result
    label: str = ""
    betas: dict = field(default_factory=dict)  # the result's attribute βs as the search left them (locks included)


class Character:
    """A character of the recipe: its job, history (undo/redo) and what the page holds of its mesh."""

    def __init__(self, job, group_count: int, snapshot: Snapshot, seed_of: Callable[[int], int]):
        self.job, self.group_count = job, group_count
        self.seed_of = seed_of  # the group's seed salt → this character's seed
        self.original = snapshot.inputs  # as the recipe has it
        self.history, self.pos = [snapshot], 0
        self.appearance = appearance_for(snapshot.inputs.face)
        self.sent: dict | None = None  # head arrays the page holds (mesh deltas are against these)
        self.version = 0
        self.dragging: str | None = None  # the attribute whose drag is folded into the current entry
        self.built: tuple | None = None  # (snapshot, the build's files of it) of the last one assembled
        self.glb: tuple | None = None  # (snapshot, face .glb bytes, its head arrays) of the last head sent
        self.scored: tuple | None = None  # (snapshot, the 8 scores of its start face) once read

    @property
    def current(self) -> Snapshot:
        return self.history[self.pos]

    def push(self, snapshot: Snapshot) -> None:
        del self.history[self.pos + 1:]
        self.history.append(snapshot)
        self.pos = len(self.history) - 1

    def step(self, by: int) -> None:
        pos = self.pos + by
        if not 0 <= pos < len(self.history):
            raise CrowdgenError("nothing to " + ("undo" if by < 0 else "redo"), where=self.job.name)
        self.pos, self.dragging = pos, None

    @property
    def edited(self) -> bool:
        return self.current.inputs != self.original

    def job_for(self, inputs: edit.Inputs):
        """The character's recipe job with these inputs (what the build expands it to once saved)."""
        return replace(self.job, impressions=dict(inputs.impressions), lam=inputs.lam, strength=inputs.strength,
                       expression=inputs.expression, locked=tuple(sorted(inputs.locked.items())),
                       seed=self.seed_of(inputs.seed))


class Project:
    """The recipe opened in the studio and its characters (by name, in recipe order)."""

    def __init__(self, recipe: str | None = None, *, cache_dir=None, use_cache: bool = True):
        # a finished build opens the recipe it was made from; its characters come from the character cache
        self.recipe_changed_since_build = False
        if recipe is not None and Path(recipe).is_dir():
            path, self.recipe_changed_since_build = built_recipe(recipe)
            recipe = str(path)
        self.model = load_face_model()
        self.sources = part_sources(self.model)
        loaded = load_recipe(recipe if recipe is not None else DEFAULT_PHRASE)
        self.path = Path(loaded.source).resolve() if loaded.source else None
        self.root = self.path.parent if self.path else Path.cwd().resolve()
        self.cache = ResultCache(cache_dir) if use_cache else None
        self.lock = threading.RLock()  # the page's requests and the synthesis thread change characters
        self._open(loaded)

    def _open(self, recipe) -> None:
        self.recipe = validate_recipe(recipe)
        self.template = recipe_scene(self.recipe)
        groups = {g.name: g for g in self.recipe.groups}
        self.characters: dict[str, Character] = {}
        for job in expand(self.recipe, self.template):
            spec = job_spec(job, self.model, None)
            inputs = edit.Inputs(face=spec.face, locked=dict(spec.locked), impressions=dict(job.impressions),
                                 strength=job.strength, lam=job.lam, expression=job.expression,
                                 seed=groups[job.group].seed)
            cached = self.cache.get(job_key(spec, synthesis_job)) if self.cache is not None else None
            snap = self.result_snapshot(inputs, cached, label="built (from the cache)") if cached is not None \
                else self.input_snapshot(inputs, "opened")
            self.characters[job.name] = Character(job, groups[job.group].count, snap,
                                                  functools.partial(character_seed, self.recipe, job.group, job.index))

    # ------------------------------------------------------------------ states
    def input_snapshot(self, inputs: edit.Inputs, label: str) -> Snapshot:
        """The inputs' start face on screen (the locked attributes applied), not yet synthesized."""
        theta = locked_theta(self.model, face_theta(self.model, inputs.face), inputs.locked)
        return Snapshot(inputs, theta, label=label)

    def result_snapshot(self, inputs: edit.Inputs, result: CharacterResult, *, moved=None, validator=None,
                        label: str = "synthesized") -> Snapshot:
        moved = dict(moved or {})
        return Snapshot(inputs, np.asarray(result.theta, dtype=np.float64), dict(result.expression),
                        {k: v for k, v in moved.items() if k not in inputs.locked}, result, validator, label, moved)

    def character(self, name: str) -> Character:
        if name not in self.characters:
            raise UnknownCharacter(f"no character {name!r} in recipe {self.recipe.name!r}", where="character")
        return self.characters[name]

    def spec(self, ch: Character, inputs: edit.Inputs | None = None) -> JobSpec:
        """The job the build runs for ``ch`` with these inputs (default: its current ones)."""
        i = inputs or ch.current.inputs
        return JobSpec(name=ch.job.name, face=i.face, impressions=dict(i.impressions), lam=i.lam,
                       seed=ch.seed_of(i.seed),
                       max_iterations=ch.job.max_iterations, locked=tuple(sorted(i.locked.items())),
                       strength=i.strength, expression=i.expression)

    def vertices(self, ch: Character, snapshot: Snapshot | None = None, theta=None) -> np.ndarray:
        """Head vertices on screen (decimetres): a snapshot's θ, or ``theta`` with its expression."""
        s = snapshot or ch.current
        return with_resting_expression(self.model, self.model.decode_geometry(s.theta if theta is None else theta),
                                       s.inputs.face.macro, s.expression)

    def head_arrays(self, ch: Character, snapshot: Snapshot | None = None, theta=None, *,
                    keep_hair: bool = False) -> dict[str, np.ndarray]:
        """The head on screen as mesh rows (``keep_hair``: the hair as the page has it, during a drag)."""
        return edit.head_arrays(self.model, self.vertices(ch, snapshot, theta), ch.appearance, self.sources,
                                ch.sent if keep_hair else None)

    def direction(self, ch: Character, name: str) -> tuple[bytes, float]:
        """``(packed rows, the slider's β now)`` of geometry attribute ``name`` on the head on screen
        (:func:`crowdgen.studio.edit.attribute_direction`): what a drag of its slider moves, per unit β."""
        if name not in self.model.attribute_names:
            self._unknown(name)
        if self.model.attribute(name).kind != "geometry":
            raise CrowdgenError("only a geometry attribute moves the head linearly; a texture one is sent on "
                                "release", where=f"attribute {name!r}")
        theta = ch.current.theta
        delta = self.model.decode_geometry(theta + self.model.attribute_delta_theta(name)) - \
            self.model.decode_geometry(theta)
        rows = edit.attribute_direction(self.model, self.vertices(ch), delta,
                                        {k: v for k, v in self.sources.items() if k != "hair"})
        return edit.pack_rows(rows), edit.effective(ch.current.inputs, ch.current.moved, name)

    def head_parts(self, ch: Character, vertices: np.ndarray | None = None) -> list:
        """The head on screen as the toolkit's exported face parts (``crowdgen.mesh.face_parts``)."""
        vertices = self.vertices(ch) if vertices is None else vertices
        return face_parts(self.model, vertices, self.model.decode_texture(ch.current.theta), appearance=ch.appearance)

    def face_glb(self, ch: Character) -> bytes:
        """The head on screen as the toolkit exports a face (``crowdgen.mesh.face_parts`` → .glb); the
        page's mesh updates are deltas against it from here on."""
        s = ch.current
        if ch.glb is None or ch.glb[0] is not s:  # the same state asked again (another tab, a reload): kept
            vertices = self.vertices(ch)
            ch.glb = (s, glb_bytes(self.head_parts(ch, vertices)),
                      edit.head_arrays(self.model, vertices, ch.appearance, self.sources))
        ch.sent, ch.version = ch.glb[2], ch.version + 1
        return ch.glb[1]

    # ----------------------------------------------------------------- editing
    def set_attribute(self, ch: Character, name: str, value, *, commit: bool) -> tuple[Snapshot, float]:
        """Move one slider: the inputs and the face on screen (a drag is one history entry)."""
        if name not in self.model.attribute_names:
            self._unknown(name)
        value = edit.check_beta(name, value)
        s = ch.current
        inputs, d = edit.set_attribute(s.inputs, s.moved, name, value)
        theta = s.theta + d * self.model.attribute_delta_theta(name)
        new = Snapshot(inputs, theta, s.expression, s.moved, None, None, f"set {name}")
        if ch.dragging == name and s.label == new.label:
            ch.history[ch.pos] = new
        else:
            ch.push(new)
        ch.dragging = None if commit else name
        return new, edit.effective(inputs, new.moved, name)

    def set_lock(self, ch: Character, name: str, on: bool) -> Snapshot:
        if name not in self.model.attribute_names:
            self._unknown(name)
        if not isinstance(on, bool):
            raise CrowdgenError(f"locked must be true or false, got {on!r}", where=f"attribute {name!r}")
        s = ch.current
        inputs = edit.set_lock(s.inputs, s.moved, name, on)
        new = Snapshot(inputs, s.theta, s.expression, s.moved, s.result if inputs == s.inputs else None,
                       s.validator, f"{'lock' if on else 'unlock'} {name}")
        ch.push(new)
        ch.dragging = None
        return new

    def set_settings(self, ch: Character, data: dict) -> edit.Inputs:
        """Impression weights, strength, λ, expression from a request, checked; the face on screen stays."""
        i = ch.current.inputs
        weights = data.get("impressions", i.impressions)
        if not isinstance(weights, dict):
            raise CrowdgenError("must be an object type → weight", where="impressions")
        lo, hi = WEIGHT_RANGE
        clean = {}
        for t in list(i.impressions) + [t for t in IMPRESSION_TYPES if t not in i.impressions]:  # the recipe's order
            w = weights.get(t, 0)
            if isinstance(w, bool) or not isinstance(w, (int, float)) or not np.isfinite(w) or not 0 <= w <= hi:
                raise CrowdgenError(f"weight must be a number in [0, {hi:g}], got {w!r}", where=f"impressions.{t}")
            if w > lo:
                clean[t] = float(w)
        unknown = sorted(set(weights) - set(IMPRESSION_TYPES))
        if unknown:
            raise CrowdgenError(f"unknown impression type {unknown[0]!r}", where="impressions",
                                hint=f"types: {', '.join(IMPRESSION_TYPES)}")
        pair = opposites_in(clean)
        if pair:
            raise CrowdgenError(f"contradictory impressions {pair[0]!r} and {pair[1]!r} (opposites)",
                                where="impressions")
        strength = data.get("strength", i.strength)
        try:
            parse_strength(strength)
        except CrowdgenError as exc:
            raise CrowdgenError(exc.message, where="strength", hint=exc.hint) from None
        lam = data.get("lambda", i.lam)
        if isinstance(lam, bool) or not isinstance(lam, (int, float)) or not LAMBDA_RANGE[0] <= lam <= LAMBDA_RANGE[1]:
            raise CrowdgenError(f"must be a number in [{LAMBDA_RANGE[0]:g}, {LAMBDA_RANGE[1]:g}], got {lam!r}",
                                where="lambda")
        expression = data.get("expression", i.expression)
        if expression not in EXPRESSION_MODES:
            raise CrowdgenError(f"must be one of {', '.join(EXPRESSION_MODES)}, got {expression!r}",
                                where="expression")
        seed = data.get("seed", i.seed)
        if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= MAX_SEED:
            raise CrowdgenError(f"must be a whole number in [0, {MAX_SEED}], got {seed!r}", where="seed",
                                hint="0 seeds the character from its name alone; another number draws another chain")
        inputs = replace(i, impressions=clean, strength=strength, lam=float(lam), expression=expression, seed=seed)
        if inputs != i:
            s = ch.current
            ch.push(Snapshot(inputs, s.theta, s.expression, s.moved, None, s.validator, "settings"))
        return inputs

    def _unknown(self, name: str):
        raise CrowdgenError(f"unknown attribute {name!r}", where="attribute",
                            hint="the page lists them; so does `crowdgen attributes list`")

    # ----------------------------------------------------------------- outputs
    def files(self, ch: Character) -> dict[str, bytes]:
        """What ``crowdgen build`` writes for the current state, by build-relative path
        (``crowdgen.jobs.assemble.assemble``: ``characters/<name>.json``, ``glb/<name>.glb`` and its LOD
        files); an error when the face on screen is not a synthesis result of the current inputs (what a
        build would make of them is unknown until then). Runs on the studio's worker thread."""
        s = ch.current
        if s.result is None:
            raise CrowdgenError("this face is edited since the last synthesis: press Synthesize to make what "
                                "`crowdgen build` makes of it", where=ch.job.name)
        if ch.built is None or ch.built[0] is not s:
            task = AssemblyTask(ch.job.name, ch.job_for(s.inputs), self.spec(ch), s.result, self.template, False,
                                AssemblySettings(thumbnail=False))
            ch.built = (s, assemble(task).files)
        return ch.built[1]

    def character_glb(self, ch: Character, lod: int = 0) -> bytes:
        """``glb/<name>.glb`` (``lod`` 1, 2: ``_lod1``, ``_lod2``) exactly as ``crowdgen build`` writes it."""
        files = self.files(ch)
        path = f"glb/{ch.job.prim_name}{f'_lod{lod}' if lod else ''}.glb"
        if path not in files:
            levels = sum(1 for f in files if f.startswith("glb/"))
            raise CrowdgenError(f"level of detail must be 0 … {levels - 1}, got {lod}", where="lod")
        return files[path]

    def character_json(self, ch: Character) -> bytes:
        """``characters/<name>.json`` exactly as ``crowdgen build`` writes it."""
        return self.files(ch)[f"characters/{ch.job.prim_name}.json"]

    # -------------------------------------------------------------------- save
    def save(self) -> dict:
        """Write the edited characters' inputs into the recipe (face files, locks, targets), atomically,
        after checking that the new recipe expands every character to the job the studio has for it."""
        with self.lock:
            if self.path is None:
                raise CrowdgenError("nothing to save into: this session has no recipe file",
                                    hint="open one: crowdgen studio RECIPE.toml")
            edited = [ch for ch in self.characters.values() if ch.edited]
            if not edited:
                return {"saved": [], "recipe": str(self.path)}
            for ch in edited:
                if ch.group_count != 1:
                    raise CrowdgenError(f"{ch.job.name} is one of the {ch.group_count} characters of group "
                                        f"{ch.job.group!r}; a group's face and locks are shared",
                                        where=ch.job.name, hint="give the character a group of its own in the recipe")
            text = self.path.read_text(encoding="utf-8")
            new_text = self._converted(text)
            faces = {}
            index = {g.name: k for k, g in enumerate(self.recipe.groups)}
            for ch in edited:
                faces[ch.job.name] = rel = self._write_face(ch)
                new_text = recipe_text.set_group_keys(new_text, index[ch.job.group], self._group_keys(ch, rel))
            stem = self.path.stem if NAME_RE.fullmatch(self.path.stem) else "recipe"  # as load_recipe names it
            recipe = parse_toml(new_text, str(self.path), base=self.path.parent, default_name=stem)
            self._check_saved(recipe)
            backup = self.path.with_name(self.path.name + BACKUP_SUFFIX)
            write_atomic(backup, text.encode("utf-8"))
            write_atomic(self.path, new_text.encode("utf-8"))
            for ch in self.characters.values():
                ch.original = ch.current.inputs
            self.recipe = validate_recipe(recipe)
            jobs = {j.name: j for j in expand(self.recipe, self.template)}
            for name, ch in self.characters.items():
                ch.job = jobs[name]
            return {"saved": sorted(faces), "recipe": str(self.path), "backup": str(backup), "faces": faces}

    def _converted(self, text: str) -> str:
        """The recipe text with a phrase's groups written out as [[group]] tables (same names: same seeds)."""
        phrase_groups = [g for g in self.recipe.groups if g.line is None]
        if not phrase_groups:
            return text
        tables = []
        for g in phrase_groups:
            keys = {"name": g.name, "count": g.count, "role": g.role, "impressions": dict(g.impressions)}
            if g.strength is not None:
                keys["strength"] = g.strength
            tables.append(keys)
        return recipe_text.phrase_to_groups(text, self.recipe.scene, tables)

    def _group_keys(self, ch: Character, face_file: str) -> dict:
        i, job = ch.current.inputs, ch.job
        keys = {"face": face_file, "locked": dict(sorted(i.locked.items())), "impressions": dict(i.impressions)}
        if i.lam != job.lam or i.lam != self.recipe.lam:
            keys["lambda"] = i.lam
        if i.strength != job.strength or i.strength != "clear":
            keys["strength"] = i.strength
        if i.expression != job.expression or i.expression != "resting":
            keys["expression"] = i.expression
        if i.seed or ch.original.seed:
            keys["seed"] = i.seed
        return keys

    def _write_face(self, ch: Character) -> str:
        """``faces/<recipe>-<character>.json`` beside the recipe: the start face (a file the studio did
        not write is never replaced). Returns its path relative to the recipe's folder."""
        rel = f"{FACES_DIR}/{self.recipe.name}-{ch.job.name}.json"
        path = self.root / rel
        if path.exists():
            try:
                ours = json.loads(path.read_text(encoding="utf-8")).get("written_by") == STUDIO_MARK
            except (OSError, ValueError, AttributeError):
                ours = False
            if not ours:
                raise CrowdgenError("a file the studio did not write is in the way of a face file", where=str(path),
                                    hint="move it elsewhere, then save again")
        record = {"format": "crowdgen.face/1", "written_by": STUDIO_MARK, "character": ch.job.name,
                  "face": ch.current.inputs.face.to_dict()}
        write_atomic(path, (json.dumps(record, indent=1) + "\n").encode())
        return rel

    def _check_saved(self, recipe) -> None:
        """Refuse a saved recipe that would not give every character the job the studio has for it."""
        recipe = validate_recipe(recipe)
        jobs = {j.name: j for j in expand(recipe, recipe_scene(recipe))}
        if set(jobs) != set(self.characters):
            raise CrowdgenError("the saved recipe would name other characters; nothing was written",
                                where=str(self.path))
        for name, ch in self.characters.items():
            new, old = jobs[name], ch.job_for(ch.current.inputs)
            same_place = all(getattr(new, f) == getattr(old, f) for f in
                             ("seed", "role", "position", "yaw", "spawn", "pose", "outfit", "max_iterations"))
            if not same_place or job_spec(new, self.model, None).canonical() != self.spec(ch).canonical():
                raise CrowdgenError(f"the saved recipe would not rebuild {name} as shown; nothing was written",
                                    where=str(self.path))

    # ----------------------------------------------------------------- reports
    def summary(self) -> dict:
        return {"recipe": self.recipe.name, "file": str(self.path) if self.path else None,
                "scene": self.template.name, "can_save": self.path is not None,
                "boxes": [dataclasses.asdict(b) for b in self.template.boxes],
                "characters": [self.describe(ch) for ch in self.characters.values()]}

    def describe(self, ch: Character) -> dict:
        s, i = ch.current, ch.current.inputs
        values = {n: round(edit.effective(i, s.moved, n), 4) for n in
                  set(i.face.attributes) | set(i.locked) | set(s.moved)}
        r = s.result
        return {"name": ch.job.name, "prim_name": ch.job.prim_name, "group": ch.job.group, "role": ch.job.role,
                "seed": ch.seed_of(i.seed), "seed_salt": i.seed,
                "position": list(ch.job.position), "yaw": ch.job.yaw, "max_iterations": ch.job.max_iterations,
                "impressions": i.impressions, "strength": i.strength, "lambda": i.lam, "expression": i.expression,
                "values": {k: v for k, v in values.items() if v != 0.0}, "locked": i.locked,
                "synthesized": r is not None, "label": s.label, "edited": ch.edited,
                "saveable": ch.group_count == 1,
                "scores_before": r.scores_before if r else None, "scores_after": r.scores_after if r else None,
                "validator": s.validator, "result_betas": s.betas if r else None,
                "cost_trace": r.cost_trace if r else [], "iterations": r.iterations if r else 0,
                "reached": r.reached if r else None,
                "history": {"pos": ch.pos, "labels": [h.label for h in ch.history]}}

