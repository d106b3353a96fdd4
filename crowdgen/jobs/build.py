"""``crowdgen build``: recipe → jobs → USD stage, glTF, report — all or nothing.

Output folder layout (see docs/usd.md)::

    scene.usda|usdc|usdz     the stage: each character a payload of its component layer
                             (usdz packs every layer and texture)
    characters/<name>.usdc   a character: rigged, clothed UsdSkel body, LOD variants, clips
    characters/<name>.json   θ, input face, seed, scores, cost trace of each character
    assets/looks.usdc        looks every character references (eyes, teeth; instanceable)
    body.usdc                shared body asset with the face blend shapes (blendshapes mode, not usdz)
    textures/                per-character skin PNGs, shared eye texture
    glb/<name>.glb, glb/<name>_lod1|2.glb, scene.glb (up to SCENE_GLB_MAX_CHARACTERS)
    report.md, contact_sheet.png, cost_curves.png, histograms.png, build.json

Characters are assembled and written one at a time as their results are read back (the main
process never holds the crowd's meshes; ``StoredResult``).

Everything is written into a staging folder inside the output folder and renamed
into place at the end; files of an earlier build that this one does not write are
removed: only those its ``build.json`` lists with their SHA-256, and only while they still
have that content (:mod:`crowdgen.export.outdir`, which also decides which folders a build
may write into and locks the folder while it does).

A build whose inputs all equal those of the build already in the folder (the
``build_key`` in its ``build.json``: every job's cache key, the layout, the options,
the export and body code and models) and whose files are all there writes nothing
and returns at once (``up_to_date``); ``force`` rebuilds anyway.
"""
from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import os
import resource
import shutil
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
from tqdm import tqdm

import crowdgen
from crowdgen.body import load_body_model
from crowdgen.body.model import default_model_path as body_model_path
from crowdgen.datacheck import warn_unusable
from crowdgen.errors import CrowdgenError, unknown_name
from crowdgen.export.gltf import SceneGlbWriter
from crowdgen.export.outdir import OutputDir, claim_output_dir, read_manifest, seal_manifest
from crowdgen.export.usd import CrowdStageWriter
from crowdgen.export.usd_assets import blend_shape_scales
from crowdgen.export.usd_stage import MODES, check_format
from crowdgen.face import load_face_model
from crowdgen.face.sampling import seed_from
from crowdgen.fileio import prim_name, write_files
from crowdgen.jobs.assemble import AssemblySettings, AssemblyTask, assemble, body_asset
from crowdgen.jobs.cache import ResultCache, decode_result, encode_result
from crowdgen.jobs.runner import RunReport, _worker_died_errors, check_n_jobs, map_tasks, run_jobs, worker_key
from crowdgen.jobs.spec import CharacterResult, Failure, JobSpec, job_key, model_versions, synthesis_job
from crowdgen.jobs.variety import VarietyNotes, check_crowd, variety_figures
from crowdgen.recipe.expand import expand, input_face
from crowdgen.recipe.parse import validate_recipe
from crowdgen.recipe.scenes import recipe_scene
from crowdgen.recipe.schema import MAX_ITERATIONS
from crowdgen.report import MAX_SHEET_FACES, sample, write_report
from crowdgen.synthesis.api import data_checks
from crowdgen.validation import validate_records
from crowdgen.validation.records import report as validation_report

MAX_VARIETY_ROUNDS = 3
MANIFEST = "build.json"
#: ``scene.glb`` (every character at full detail, ~1.6 MB each) is written up to this many characters;
#: a larger crowd has its per-character .glb files and the USD stage only (build.json says so).
SCENE_GLB_MAX_CHARACTERS = 200
SPILL_DIR = ".spill"  # in the staging folder: results of a build without a cache, until assembled
STAGING_PREFIX = ".build-staging-"  # + pid + random: ".build-staging-1234-k3j4h5g6"


