"""θ → rendered image I_θ → impression probabilities and identity descriptor.

The camera framing and the light are fixed for the whole optimisation of a face
(computed once from the input face), so scores change only because the face does.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from crowdgen.face.model import FaceModel
from crowdgen.impression import IMPRESSION_TYPES, extract_features
from crowdgen.impression.calibration import load_calibration
from crowdgen.render import FaceRenderer, Framing, frame_face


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
    render: float = 0.0
    features: float = 0.0
    sampler: float = 0.0
    evaluations: int = 0
    extra: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {"decode_s": round(self.decode, 3), "render_s": round(self.render, 3),
                "features_s": round(self.features, 3), "sampler_s": round(self.sampler, 3),
                "evaluations": self.evaluations}


class FaceEvaluator:
    """Scores θ for one face; keeps the decoded texture to update only changed regions."""

    def __init__(self, model: FaceModel, impression_model, renderer: FaceRenderer, framing: Framing | None = None):
        self.model = model
        self.impression_model = impression_model
        self.renderer = renderer
        self.framing = framing
        self.calibration = load_calibration()
        self.timings = Timings()
        self._texture: np.ndarray | None = None
        self._theta: np.ndarray | None = None

    def fix_framing(self, theta: np.ndarray) -> Framing:
        self.framing = frame_face(self.model, self.model.decode_geometry(theta))
        return self.framing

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
            self.framing = frame_face(self.model, vertices)
        t0 = time.perf_counter()
        res = self.renderer.render(vertices, texture, framing=self.framing)
        t1 = time.perf_counter()
        feats = extract_features(res.image, landmarks68=res.landmarks)
        type_scores = np.asarray(self.impression_model.type_scores(feats), dtype=np.float64)
        photo = np.asarray(self.impression_model.probabilities(feats), dtype=np.float64)
        probs = self.calibration.probabilities(type_scores)
        predicted = self.impression_model.predict_attributes(feats)
        t2 = time.perf_counter()
        self.timings.render += t1 - t0
        self.timings.features += t2 - t1
        self.timings.evaluations += 1
        return Evaluation(probs, photo, feats.descriptor, {k: float(v) for k, v in predicted.items()}, res.image, res.landmarks)
