"""A finished character made into its files: body (seated on its chair where its spot is for sitting),
levels of detail, face rig, clips, component layer, .glb files, record and report thumbnail.

:func:`assemble` is a pure step from one :class:`AssemblyTask` (the character's job, spec and
synthesis result) to an :class:`Assembled` (bytes by path and a few small records), so a build runs
it in worker processes (loky, Dask) beside one another; the build's own process only writes the bytes
and the stage. A worker keeps the face and body models, the renderer and the blend-shape asset it
loaded for its next task (:func:`_worker_parts`).
"""
from __future__ import annotations

import dataclasses
import functools
import json
import os
import time
from dataclasses import dataclass, field

import numpy as np
from PIL import Image

from crowdgen.blas import single_thread_blas
from crowdgen.body import load_body_model
from crowdgen.body.animation import CROWD_CLIPS, bvh_clip, idle_clip
from crowdgen.body.crowd import body_custom_data, character_body, standing_point, with_face_rig
from crowdgen.body.lod import lod_levels
from crowdgen.export.character import StageCharacter
from crowdgen.export.gltf import character_glb_bytes
from crowdgen.export.usd import ComponentLayer, component_layer
from crowdgen.export.usd_assets import BodyAsset
from crowdgen.face import load_face_model
from crowdgen.face.model import appearance_for
from crowdgen.jobs.seating import Seating, seat_character
from crowdgen.jobs.spec import CharacterResult, JobSpec, peak_rss_mb
from crowdgen.recipe.expand import CharacterJob
from crowdgen.render import FaceRenderer

#: Side (pixels) of the front render a report entry keeps for the contact sheet.
THUMBNAIL_SIZE = 112
#: Side of the front render made for a result that carries none (the preview job's).
FRONT_SIZE = 224


@dataclass
class BuiltCharacter:
    """One finished character of a build: its job, spec, synthesis result and body. The files that
    describe it are views of this one record: ``characters/<name>.json``, the USD customData and the
    report's row."""

    job: CharacterJob
    spec: JobSpec
    result: CharacterResult
    body: object  # crowdgen.body.Body
    cached: bool = False
    seating: Seating | None = None  # a seated character's chair and where it ended up
    template: object = None  # the scene template it stands in (its floor)
    lods: tuple = ()  # the body at levels of detail 1, 2 (crowdgen.body.lod)
    clips: tuple = ()  # its idle loop, then the crowd's extra clips (crowdgen.body.animation)

    @property
    def strength(self) -> str:
        return self.result.outcome.get("strength", {}).get("label", str(self.spec.strength))

    def record(self) -> dict:
        """``characters/<name>.json``: everything needed to rebuild the character (θ, face, placement)."""
        job, spec, result = self.job, self.spec, self.result
        return {"format": "crowdgen.character/1", "name": job.name, "group": job.group, "index": job.index,
                "role": job.role, "seed": spec.seed, "impressions": dict(job.impressions), "lambda": job.lam,
                "max_iterations": spec.max_iterations, "locked": dict(job.locked), "face": spec.face.to_dict(),
                "position": list(self.position), "yaw": job.yaw, "spawn": job.spawn, "pose": job.pose,
                "outfit": job.outfit,
                "scores_before": result.scores_before, "scores_after": result.scores_after,
                "identity_distance": result.identity_distance, "iterations": result.iterations,
                "cost_trace": result.cost_trace, "theta": [float(x) for x in result.theta],
                "theta_input": result.theta_input, "expression": result.expression,
                "reached": result.reached, **result.outcome}

    def custom_data(self) -> dict:
        """The ``crowdgen`` customData of the character's prim (``docs/usd.md``)."""
        job, res = self.job, self.result
        return {"impressions": dict(job.impressions), "seed": self.spec.seed, "scores": res.scores_after,
                "identityDistance": round(res.identity_distance, 6), "lambda": job.lam,
                "theta": f"characters/{job.prim_name}.json", "group": job.group, "role": job.role,
                "iterations": res.iterations, "reached": res.reached, "strength": self.strength,
                "levels": res.outcome.get("levels", {}), "expression": res.expression,
                "body": body_custom_data(self.body)}

    def report_entry(self, front: np.ndarray | None = None) -> dict:
        """The character as ``crowdgen.report.write_report`` and the validator's grading read it: no
        mesh or texture (a build keeps every entry), ``front`` a thumbnail of its front render."""
        job, res = self.job, self.result
        return {"name": job.name, "group": job.group, "role": job.role, "impressions": dict(job.impressions),
                "scores_before": res.scores_before, "scores_after": res.scores_after,
                "identity_distance": res.identity_distance, "iterations": res.iterations,
                "seconds": res.seconds, "cost_trace": res.cost_trace, "vertices": None, "texture": None,
                "worker": res.worker, "front": front, "cached": self.cached,
                "levels": res.outcome.get("levels", {}), "reached": res.reached,
                "gradable": res.theta_input is not None, "strength": self.strength}

    @property
    def position(self) -> tuple[float, float, float]:
        """Where the character stands or sits: its spot (on the floor under it), or where its chair
        slid back to."""
        return self.seating.position if self.seating is not None else standing_point(self.template, self.job.position)

    def stage_character(self) -> StageCharacter:
        return StageCharacter(self.job.prim_name, list(self.body.parts), self.position,
                              self.job.yaw, self.custom_data(), self.result.theta, body=self.body, lods=self.lods,
                              clips=self.clips)


@dataclass(frozen=True)
class AssemblySettings:
    """What a build makes of each character (the same for the whole crowd)."""

    usd_mode: str = "mesh"  # or "blendshapes": the layer references the shared body asset
    glb: bool = True  # glb/<name>.glb and its LOD files
    thumbnail: bool = True  # the report's front render
    scales: np.ndarray | None = None  # the blend-shape scales of the crowd (blend-shape mode)