@dataclass
class BuildOptions:
    n_jobs: int = 1
    scheduler: object = None  # "tcp://host:port", a distributed.Client or a cluster
    fmt: str = "usda"
    usd_mode: str = "mesh"
    max_iterations: int | None = None  # overrides the recipe's budgets
    cache_dir: str | os.PathLike | None = None
    use_cache: bool = True
    job_fn: Callable | None = None  # default: crowdgen.synthesis.synthesize
    glb: bool = True
    report: bool = True
    progress: bool = False
    allow_outside: bool = False
    max_retries: int = 2
    force: bool = False  # rebuild even when the folder already holds this exact build


@dataclass
class BuildSummary:
    out: Path
    stage: Path | None
    names: list[str]
    computed: list[str]
    cached: list[str]
    corrupt: list[str]
    failures: dict[str, str]
    variety: list[str]
    seconds: float
    run_seconds: float
    reports: list[RunReport] = field(default_factory=list)
    up_to_date: bool = False  # the folder already held this exact build: nothing was written

    @property
    def exit_code(self) -> int:
        """0 when every character was built, 1 when some failed."""
        return 1 if self.failures else 0


def job_spec(job, model, max_iterations: int | None, seed: int | None = None) -> JobSpec:
    """The spec :func:`build` runs for a character job (its input face, targets, budget, locks)."""
    seed = job.seed if seed is None else seed
    return JobSpec(name=job.name, face=input_face(job, model, seed), impressions=dict(job.impressions), lam=job.lam,
                   seed=seed, max_iterations=job.max_iterations if max_iterations is None else max_iterations,
                   locked=tuple(job.locked), strength=job.strength, expression=job.expression)


def recipe_specs(recipe, max_iterations: int | None = None, *, allow_outside: bool = False) -> list[JobSpec]:
    """The job specs of a recipe, in recipe order (what :func:`build` runs)."""
    recipe = validate_recipe(recipe, allow_outside=allow_outside)
    model = load_face_model()
    jobs = expand(recipe, recipe_scene(recipe, allow_outside=allow_outside))
    return [job_spec(j, model, max_iterations) for j in jobs]


def _grade(staging: Path, entries: list[dict]) -> dict | None:
    """The independent validator's reading of the characters with targets (re-rendered from their
    records): per entry ``validator`` (target → change in validator SD, rank among the 8 types), and
    the summary that build.json and report.md carry. None when no character has a target (or none
    records the face it started from, as the preview job's stand-ins do not)."""
    targeted = [e for e in entries if e["impressions"] and e["gradable"]]
    if not targeted:
        return None
    paths = [staging / "characters" / f"{prim_name(e['name'])}.json" for e in targeted]
    graded = validate_records(paths)
    for e, g in zip(targeted, graded):
        e["validator"] = {t: {"change": round(g["target_change"][t], 3), "rank": g["target_rank"][t]}
                          for t in g["target_rank"]}
    return validation_report(graded)["summary"]


#: code an output file depends on beyond the characters' job keys (which cover the synthesis,
#: render, impression code, the face model and the shipped data)
_EXPORT_CODE = ("export", "body", "mesh", "render", "recipe", "face", "fileio.py", "jobs/build.py",
                "jobs/assemble.py", "jobs/seating.py", "report.py", "validation")


def build_key(jobs, specs: dict, template, recipe, options: "BuildOptions", job_fn: Callable) -> str:
    """Content hash of everything a build's output files depend on."""
    root = Path(crowdgen.__file__).parent
    code = hashlib.sha256()
    for name in _EXPORT_CODE:
        target = root / name
        for f in (sorted(target.rglob("*.py")) if target.is_dir() else [target]):
            code.update(str(f.relative_to(root)).encode() + f.read_bytes())
    payload = {
        "format": 1,
        "jobs": [[j.name, job_key(specs[j.name], job_fn)] for j in jobs],
        "layout": [[j.name, j.prim_name, j.group, j.index, j.role, list(j.position), j.yaw, j.spawn, j.pose, j.outfit]
                   for j in jobs],
        "template": dataclasses.asdict(dataclasses.replace(template, path=None)),
        "recipe": {"name": recipe.name, "variety": recipe.variety},
        "options": {"fmt": options.fmt, "usd_mode": options.usd_mode, "glb": options.glb, "report": options.report,
                    "max_iterations": options.max_iterations},
        "code": code.hexdigest(), "versions": model_versions(), "body_model": body_model_path().name,
    }
    return hashlib.sha256(json.dumps(payload, sort_keys=True, default=str).encode()).hexdigest()


