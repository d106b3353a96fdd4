"""A facial rig: the 52 ARKit blend shapes, built for each character's own face.

Apple's ARKit face-tracking coefficients (``eyeBlinkLeft``, ``jawOpen``, ``mouthSmileLeft``,
``browDownLeft`` … ``tongueOut``) are the names engines, live-link tools and retargeting rigs
expect. Each shape here is made from MakeHuman's expression units for the face's ethnicity mix
(:func:`crowdgen.face.expressions.expression_delta`, the same units as the resting expression),
so it fits the character's identity:

* a bilateral unit is split into its left and right halves by a soft mask across the midline
  (the character's left is +x);
* the lips are split into upper and lower by the line through the mouth corners;
* the eye-look shapes turn each eyeball about its centre (25° down, 20° in/out/up);
* jaw side and forward shifts, mouth left/right and the cheek puff move a soft region mask
  (the face model's region falloffs) by a few millimetres;
* ``mouthClose`` undoes ``jawOpen`` on the lips only, so the two together close the lips over
  an open jaw, as ARKit's rig does.

The head has no tongue geometry yet: ``tongueOut`` is a stand-in (a slight jaw drop and
lower lip) so rigs that expect all 52 names bind; it is listed in :data:`STAND_INS`.
Offsets are in the head model's units (decimetres) at weight 1, shape (52, n, 3).
"""
from __future__ import annotations

import numpy as np

from crowdgen.face.expressions import expression_delta
from crowdgen.face.macro import Macro
from crowdgen.face.regions import REGIONS
from crowdgen.face.texture import smoothstep
from crowdgen.face.topology import vertex_normals

#: ARKit's 52 blend shapes, in Apple's order.
ARKIT_SHAPES = (
    "eyeBlinkLeft", "eyeLookDownLeft", "eyeLookInLeft", "eyeLookOutLeft", "eyeLookUpLeft", "eyeSquintLeft",
    "eyeWideLeft", "eyeBlinkRight", "eyeLookDownRight", "eyeLookInRight", "eyeLookOutRight", "eyeLookUpRight",
    "eyeSquintRight", "eyeWideRight", "jawForward", "jawLeft", "jawRight", "jawOpen", "mouthClose", "mouthFunnel",
    "mouthPucker", "mouthLeft", "mouthRight", "mouthSmileLeft", "mouthSmileRight", "mouthFrownLeft",
    "mouthFrownRight", "mouthDimpleLeft", "mouthDimpleRight", "mouthStretchLeft", "mouthStretchRight",
    "mouthRollLower", "mouthRollUpper", "mouthShrugLower", "mouthShrugUpper", "mouthPressLeft", "mouthPressRight",
    "mouthLowerDownLeft", "mouthLowerDownRight", "mouthUpperUpLeft", "mouthUpperUpRight", "browDownLeft",
    "browDownRight", "browInnerUp", "browOuterUpLeft", "browOuterUpRight", "cheekPuff", "cheekSquintLeft",
    "cheekSquintRight", "noseSneerLeft", "noseSneerRight", "tongueOut",
)
#: Shapes that stand in for geometry the head does not have.
STAND_INS = ("tongueOut",)

MIDLINE_BLEND_DM = 0.15  # the left/right masks cross over this far either side of x = 0
LIP_BLEND_DM = 0.04  # the upper/lower lip masks cross over this far about the mouth line
EYE_TURN_DEG = {"Down": 25.0, "In": 20.0, "Out": 20.0, "Up": 20.0}
JAW_SHIFT_DM = 0.06
MOUTH_SHIFT_DM = 0.06
CHEEK_PUFF_DM = 0.06
CHEEK_RAISE_DM = 0.03



def _rotation(axis: str, degrees: float) -> np.ndarray:
    a = np.radians(degrees)
    c, s = np.cos(a), np.sin(a)
    if axis == "x":
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def jaw_mask(model, vertices: np.ndarray | None = None) -> np.ndarray:
    """(n,) the soft jaw region of a head (``vertices``, default the model's neutral head): the
    jaw and chin regions' falloffs and the lower lip, faded out toward the mouth line (0 from
    0.05 dm above it), and the teeth below the mouth line (the lower row)."""
    v = model.v0 if vertices is None else np.asarray(vertices, dtype=np.float64)
    a = model.arrays
    y = v[:, 1]
    mouth_y = float(v[a["mouth_corner_vertices"].astype(np.int64), 1].mean())
    lower = 1.0 - smoothstep(0.5 + (y - mouth_y) / (2 * LIP_BLEND_DM))
    falloff = a["falloff"].astype(np.float64)
    region = {name: falloff[:, i] for i, name in enumerate(REGIONS)}
    mouth = region["mouth"] * (model.part == 0)
    below_mouth = smoothstep((mouth_y + 0.05 - y) / 0.25)
    jaw = np.maximum(np.maximum(region["jaw"], region["chin"]), mouth * lower) * below_mouth
    return np.where(model.part == 2, lower, jaw)  # the lower teeth go with the jaw