@dataclass
class AssemblyTask:
    """One character to assemble (picklable: it travels to a worker)."""

    name: str
    job: CharacterJob
    spec: JobSpec
    result: CharacterResult
    template: object  # the scene template
    cached: bool
    settings: AssemblySettings


@dataclass
class Assembled:
    """A character assembled: its files by build-relative path and what the build's process keeps."""

    name: str  # the job's name
    layer: ComponentLayer  # its component layer and textures (bytes), and its placement
    files: dict[str, bytes]  # characters/<name>.json, glb/<name>.glb, glb/<name>_lod<k>.glb
    entry: dict  # its report entry (with a thumbnail)
    chairs: tuple = ()  # the boxes of the chair it sits on
    matrix: np.ndarray = field(default_factory=lambda: np.eye(4))  # its placement (scene.glb)
    body_seconds: float = 0.0  # making its body, LODs, rig, clips and chair
    seconds: float = 0.0  # the whole assembly
    worker: dict = field(default_factory=dict)  # pid and peak memory of the process that made it


def _seat(job: CharacterJob, body, template) -> Seating | None:
    """A seated character's chair, slid back from the furniture until clear (``crowdgen.jobs.seating``)."""
    if body.params.pose != "sit":
        return None
    points = np.concatenate([p.positions for p in body.posed_parts()])
    return seat_character(job.prim_name, points, body.metrics["seat_height_m"], standing_point(template, job.position),
                          job.yaw, template.boxes)


def build_character(j: CharacterJob, spec: JobSpec, res: CharacterResult, model, body_model, template, *,
                    cached: bool) -> BuiltCharacter:
    """One finished character: its body, levels of detail, clips and, where its spot is for sitting,
    its chair."""
    body = character_body(j.role, j.seed, spec.face.macro, res.vertices, res.texture, face_model=model,
                          model=body_model, appearance=appearance_for(spec.face), outfit=j.outfit, pose=j.pose)
    body = with_face_rig(body, model, spec.face.macro, res.vertices, res.expression)
    lods = lod_levels(body)
    clips = (idle_clip(body, j.seed), *(bvh_clip(body, name) for name in CROWD_CLIPS))
    seating = _seat(j, body, template)
    if seating is not None:
        body.metrics.update(pushed_back_m=seating.pushed_m, penetration_m=seating.penetration_m)
    return BuiltCharacter(j, spec, res, body, cached=cached, seating=seating, template=template, lods=lods,
                          clips=clips)


def glb_variants(ch: StageCharacter) -> list[tuple[str, StageCharacter]]:
    """``(suffix, character)`` of each ``glb/<name><suffix>.glb``: full detail, then ``_lod1``, ``_lod2``."""
    return [("", ch)] + [(f"_lod{level}", dataclasses.replace(ch, parts=list(lod.parts), body=lod, lods=()))
                         for level, lod in enumerate(ch.lods, 1)]


def thumbnail(result: CharacterResult, renderer) -> np.ndarray:
    """The front render (the one its scores were read from, else a fresh one) at
    :data:`THUMBNAIL_SIZE` pixels: what the report's contact sheet shows."""
    front = result.front if result.front is not None else renderer.render(result.vertices, result.texture).image
    image = Image.fromarray(np.ascontiguousarray(front)).resize((THUMBNAIL_SIZE, THUMBNAIL_SIZE), Image.LANCZOS)
    return np.asarray(image)


@functools.lru_cache(maxsize=1)
def _renderer() -> FaceRenderer:
    return FaceRenderer(load_face_model(), FRONT_SIZE)


@functools.lru_cache(maxsize=2)
def _body_asset(scales_bytes: bytes, shape: tuple) -> BodyAsset:
    scales = np.frombuffer(scales_bytes, dtype=np.float64).reshape(shape) if shape else None
    return BodyAsset(load_face_model(), scales=scales)


def body_asset(scales: np.ndarray | None) -> BodyAsset:
    """The blend-shape body asset of a crowd's ``scales`` (built once per process and crowd)."""
    if scales is None:
        return _body_asset(b"", ())
    scales = np.ascontiguousarray(scales, dtype=np.float64)
    return _body_asset(scales.tobytes(), scales.shape)


def assemble(task: AssemblyTask) -> Assembled:
    """Everything a build writes for one character, as bytes (see the module's docstring)."""
    with single_thread_blas():  # the same bytes in any process on any machine (BLAS threads round apart)
        return _assemble(task)


def _assemble(task: AssemblyTask) -> Assembled:
    t0 = time.perf_counter()
    model, body_model = load_face_model(), load_body_model()
    st = task.settings
    character = build_character(task.job, task.spec, task.result, model, body_model, task.template,
                                cached=task.cached)
    body_seconds = time.perf_counter() - t0
    ch = character.stage_character()
    asset = body_asset(st.scales) if st.usd_mode == "blendshapes" else None
    layer = component_layer(ch, asset)
    files = {f"characters/{ch.name}.json": (json.dumps(character.record(), indent=1) + "\n").encode()}
    if st.glb:
        for suffix, variant in glb_variants(ch):
            files[f"glb/{ch.name}{suffix}.glb"] = character_glb_bytes(variant)
    front = thumbnail(task.result, _renderer()) if st.thumbnail else None
    chairs = tuple(character.seating.chair) if character.seating is not None else ()
    return Assembled(task.name, layer, files, character.report_entry(front), chairs, ch.matrix, body_seconds,
                     time.perf_counter() - t0, {"pid": os.getpid(), "peak_rss_mb": peak_rss_mb()})