def _previous_build(folder: OutputDir, key: str) -> dict | None:
    """The manifest of the build in the folder if it is this exact, complete build with all its files unchanged."""
    manifest = folder.previous
    if manifest is None or manifest.get("build_key") != key or manifest.get("failures"):
        return None
    return manifest if all(folder.owns(f) for f in manifest["files"]) else None


def _remove_stale_staging(out: Path) -> None:
    """Remove staging folders left by builds that were killed (their process is gone)."""
    for folder in out.glob(STAGING_PREFIX + "*"):
        pid = folder.name[len(STAGING_PREFIX):].split("-")[0]
        if not pid.isdigit() or int(pid) == os.getpid():
            continue
        try:
            os.kill(int(pid), 0)
        except ProcessLookupError:
            shutil.rmtree(folder, ignore_errors=True)
        except OSError:
            pass


def _publish(staging: Path, folder: OutputDir) -> list[str]:
    """Move every staged file into the folder; remove files of the previous build not rewritten.

    All or nothing: a file that would land outside ``out`` (a symlinked folder) is refused
    before anything moves; the previous build's files are kept as hard links in the staging
    folder until every new file is in place, and put back if a move fails (or is interrupted).
    """
    out = folder.path
    new = sorted(str(p.relative_to(staging)) for p in staging.rglob("*") if p.is_file())
    outside = [rel for rel in new if not folder.inside(rel)]
    if outside:
        raise CrowdgenError(f"output file {outside[0]!r} would be written outside the output directory "
                            f"(a symlinked folder or file in it)", where=str(out))
    folder.check_replace([rel for rel in new if rel != MANIFEST])  # the old manifest is the tool's by checksum
    stale = folder.stale(new)
    backup = staging / ".previous"
    done: list[tuple[str, bool]] = []  # (file, whether an earlier version was kept in backup)
    try:
        for rel in new:
            target = out / rel
            target.parent.mkdir(parents=True, exist_ok=True)
            kept = os.path.lexists(target) and not target.is_dir()
            if kept:
                (backup / rel).parent.mkdir(parents=True, exist_ok=True)
                try:
                    os.link(target, backup / rel, follow_symlinks=False)
                except OSError:  # no hard links here: a copy
                    shutil.copy2(target, backup / rel, follow_symlinks=False)
            os.replace(staging / rel, target)
            done.append((rel, kept))
    except BaseException:
        for rel, kept in reversed(done):  # put the previous build back
            try:
                if kept:
                    os.replace(backup / rel, out / rel)
                else:
                    (out / rel).unlink(missing_ok=True)
            except OSError:
                pass
        raise
    for rel in stale:  # each one inside the folder and unchanged (OutputDir.owns)
        (out / rel).unlink(missing_ok=True)
    return new


def check_options(o: BuildOptions) -> None:
    """Refuse options out of range (format, USD mode, budget, worker count) before any work."""

    check_format(o.fmt)
    if o.usd_mode not in MODES:
        raise unknown_name("USD mode", o.usd_mode, MODES)
    check_n_jobs(o.n_jobs)
    if o.max_iterations is not None and not 0 <= o.max_iterations <= MAX_ITERATIONS:
        raise CrowdgenError(f"--max-iterations must be in [0, {MAX_ITERATIONS}], got {o.max_iterations}")


def build(recipe, out: str | os.PathLike, options: BuildOptions | None = None, *, log=None) -> BuildSummary:
    """Build a recipe (a :class:`~crowdgen.recipe.Recipe`, checked as a recipe file is) into ``out``.

    ``out`` must be new, empty or an earlier build (``options.force``: any folder but the
    refused ones; :mod:`crowdgen.export.outdir`); it is locked while the build writes."""
    o = options or BuildOptions()
    t0 = time.perf_counter()
    check_options(o)
    recipe = validate_recipe(recipe, allow_outside=o.allow_outside)
    template = recipe_scene(recipe, allow_outside=o.allow_outside)
    jobs = expand(recipe, template)
    with claim_output_dir(out, manifest=MANIFEST, force=o.force) as folder:
        return _build_into(folder, recipe, template, jobs, o, t0, log)


