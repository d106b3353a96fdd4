"""θ → rendered image I_θ → impression probabilities and identity descriptor.

The camera framing and the light are fixed for the whole optimisation of a face
(computed once from the input face), so scores change only because the face does.

Optional jitter averaging (``jitter=n``): the face is rendered ``n`` times, the
camera moved by a fixed pattern of sub- to 2-pixel shifts and the light turned
(±4°) and dimmed (±3 %) a little, and the descriptors of the ``n`` renders are averaged
before the classifier (the landmark geometry does not change under these shifts); the
scores are linear in the features, so this averages the scores. The renders share one prepared scene
(``FaceRenderer.render_many``) and the descriptors run as one batch. The pattern
is fixed, so an evaluation stays a deterministic function of θ.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from crowdgen.face.landmarks import FIVE_FROM_68
from crowdgen.face.model import FaceModel
from crowdgen.impression import IMPRESSION_TYPES, extract_features
from crowdgen.impression.calibration import load_calibration
from crowdgen.impression.features import FaceFeatures
from crowdgen.impression.geometry import geometry_features
from crowdgen.render import FaceRenderer, Framing, frame_face

#: The jitter pattern: (dx, dy) camera shifts in pixels and a light change per render
#: (rotation of the key light in degrees about the vertical and horizontal axes, intensity
#: factor). Shot 0 is the unjittered render.
JITTER_PATTERN = (
    (0.0, 0.0, 0.0, 0.0, 1.00),
    (1.0, -0.5, 4.0, 0.0, 0.97),
    (-0.5, 1.5, -4.0, 3.0, 1.03),
    (-1.5, -1.0, 0.0, -3.0, 1.00),
    (0.5, 2.0, 3.0, -2.0, 0.98),
    (2.0, 0.5, -3.0, 2.0, 1.02),
    (-2.0, 0.0, 2.0, 4.0, 0.99),
    (0.0, -2.0, -2.0, -4.0, 1.01),
)


def jittered_light(sh: np.ndarray, yaw_deg: float, pitch_deg: float, gain: float) -> np.ndarray:
    """SH light (3, 9) with its first-order (directional) part turned and the whole scaled."""
    out = np.array(sh, dtype=np.float64, copy=True)
    a, b = np.radians(yaw_deg), np.radians(pitch_deg)
    # order-1 coefficients are (y, z, x); turn the vector (x, y, z) they form
    for c in range(out.shape[0]):
        y, z, x = out[c, 1:4]
        x, z = x * np.cos(a) + z * np.sin(a), -x * np.sin(a) + z * np.cos(a)
        y, z = y * np.cos(b) + z * np.sin(b), -y * np.sin(b) + z * np.cos(b)
        out[c, 1:4] = (y, z, x)
    return out * gain


@dataclass
class Evaluation:
    probabilities: np.ndarray  # (8,) CG-relative, in IMPRESSION_TYPES order (what the cost uses)
    photo_probabilities: np.ndarray  # (8,) relative to the OMI photographs
    descriptor: np.ndarray  # (128,)
    predicted: dict  # OMI attributes predicted from the render (gender, age, …)
    image: np.ndarray
    landmarks: np.ndarray

    def scores(self) -> dict[str, float]:
        return {t: round(float(p), 6) for t, p in zip(IMPRESSION_TYPES, self.probabilities)}

    def photo_scores(self) -> dict[str, float]:
        return {t: round(float(p), 6) for t, p in zip(IMPRESSION_TYPES, self.photo_probabilities)}


@dataclass
class Timings:
    """Seconds spent in each stage (summed over evaluations)."""

    decode: float = 0.0
    render: float = 0.0  # rendering (all jittered shots)
    descriptor: float = 0.0  # face chips, the ResNet descriptor and landmark geometry
    features: float = 0.0  # impression heads, calibration, attribute regressors
    sampler: float = 0.0
    evaluations: int = 0
    extra: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {"decode_s": round(self.decode, 3), "render_s": round(self.render, 3),
                "descriptor_s": round(self.descriptor, 3),
                "features_s": round(self.features, 3), "sampler_s": round(self.sampler, 3),
                "evaluations": self.evaluations}


class FaceEvaluator:
    """Scores θ for one face; keeps the decoded texture to update only changed regions."""

    def __init__(self, model: FaceModel, impression_model, renderer: FaceRenderer, framing: Framing | None = None,
                 jitter: int = 1):
        if not 1 <= int(jitter) <= len(JITTER_PATTERN):
            raise ValueError(f"jitter must be between 1 and {len(JITTER_PATTERN)} renders, got {jitter}")
        self.model = model
        self.impression_model = impression_model
        self.renderer = renderer
        self.framing = framing
        self.jitter = int(jitter)
        self.calibration = load_calibration()
        self.timings = Timings()
        self._texture: np.ndarray | None = None
        self._theta: np.ndarray | None = None

    def fix_framing(self, theta: np.ndarray, appearance=None) -> Framing:
        """Fix the camera (and the character's appearance: hair, brows …) from the input face."""
        vertices, texture = self.model.decode(theta)
        self.framing = frame_face(self.model, vertices, texture=texture, appearance=appearance)
        return self.framing

    def shots(self) -> list[tuple[float, float, np.ndarray | None]]:
        """The (dx, dy, light) of each render an evaluation averages over."""
        base = self.renderer.sh
        return [(dx, dy, None if k == 0 else jittered_light(base, a, b, g))
                for k, (dx, dy, a, b, g) in enumerate(JITTER_PATTERN[: self.jitter])]

    def features(self, vertices: np.ndarray, texture: np.ndarray):
        """(mean features over the jittered renders, the unjittered render)."""
        t0 = time.perf_counter()
        results = self.renderer.render_many(vertices, texture, self.shots(), framing=self.framing)
        self.timings.render += time.perf_counter() - t0
        t0 = time.perf_counter()
        try:
            return self._features_of(results), results[0]
        finally:
            self.timings.descriptor += time.perf_counter() - t0

    def _features_of(self, results):
        if len(results) == 1:
            res = results[0]
            return extract_features(res.image, landmarks68=res.landmarks)
        import dlib  # noqa: PLC0415

        from crowdgen.impression.dlib_torch import descriptors  # noqa: PLC0415
        from crowdgen.impression.features import _shape  # noqa: PLC0415

        chips = [dlib.get_face_chip(r.image, _shape(dlib, r.landmarks[list(FIVE_FROM_68)]), size=150, padding=0.25)
                 for r in results]
        desc = descriptors(np.stack(chips)).mean(axis=0)
        res = results[0]
        lm = res.landmarks  # geometry features do not see the shifts; the lights do not move landmarks
        geometry = geometry_features(lm)
        lo, hi = np.floor(res.landmarks.min(0)), np.ceil(res.landmarks.max(0))
        return FaceFeatures(desc, lm, geometry, (int(lo[0]), int(lo[1]), int(hi[0]), int(hi[1])))

    def decode(self, theta: np.ndarray, changed_regions=None) -> tuple[np.ndarray, np.ndarray]:
        """Vertices and texture of θ, reusing the last texture when only some regions changed."""
        t0 = time.perf_counter()
        vertices = self.model.decode_geometry(theta)
        if self._texture is None or changed_regions is None:
            texture = self.model.decode_texture(theta)
        else:
            texture = self.model.decode_texture_regions(theta, changed_regions, self._texture.copy())
        self.timings.decode += time.perf_counter() - t0
        return vertices, texture

    def accept(self, theta: np.ndarray, texture: np.ndarray) -> None:
        """Remember the accepted state's texture for incremental decoding."""
        self._theta, self._texture = theta, texture

    def evaluate_arrays(self, vertices: np.ndarray, texture: np.ndarray) -> Evaluation:
        if self.framing is None:
            self.framing = frame_face(self.model, vertices, texture=texture)
        feats, res = self.features(vertices, texture)
        t1 = time.perf_counter()
        type_scores = np.asarray(self.impression_model.type_scores(feats), dtype=np.float64)
        photo = np.asarray(self.impression_model.probabilities(feats), dtype=np.float64)
        probs = self.calibration.probabilities(type_scores)
        predicted = self.impression_model.predict_attributes(feats)
        t2 = time.perf_counter()
        self.timings.features += t2 - t1
        self.timings.evaluations += 1
        return Evaluation(probs, photo, feats.descriptor, {k: float(v) for k, v in predicted.items()}, res.image, res.landmarks)
