"""θ → rendered images I_θ → impression scores and identity descriptor.

The camera framing is fixed for the whole optimisation of a face (computed once from the
input face), so scores change only because the face does.

A face is read the way a viewer would read it, not through the mesh:

* **Several views** (``views``): the head turned a little (the first of
  :data:`VIEW_PATTERN`: front, ±7° yaw, …) under lights that differ a little; the features of
  the views are averaged (the heads are linear, so this averages the scores).
* **Landmarks found on the image** (``landmarks="detected"``): dlib's 68-point predictor
  runs on each render, started from the box the projected mesh points give; an edit that
  moves mesh vertices without the picture showing it moves nothing. ``"mesh"`` uses the
  projected vertices themselves (smooth in θ; the paper's setting).
* **An ensemble** (:mod:`crowdgen.impression.ensemble`): each member's type scores in SD
  units of the photographed population (``Evaluation.z``, members × types).

The renders of an evaluation share one prepared scene per view and the descriptors run as
one batch. The pattern is fixed, so an evaluation is a deterministic function of θ.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from crowdgen.face.landmarks import FIVE_FROM_68
from crowdgen.face.model import FaceModel
from crowdgen.impression import IMPRESSION_TYPES
from crowdgen.impression.calibration import load_calibration
from crowdgen.impression.dlib_torch import descriptors
from crowdgen.impression.ensemble import ScoreEnsemble
from crowdgen.impression.features import FaceFeatures, face_chip, landmarks_from_five
from crowdgen.impression.geometry import geometry_features
from crowdgen.render import FaceRenderer, Framing, frame_face

#: The views an evaluation averages: (head yaw in degrees, key light turned about the vertical
#: and horizontal axes in degrees, light intensity factor). View 0 is the plain front render.
#: The turned views keep the light on the head, so it falls differently in each picture, and
#: share one upload of the meshes; the last changes the light itself.
VIEW_PATTERN = (
    (0.0, 0.0, 0.0, 1.00),
    (-7.0, 0.0, 0.0, 1.00),
    (7.0, 0.0, 0.0, 1.00),
    (0.0, 6.0, -4.0, 0.97),
)
LANDMARK_SOURCES = ("detected", "mesh")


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
    z: np.ndarray  # (M, 8) each ensemble member's type scores in photo-population SD units
    probabilities: np.ndarray  # (8,) CG-relative probabilities of the first member (reported scores)
    photo_probabilities: np.ndarray  # (8,) relative to the OMI photographs
    descriptor: np.ndarray  # (128,) of the front view: the identity descriptor
    predicted: dict  # OMI attributes predicted from the renders (gender, age, …)
    image: np.ndarray  # the front view
    landmarks: np.ndarray  # (68, 2) of the front view, as read (detected or projected)

    def scores(self) -> dict[str, float]:
        return {t: round(float(p), 6) for t, p in zip(IMPRESSION_TYPES, self.probabilities)}

    def photo_scores(self) -> dict[str, float]:
        return {t: round(float(p), 6) for t, p in zip(IMPRESSION_TYPES, self.photo_probabilities)}

    def levels(self) -> dict[str, float]:
        """Type → the members' mean level in photo SD units."""
        return {t: round(float(v), 4) for t, v in zip(IMPRESSION_TYPES, self.z.mean(axis=0))}


@dataclass
class _Reading:
    """The views of one face as rendered and read: renders, 68 landmarks, descriptors (views, 128)."""

    results: list
    landmarks: list
    descriptors: np.ndarray


@dataclass
class Screening:
    """A face read on its front view alone (:meth:`FaceEvaluator.screen`)."""

    evaluation: Evaluation
    reading: _Reading


@dataclass
class Timings:
    """Seconds spent in each stage (summed over evaluations)."""

    decode: float = 0.0
    render: float = 0.0  # rendering (all views)
    descriptor: float = 0.0  # landmark detection, face chips, the ResNet descriptor and geometry
    features: float = 0.0  # impression heads, calibration, attribute regressors
    sampler: float = 0.0
    evaluations: int = 0  # on all the views
    screenings: int = 0  # on the front view alone (FaceEvaluator.screen)

    def as_dict(self) -> dict:
        return {"decode_s": round(self.decode, 3), "render_s": round(self.render, 3),
                "descriptor_s": round(self.descriptor, 3),
                "features_s": round(self.features, 3), "sampler_s": round(self.sampler, 3),
                "evaluations": self.evaluations, "screenings": self.screenings}