def _build_into(folder: OutputDir, recipe, template, jobs, o: BuildOptions, t0: float, log) -> BuildSummary:
    """The build itself, into a claimed folder: jobs, variety, bodies, stage, glTF, report, manifest."""
    out = folder.path
    model = load_face_model()
    data_files = data_checks(model)
    warn_unusable(data_files)  # before any job: on stderr, and listed in build.json and report.md
    cache = ResultCache(o.cache_dir) if o.use_cache else None
    specs = {j.name: job_spec(j, model, o.max_iterations) for j in jobs}
    key = build_key(jobs, specs, template, recipe, o, o.job_fn or synthesis_job)
    previous = None if (o.force or not o.use_cache) else _previous_build(folder, key)
    if previous is not None:  # this exact build is already there
        return BuildSummary(out=out, stage=out / previous["stage"], names=[j.name for j in jobs], computed=[],
                            cached=[], corrupt=[], failures={}, variety=list(previous.get("variety", [])),
                            seconds=time.perf_counter() - t0, run_seconds=0.0, up_to_date=True)
    staging = _new_staging(out)
    try:
        store = _Store(cache, staging / SPILL_DIR)
        run_kw = dict(n_jobs=o.n_jobs, scheduler=o.scheduler, cache=cache, progress=o.progress,
                      max_retries=o.max_retries, log=log)
        results, failures, variety_notes, reports = _run_with_variety(jobs, specs, model, recipe, o,
                                                                      dict(run_kw, sink=store.keep))
        run_seconds = time.perf_counter() - t0
        built = [j for j in jobs if j.name in results]
        body_seconds = time.perf_counter()
        if built:  # built into the cache on first use (~10 s): here, once, before the workers load it
            load_body_model()
        body_seconds = time.perf_counter() - body_seconds
        stage_info = {"recipe": recipe.name, "scene": template.name, "mode": o.usd_mode}
        entries, seconds, stage, scene_glb, assembly = _export(staging, built, specs, results, reports, model,
                                                                     template, o, stage_info)
        shutil.rmtree(staging / SPILL_DIR, ignore_errors=True)  # not part of the build
        body_seconds += seconds
        export_seconds = time.perf_counter() - t0 - run_seconds
        report = reports[0]
        summary = {"recipe": recipe.name, **recipe_record(recipe, out),
                   "scene": template.name, "n_characters": len(jobs), "n_ok": len(built),
                   "n_computed": sum(len(r.computed) for r in reports), "n_cached": len(report.cached),
                   "backend": report.backend, "seconds": time.perf_counter() - t0, "run_seconds": run_seconds,
                   "export_seconds": export_seconds, "body_seconds": body_seconds, "stage": stage.name,
                   "usd_mode": o.usd_mode, "scene_glb": scene_glb, "failures": failures,
                   "variety": list(variety_notes), "crowd_variety": variety_notes.figures,
                   "not_reached": {e["name"]: {t: v for t, v in e["levels"].items() if not v["reached"]}
                                   for e in entries if not e["reached"]},
                   "data_files": [c.to_dict() for c in data_files],
                   # per character (body, layer, .glb files) and the processes that did it (peak MB each)
                   "assembly": assembly}
        if o.report:
            summary["validator"] = _grade(staging, entries)
            write_report(staging, model, entries, summary)
        summary["seconds"] = time.perf_counter() - t0
        manifest = _manifest(summary, key, reports, entries)
        files = sorted(str(p.relative_to(staging)) for p in staging.rglob("*") if p.is_file())
        (staging / MANIFEST).write_text(json.dumps(seal_manifest(manifest, staging, files), indent=1) + "\n")
        _publish(staging, folder)
    except OSError as exc:  # disk full, read-only or unwritable output: nothing of this build is left
        raise CrowdgenError(f"cannot write the build: {exc.strerror or exc}"
                            + (f" ({exc.filename})" if exc.filename else ""), where=str(out),
                            hint="the previous build in this folder, if any, is unchanged; finished characters "
                                 "are cached, so rerunning after freeing space redoes only the export") from exc
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return BuildSummary(out=out, stage=out / stage.name, names=[j.name for j in jobs],
                        computed=manifest["computed"], cached=report.cached, corrupt=report.corrupt,
                        failures=failures, variety=variety_notes, seconds=time.perf_counter() - t0,
                        run_seconds=run_seconds, reports=reports)