def arkit_deltas(model, macro: Macro, vertices: np.ndarray | None = None) -> np.ndarray:
    """(52, n, 3) offsets of :data:`ARKIT_SHAPES` at weight 1 for a face of this macro (its
    ethnicity mix picks the unit variants); ``vertices`` (n, 3), the face's own head, places the
    eyeballs' turning centres and the masks (default: the model's neutral head)."""
    v = model.v0 if vertices is None else np.asarray(vertices, dtype=np.float64)
    a = model.arrays
    unit = {}

    def u(name: str) -> np.ndarray:
        if name not in unit:
            unit[name] = expression_delta(model, {name: 1.0}, macro)
        return unit[name]

    x, y = v[:, 0], v[:, 1]
    left = smoothstep(0.5 + x / (2 * MIDLINE_BLEND_DM))[:, None]
    right = 1.0 - left
    mouth_y = float(v[a["mouth_corner_vertices"].astype(np.int64), 1].mean())
    upper = smoothstep(0.5 + (y - mouth_y) / (2 * LIP_BLEND_DM))[:, None]
    lower = 1.0 - upper
    falloff = a["falloff"].astype(np.float64)
    region = {name: falloff[:, i][:, None] for i, name in enumerate(REGIONS)}
    on_skin = (model.part == 0)[:, None]
    mouth = region["mouth"] * on_skin
    jaw = jaw_mask(model, v)[:, None]

    shapes: dict[str, np.ndarray] = {}
    for side, mask, unit_side in (("Left", left, "left"), ("Right", right, "right")):
        shapes[f"eyeBlink{side}"] = u(f"eye-{unit_side}-closure")
        shapes[f"eyeSquint{side}"] = u(f"eye-{unit_side}-slit")
        shapes[f"eyeWide{side}"] = u(f"eye-{unit_side}-opened-up")
        shapes[f"browDown{side}"] = u(f"eyebrows-{unit_side}-down")
        shapes[f"browOuterUp{side}"] = u(f"eyebrows-{unit_side}-extern-up")
        shapes[f"noseSneer{side}"] = u(f"nose-{unit_side}-elevation")
        shapes[f"mouthSmile{side}"] = mask * u("mouth-corner-puller")
        shapes[f"mouthFrown{side}"] = mask * u("mouth-depression")
        shapes[f"mouthDimple{side}"] = mask * (0.6 * u("mouth-retraction") + 0.3 * u("mouth-corner-puller"))
        shapes[f"mouthStretch{side}"] = mask * (u("mouth-retraction") + 0.4 * u("mouth-depression"))
        shapes[f"mouthPress{side}"] = mask * u("mouth-compression")
        shapes[f"mouthLowerDown{side}"] = mask * lower * u("mouth-depression-retraction")
        shapes[f"mouthUpperUp{side}"] = mask * u("mouth-upward-retraction")
        below_eye = smoothstep((float(a["anchor_eyes"][0, 1]) - y) / 0.2)[:, None]
        cheek_raise = mask * region["cheeks"] * on_skin * np.array([0.0, CHEEK_RAISE_DM, 0.0])
        shapes[f"cheekSquint{side}"] = 0.6 * below_eye * u(f"eye-{unit_side}-slit") + cheek_raise
        # eyeballs: turn about the eye's centre (left eye +x: "in" turns it toward −x)
        rows = a[f"eye_{unit_side}_vertices"].astype(np.int64)
        centre = v[rows].mean(axis=0)
        inward = -1.0 if side == "Left" else 1.0
        for look, (axis, sign) in {"Down": ("x", 1.0), "Up": ("x", -1.0), "In": ("y", inward),
                                   "Out": ("y", -inward)}.items():
            turned = (v[rows] - centre) @ _rotation(axis, sign * EYE_TURN_DEG[look]).T + centre
            d = np.zeros_like(v)
            d[rows] = turned - v[rows]
            shapes[f"eyeLook{look}{side}"] = d
    shapes["browInnerUp"] = u("eyebrows-left-inner-up") + u("eyebrows-right-inner-up")
    shapes["jawOpen"] = u("mouth-open")
    shapes["mouthClose"] = -mouth * u("mouth-open")
    shapes["jawForward"] = jaw * np.array([0.0, 0.0, JAW_SHIFT_DM])
    shapes["jawLeft"] = jaw * np.array([JAW_SHIFT_DM, 0.0, 0.0])
    shapes["jawRight"] = jaw * np.array([-JAW_SHIFT_DM, 0.0, 0.0])
    shapes["mouthLeft"] = mouth * np.array([MOUTH_SHIFT_DM, 0.0, 0.0])
    shapes["mouthRight"] = mouth * np.array([-MOUTH_SHIFT_DM, 0.0, 0.0])
    shapes["mouthFunnel"] = u("mouth-pursing")
    shapes["mouthPucker"] = u("mouth-protusion")
    shapes["mouthRollLower"] = -lower * u("mouth-eversion")
    shapes["mouthRollUpper"] = -upper * u("mouth-eversion")
    shapes["mouthShrugLower"] = lower * u("mouth-elevation")
    shapes["mouthShrugUpper"] = upper * u("mouth-elevation")
    normals = vertex_normals(v, model.triangles, fallback=np.array([0.0, 0.0, 1.0]))
    shapes["cheekPuff"] = region["cheeks"] * on_skin * normals * CHEEK_PUFF_DM
    shapes["tongueOut"] = 0.25 * u("mouth-open") + 0.5 * lower * u("mouth-depression-retraction")
    return np.stack([shapes[name] for name in ARKIT_SHAPES])