class FaceEvaluator:
    """Scores θ for one face; keeps the decoded texture to update only changed regions."""

    def __init__(self, model: FaceModel, ensemble: ScoreEnsemble, renderer: FaceRenderer,
                 framing: Framing | None = None,
                 views: int = 1, landmarks: str = "detected"):
        if not 1 <= int(views) <= len(VIEW_PATTERN):
            raise ValueError(f"views must be between 1 and {len(VIEW_PATTERN)}, got {views}")
        if landmarks not in LANDMARK_SOURCES:
            raise ValueError(f"landmarks must be one of {', '.join(LANDMARK_SOURCES)}, got {landmarks!r}")
        self.model = model
        self.ensemble = ensemble
        self.renderer = renderer
        self.framing = framing
        self.views = int(views)
        self.landmarks = landmarks
        self.calibration = load_calibration()
        self.timings = Timings()
        self._texture: np.ndarray | None = None

    def fix_framing(self, theta: np.ndarray, appearance=None) -> Framing:
        """Fix the camera (and the character's appearance: hair, brows …) from the input face."""
        vertices, texture = self.model.decode(theta)
        self.framing = frame_face(self.model, vertices, texture=texture, appearance=appearance)
        return self.framing

    def renders(self, vertices: np.ndarray, texture: np.ndarray, views: range | None = None) -> list:
        """One :class:`~crowdgen.render.RenderResult` per view (``views``: which of the pattern; all)."""
        base = self.renderer.sh
        views = range(self.views) if views is None else views
        shots = [(0.0, 0.0, None if gain == 1.0 and not (light_yaw or light_pitch)
                  else jittered_light(base, light_yaw, light_pitch, gain), yaw)
                 for yaw, light_yaw, light_pitch, gain in (VIEW_PATTERN[k] for k in views)]
        return self.renderer.render_many(vertices, texture, shots, framing=self.framing)

    def _read(self, vertices: np.ndarray, texture: np.ndarray, views: range) -> _Reading:
        """Render ``views`` and read each: its landmarks and its descriptor."""
        t0 = time.perf_counter()
        results = self.renders(vertices, texture, views)
        t1 = time.perf_counter()
        self.timings.render += t1 - t0
        if self.landmarks == "detected":
            lms = [landmarks_from_five(r.image, r.landmarks5) for r in results]
        else:
            lms = [np.asarray(r.landmarks, dtype=np.float64) for r in results]
        chips = [face_chip(r.image, lm[list(FIVE_FROM_68)]) for r, lm in zip(results, lms)]
        reading = _Reading(results, lms, descriptors(np.stack(chips)))
        self.timings.descriptor += time.perf_counter() - t1
        return reading

    def _combine(self, reading: _Reading) -> tuple[FaceFeatures, object, np.ndarray]:
        """(features averaged over the views read, with the front view's 68 landmarks; the front
        render; the front view's descriptor, which identity is measured on)."""
        lms, desc = reading.landmarks, reading.descriptors
        geometry = geometry_features(np.stack(lms)).mean(axis=0)
        front = lms[0]
        lo, hi = np.floor(front.min(0)), np.ceil(front.max(0))
        feats = FaceFeatures(desc.mean(axis=0), front, geometry, (int(lo[0]), int(lo[1]), int(hi[0]), int(hi[1])))
        return feats, reading.results[0], desc[0]

    def features(self, vertices: np.ndarray, texture: np.ndarray) -> tuple[FaceFeatures, object, np.ndarray]:
        """(features averaged over the views, with the front view's 68 landmarks as read; the front
        render; the front view's descriptor, which identity is measured on)."""
        return self._combine(self._read(vertices, texture, range(self.views)))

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

    def accept(self, texture: np.ndarray) -> None:
        """Remember the accepted state's texture for incremental decoding."""
        self._texture = texture

    def evaluate_arrays(self, vertices: np.ndarray, texture: np.ndarray) -> Evaluation:
        """The evaluation of a face on all the views."""
        if self.framing is None:
            self.framing = frame_face(self.model, vertices, texture=texture)
        return self._evaluation(self._read(vertices, texture, range(self.views)))

    def screen(self, vertices: np.ndarray, texture: np.ndarray) -> Screening:
        """The evaluation on the front view alone (a third of the cost at 3 views): the first stage of
        a delayed-acceptance step; :meth:`complete` adds the other views to it."""
        if self.framing is None:
            self.framing = frame_face(self.model, vertices, texture=texture)
        reading = self._read(vertices, texture, range(1))
        return Screening(self._evaluation(reading, screening=True), reading)

    def complete(self, screening: Screening, vertices: np.ndarray, texture: np.ndarray) -> Evaluation:
        """The all-views evaluation of the face ``screening`` read on its front view (the same
        numbers as :meth:`evaluate_arrays`; the front view is not rendered again)."""
        if self.views == 1:
            return screening.evaluation
        rest = self._read(vertices, texture, range(1, self.views))
        first = screening.reading
        reading = _Reading(first.results + rest.results, first.landmarks + rest.landmarks,
                           np.concatenate([first.descriptors, rest.descriptors]))
        return self._evaluation(reading)

    def _evaluation(self, reading: _Reading, screening: bool = False) -> Evaluation:
        feats, res, front_descriptor = self._combine(reading)
        t1 = time.perf_counter()
        main = self.ensemble.models[0]
        z = self.ensemble.z(feats)
        type_scores = np.asarray(main.type_scores(feats), dtype=np.float64)
        photo = np.asarray(main.probabilities(feats), dtype=np.float64)
        probs = self.calibration.probabilities(type_scores)
        predicted = main.predict_attributes(feats)
        self.timings.features += time.perf_counter() - t1
        if screening:
            self.timings.screenings += 1
        else:
            self.timings.evaluations += 1
        return Evaluation(z, probs, photo, front_descriptor, {k: float(v) for k, v in predicted.items()},
                          res.image, feats.landmarks68)