def _new_staging(out: Path) -> Path:
    """A fresh staging folder inside ``out`` (left-overs of killed builds removed first)."""
    _remove_stale_staging(out)
    try:
        return Path(tempfile.mkdtemp(prefix=f"{STAGING_PREFIX}{os.getpid()}-", dir=out))
    except OSError as exc:
        raise CrowdgenError(f"cannot write into the output directory: {exc.strerror or exc}", where=str(out)) from exc


def recipe_record(recipe, out: Path) -> dict:
    """Where the build's recipe is, for whoever opens the build (crowdgen studio): the file relative to the
    build folder and a digest of its text then (None for a recipe given as a phrase)."""
    if not recipe.source or not Path(recipe.source).is_file():
        return {"recipe_file": None, "recipe_sha256": None}
    path = Path(recipe.source).resolve()
    return {"recipe_file": Path(os.path.relpath(path, Path(out).resolve())).as_posix(),
            "recipe_sha256": hashlib.sha256(path.read_bytes()).hexdigest()}


def built_recipe(folder: str | os.PathLike) -> tuple[Path, bool]:
    """The recipe file a finished build in ``folder`` was made from, and whether its text has changed since
    (its characters then come back from the cache only where their inputs are the same)."""
    folder = Path(folder)
    manifest_path = folder / MANIFEST
    if not manifest_path.is_file():
        raise CrowdgenError("is a folder but not a finished build (no build.json)", where=str(folder),
                            hint="open a recipe .toml, or a folder `crowdgen build` wrote")
    manifest = read_manifest(manifest_path)  # None unless crowdgen wrote it (checksum verified)
    if manifest is None or manifest.get("format") != "crowdgen.build/1":
        raise CrowdgenError("is not a crowdgen build manifest (or was changed since the build wrote it)",
                            where=str(manifest_path))
    if "recipe_file" not in manifest:
        raise CrowdgenError("was written by an older crowdgen that did not record its recipe file",
                            where=f"{manifest_path}: recipe_file", hint="open the recipe itself, or build again")
    relative = manifest["recipe_file"]
    if relative is None:
        raise CrowdgenError(f"this build of {manifest.get('recipe')!r} was made from a phrase, not a recipe file",
                            where=f"{manifest_path}: recipe_file",
                            hint="open the phrase itself: crowdgen studio 'PHRASE'")
    path = (folder / relative).resolve()
    if not path.is_file():
        raise CrowdgenError(f"the recipe this build was made from is not there any more ({path})",
                            where=f"{manifest_path}: recipe_file", hint="open the recipe where it is now")
    changed = hashlib.sha256(path.read_bytes()).hexdigest() != manifest.get("recipe_sha256")
    return path, changed


def _manifest(summary: dict, key: str, reports, entries) -> dict:
    """build.json: the summary, the build key and what was computed, cached or found corrupt."""
    report = reports[0]
    return {"format": "crowdgen.build/1", **summary, "build_key": key,
            "computed": sorted(set().union(*[r.computed for r in reports])),
            "cached": report.cached, "corrupt_cache_entries": report.corrupt,
            "worker_peak_rss_mb": max([e["worker"].get("peak_rss_mb", 0) for e in entries if e["worker"]],
                                      default=None),
            # this process so far (the streamed export keeps it flat as the crowd grows)
            "main_peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
                                      / (1 << (20 if sys.platform == "darwin" else 10)))}  # bytes there, KiB here


