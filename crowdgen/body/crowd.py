"""Bodies for the characters of a crowd build (``crowdgen build``).

Each character gets its body in the parent process, after its face is made (the
body never feeds back into the face, so the job cache stays face-only):

* the recipe's role word picks a body preset (:func:`body_role`); the preset is
  drawn with ``seed_from(character seed, "body")``, so the body is as stable as the
  character's name and seed (a variety resample of the face keeps it);
* the body macro is the character's input-face macro (gender, age, ethnicity,
  muscle, weight: the neck fit assumes face and body agree); the preset gives
  height, proportions and clothing, and the stance is :data:`CROWD_POSE`;
* the head is the synthesized head (``CharacterResult.vertices``) and the skin
  carries its albedo; given the character's appearance (``appearance_for(input face)``,
  what its renders used) the head is dressed as the renders are: hair mesh of its style,
  colour and seed on the head, skin texture with brows, lash lines and scalp painted in.

:func:`standing_point` puts a spawn point on the floor box under it (a recipe's
region points are at y = 0, the street pavement's top is 0.1 m).
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from crowdgen.body.model import build_body
from crowdgen.body.presets import ALIASES, ROLES, body_preset, role_from_text
from crowdgen.face.expressions import channel_deltas
from crowdgen.face.macro import Macro
from crowdgen.face.rig import ARKIT_SHAPES, arkit_deltas
from crowdgen.face.sampling import seed_from

#: The standing pose of crowd characters (arms relaxed at the sides).
CROWD_POSE = "idle"
#: Role words of the body presets whose gender is fixed, and their counterpart.
_OTHER_GENDER = {"man": "woman", "woman": "man", "boy": "girl", "girl": "boy", "old man": "old woman",
                 "old woman": "old man"}
#: A spawn point snaps to a floor top at most this far above or below it (metres).
FLOOR_SNAP_M = 0.3


def body_role(role_word: str, gender: float) -> str:
    """The body preset of a recipe role word, on the face's side of the gender line
    (a ``kid`` that is a girl gets the girl preset)."""
    word = role_word.lower().strip()
    role = ALIASES.get(word, word) if ALIASES.get(word, word) in ROLES else role_from_text(word)
    spec = ROLES[role]
    if spec.gender is not None and (spec.gender[0] >= 0.5) != (gender >= 0.5):
        role = _OTHER_GENDER.get(role, role)
    return role


def body_seed(seed: int) -> int:
    """The body's seed from the character's stable seed."""

    return seed_from(int(seed), "body")


def character_body(role_word: str, seed: int, macro: Macro, head_vertices: np.ndarray, albedo: np.ndarray | None,
                   *, face_model=None, model=None, pose: str = CROWD_POSE, appearance=None, outfit: str | None = None):
    """The rigged, clothed body of one crowd character (``seed``: the character's stable
    seed) around its synthesized head; ``appearance`` (``appearance_for(input face)``)
    gives it hair and the painted skin of its renders; ``outfit`` replaces the role's clothing."""
    return seeded_body(role_word, body_seed(seed), macro, head_vertices, albedo, face_model=face_model, model=model,
                       pose=pose, appearance=appearance, outfit=outfit)


def seeded_body(role_word: str, seed: int, macro: Macro, head_vertices: np.ndarray, albedo: np.ndarray | None,
                *, face_model=None, model=None, pose: str = CROWD_POSE, appearance=None, outfit: str | None = None):
    """:func:`character_body` given the body's own seed (``crowdgen:body:seed`` of a stage)."""

    role = body_role(role_word, macro.gender)
    preset = body_preset(role, seed, gender=macro.gender, pose=pose, outfit=outfit)
    params = replace(preset.body_params, muscle=None, weight=None)  # the face macro's muscle and weight
    body = build_body(macro, params, head_vertices, seed, albedo=albedo, face_model=face_model, model=model,
                      appearance=appearance)
    body.metrics.update(role=role, seed=int(seed))
    return body


def with_face_rig(body, face_model, macro: Macro, head_vertices: np.ndarray, resting: dict[str, float] | None = None):
    """The body with its face's blend shapes: the resting expression's channels at their weights
    (``resting``, channel → weight; ``crowdgen.face.expressions``) and the 52 ARKit shapes of its
    own face at 0 (``crowdgen.face.rig``), exported as named morph targets / BlendShapes."""
    resting = dict(resting or {})
    offsets = np.concatenate([channel_deltas(face_model, resting, macro),
                              arkit_deltas(face_model, macro, head_vertices)])
    return body.with_expression({**resting, **dict.fromkeys(ARKIT_SHAPES, 0.0)}, offsets)


def body_custom_data(body) -> dict:
    """The ``crowdgen:body`` customData of a stage character: preset role, body seed,
    clothing style, pose, standing height (metres) and, for a dressed head, its hair style."""
    data = {"role": body.metrics["role"], "seed": body.metrics["seed"], "clothing": body.clothing.style,
            "pose": body.params.pose, "heightM": round(float(body.metrics["height_m"]), 4)}
    if "hair" in body.metrics:
        data["hair"] = body.metrics["hair"]
    if "pushed_back_m" in body.metrics:  # seated: how far it slid back from its spot, what still touches
        data.update(pushedBackM=body.metrics["pushed_back_m"], penetrationM=body.metrics["penetration_m"])
    return data


def standing_point(template, position) -> tuple[float, float, float]:
    """``position`` with y on the top of the highest floor-like box under it (within
    :data:`FLOOR_SNAP_M`), so feet neither sink into a pavement nor float."""
    x, y, z = (float(v) for v in position)
    best = None
    for box in getattr(template, "boxes", ()):
        a, s = np.radians(box.yaw), np.asarray(box.size) / 2
        dx, dz = x - box.center[0], z - box.center[2]
        lx, lz = np.cos(a) * dx - np.sin(a) * dz, np.sin(a) * dx + np.cos(a) * dz  # into the box frame
        top = box.center[1] + s[1]
        if abs(lx) <= s[0] and abs(lz) <= s[2] and abs(top - y) <= FLOOR_SNAP_M:
            best = top if best is None else max(best, top)
    return (x, y if best is None else float(best), z)