def _run_with_variety(jobs, specs: dict, model, recipe, o: BuildOptions, run_kw: dict):
    """Run the jobs; resample (derived seeds) characters that came out too close to an earlier one.

    Returns ``(results, failures, variety notes, reports)``; ``specs`` is updated to the specs
    of the kept results. The notes (a list of str) carry the final crowd's closest pair and the
    characters resampled in ``figures`` (crowdgen.jobs.variety.VarietyNotes)."""
    report = run_jobs(list(specs.values()), o.job_fn, **run_kw)
    reports = [report]
    results, failures = dict(report.results), {n: f.message for n, f in report.failures.items()}
    variety_notes: list[str] = []
    check, resampled = None, set()
    for attempt in range(1, MAX_VARIETY_ROUNDS + 1):
        order = [j.name for j in jobs if j.name in results]
        check = check_crowd(order, [results[n] for n in order], recipe.variety)  # the whole crowd, ~1 s at 10,000
        close = check.close
        if not close:
            break
        by_name = {j.name: j for j in jobs}
        if attempt == MAX_VARIETY_ROUNDS:
            variety_notes += [f"{a} is still {d:.3f} from {b} (threshold {recipe.variety:g}) after "
                              f"{MAX_VARIETY_ROUNDS - 1} resamples" for a, b, d in close]
            break
        redo = []
        for a, b, d in close:
            variety_notes.append(f"{a} was {d:.3f} from {b}: resampled with a derived seed (round {attempt})")
            redo.append(job_spec(by_name[a], model, o.max_iterations, seed_from(by_name[a].seed, "variety", attempt)))
        again = run_jobs(redo, o.job_fn, **run_kw)
        reports.append(again)
        for spec in redo:
            if spec.name in again.results:  # a failed resample keeps the first result
                specs[spec.name], results[spec.name] = spec, again.results[spec.name]
                resampled.add(spec.name)
        variety_notes += [f"resampling {n} failed ({f.message}); kept its first face"
                          for n, f in again.failures.items()]
    return results, failures, VarietyNotes(variety_notes, variety_figures(check, resampled)), reports


@dataclass(frozen=True)
class StoredResult:
    """A finished character as a build keeps it while the crowd runs: what the variety check reads
    (θ, descriptor; a few KB) and the entry that holds the whole result, loaded again when the
    character is assembled, so the build never holds every character's meshes."""

    theta: np.ndarray
    descriptor: np.ndarray | None
    store: "ResultCache | _Spill"
    key: str
    worker: dict = field(default_factory=dict)  # the worker that computed it (CharacterResult.worker)

    def load(self) -> CharacterResult:
        result = self.store.get(self.key)
        if result is None:
            raise CrowdgenError(f"the stored result {self.key[:12]}… vanished or is corrupt",
                                where=str(self.store.folder),
                                hint="rerun the build: finished characters are recomputed or taken from the cache")
        return result


class _Spill:
    """Finished results written into the staging folder (no cache, or the cache could not take them):
    private to the build and removed before it publishes, so neither checksummed files nor fsync."""

    def __init__(self, folder: Path):
        self.folder = folder

    def put(self, key: str, result: CharacterResult) -> None:
        self.folder.mkdir(parents=True, exist_ok=True)
        (self.folder / f"{key}.npz").write_bytes(encode_result(result))

    def get(self, key: str) -> CharacterResult | None:
        try:
            return decode_result((self.folder / f"{key}.npz").read_bytes())
        except Exception:  # noqa: BLE001 - gone or unreadable: StoredResult.load says so
            return None


class _Store:
    """Where a build keeps its finished results: the result cache (the runner has just written the
    entry), else a spill folder in the staging folder."""

    def __init__(self, cache: ResultCache | None, spill: Path):
        self.cache, self.spill = cache, _Spill(spill)

    def keep(self, name: str, result: CharacterResult, key: str) -> StoredResult:
        store = self.cache
        if store is None or not store.has(key):  # no cache, or writing to it failed
            store = self.spill
            store.put(key, result)
        return StoredResult(result.theta, result.descriptor, store, key, dict(result.worker or {}))


def _assembly_tasks(built, specs: dict, results: dict, reports, template, settings: AssemblySettings):
    """The characters' assembly tasks in recipe order, each result read back only as its task is
    taken (a few at a time, never the crowd). Only the characters the report's contact sheet shows
    (:func:`crowdgen.report.sample`) make a thumbnail: a larger crowd would render and keep one per
    character for a sheet of :data:`~crowdgen.report.MAX_SHEET_FACES`."""
    on_sheet = {e["name"] for e in sample([{"name": j.name} for j in built], MAX_SHEET_FACES)}
    without = dataclasses.replace(settings, thumbnail=False)
    for j in built:
        res = results[j.name]
        res = res.load() if isinstance(res, StoredResult) else res
        yield AssemblyTask(j.name, j, specs[j.name], res, template, any(j.name in r.cached for r in reports),
                           settings if j.name in on_sheet else without)


def _export(staging: Path, built, specs: dict, results: dict, reports, model, template, o: BuildOptions,
            stage_info: dict):
    """Each finished character assembled (:func:`crowdgen.jobs.assemble.assemble`: body, seat, LODs,
    rig, clips, component layer, .glb files, record, thumbnail) on the build's workers (``n_jobs``
    loky processes or the Dask cluster; in this process for one job), its files written here as it
    comes back; then the stage (payloads of the layers, recipe order) and ``scene.glb`` (the
    characters' .glb files merged, recipe order). Returns ``(entries, seconds spent on bodies,
    stage path, what scene.glb holds, assembly figures: seconds per character, workers' peak MB)``."""
    scales = None
    if o.usd_mode == "blendshapes" and built:
        scales = blend_shape_scales(model, [results[j.name].theta for j in built])
    scene_glb = "every character" if o.glb and len(built) <= SCENE_GLB_MAX_CHARACTERS else None
    if o.glb and scene_glb is None:
        scene_glb = f"not written: {len(built)} characters > {SCENE_GLB_MAX_CHARACTERS} (see glb/<name>.glb)"
    settings = AssemblySettings(o.usd_mode, o.glb, o.report, scales)
    entries, chairs, matrices, worker_peaks, seconds = {}, {}, {}, {}, []
    body_seconds = 0.0
    order = [j.prim_name for j in built]
    with contextlib.ExitStack() as stack:
        asset = body_asset(scales) if o.usd_mode == "blendshapes" else None
        writer = stack.enter_context(CrowdStageWriter(staging, fmt=o.fmt, mode=o.usd_mode, asset=asset))
        bar = stack.enter_context(tqdm(total=len(built), desc="assembling", unit="char", disable=not o.progress,
                                       file=sys.stderr, dynamic_ncols=True))
        tasks = _assembly_tasks(built, specs, results, reports, template, settings)
        try:
            for name, done in map_tasks(assemble, tasks, n_jobs=o.n_jobs, scheduler=o.scheduler):
                if isinstance(done, Failure):
                    raise CrowdgenError(f"character {name} could not be assembled: {done.message}",
                                        where=name, hint="its result is cached: rerunning redoes only the export")
                writer.add_layer(done.layer)
                write_files(staging, done.files)
                entries[name], chairs[name], matrices[name] = done.entry, done.chairs, done.matrix
                worker_peaks[worker_key(done.worker)] = done.worker.get("peak_rss_mb", 0.0)
                body_seconds += done.body_seconds
                seconds.append(done.seconds)
                bar.update(1)
                del done
        except _worker_died_errors() as exc:
            raise CrowdgenError(f"a worker process died assembling the characters: {str(exc).splitlines()[0][:200]}",
                                hint="finished characters are cached: rerunning redoes only the export") from None
        boxes = tuple(box for j in built for box in chairs[j.name])  # the seated characters' chairs
        template = dataclasses.replace(template, boxes=template.boxes + boxes)
        written = writer.finish(template, stage_info, order=order)
        if scene_glb == "every character":
            with SceneGlbWriter(staging / "scene.glb") as glb:
                for j in built:
                    glb.add_glb((staging / "glb" / f"{j.prim_name}.glb").read_bytes(), matrices[j.name])
                glb.finish(template)
    stage = next(p for p in written if p.name.startswith("scene."))
    assembly = {"peak_rss_mb": {k: round(v) for k, v in sorted(worker_peaks.items())},
                "median_seconds": round(float(np.median(seconds)), 3) if seconds else None,
                "max_seconds": round(max(seconds), 3) if seconds else None}
    return [entries[j.name] for j in built], body_seconds, stage, scene_glb, assembly
