"""Impression scores of rendered faces I_θ (the optimiser's Cp and the descriptor for Cs).

A face (θ, ``(vertices, texture)`` or a :class:`~crowdgen.face.Face`) is rendered
at 224 px with the FFHQ-style framing, and its features are computed from the
render with the *projected landmark vertices* as the 68 landmarks: no detection,
no non-commercial 68-point predictor, and the descriptor chip is aligned on the
5 projected points.  ``landmarks="detector"`` runs dlib's HOG detector and
68-point predictor on the render instead (falls back to the mesh landmarks when
it misses); :meth:`RenderScorer.compare_landmarks` reports how the two agree.
``landmarks="calibrated"`` shifts the mesh landmarks by the mean offset of dlib's
detections from them, measured on the similarity reference renders (``landmark_offset``): still
deterministic and smooth in θ, but placed where the photo-trained models expect
dlib's points (less than half the disagreement with the detector, see
docs/impressions.md).
"""
from __future__ import annotations

from typing import Iterable, Sequence

import numpy as np

from crowdgen.blas import single_thread_blas
from crowdgen.errors import AssetError, ImageError, ValueRangeError
from crowdgen.face.landmarks import FIVE_FROM_68, eye_frame, from_eye_frame
from crowdgen.face.model import Face
from crowdgen.impression import load_default_model
from crowdgen.impression.calibration import load_calibration
from crowdgen.impression.dlib_torch import descriptors
from crowdgen.impression.features import FaceFeatures, extract_features, face_chip
from crowdgen.impression.geometry import geometry_features
from crowdgen.render import FaceRenderer, frame_face

LANDMARK_SOURCES = ("mesh", "calibrated", "detector")


class RenderScorer:
    """Render faces and score them with an impression model (default: the shipped one)."""

    def __init__(self, model, impression_model=None, renderer=None, *, resolution: int = 224,
                 landmarks: str = "mesh", landmark_offset: np.ndarray | None = None):

        if landmarks not in LANDMARK_SOURCES:
            raise ValueRangeError(f"landmarks must be one of {', '.join(LANDMARK_SOURCES)}, got {landmarks!r}")
        self.model = model
        self.impression = impression_model if impression_model is not None else load_default_model()
        self._owns_renderer = renderer is None
        self.renderer = renderer if renderer is not None else FaceRenderer(model, resolution)
        self.landmarks = landmarks
        # dlib's mean offset from the mesh landmarks (eye frame, IOD units) for "calibrated":
        # crowdgen.similarity.load_reference().offset_for(model); without it "calibrated" reads mesh
        self.landmark_offset = None if landmark_offset is None else np.asarray(landmark_offset, dtype=np.float64)

    # ------------------------------------------------------------ plumbing
    def close(self) -> None:
        if self._owns_renderer and self.renderer is not None:
            self.renderer.close()
        self.renderer = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def arrays(self, face) -> tuple[np.ndarray, np.ndarray]:
        """(vertices, texture) of θ (640,), a ``(v, t)`` pair or a Face."""

        if isinstance(face, Face):
            return self.model.geometry(face), self.model.texture(face)
        if isinstance(face, tuple) and len(face) == 2:
            return np.asarray(face[0], dtype=np.float64), np.asarray(face[1], dtype=np.float64)
        theta = np.asarray(face, dtype=np.float64)
        if theta.shape != (self.model.theta_size,):
            raise ValueRangeError(f"expected θ of shape ({self.model.theta_size},), a (vertices, texture) "
                                  f"pair or a Face; got {type(face).__name__} {getattr(theta, 'shape', '')}")
        with single_thread_blas():  # matrix-vector products: threads only add hand-off latency
            return self.model.decode(theta)

    def render(self, face, framing=None, **kwargs):
        """The :class:`~crowdgen.render.RenderResult` of a face (framing fixed if given)."""

        v, t = self.arrays(face)
        return self.renderer.render(v, t, framing=framing or frame_face(self.model, v), **kwargs)

    def features(self, face, framing=None, landmarks: str | None = None
                 ) -> tuple[FaceFeatures, str, object]:
        """(features, landmark source, render) of one face."""
        res = self.render(face, framing)
        return (*self._features_of(res, landmarks or self.landmarks), res)

    def calibrated_landmarks(self, landmarks68: np.ndarray) -> np.ndarray:
        """Mesh landmarks moved by the reference set's mean dlib offset (unchanged if none)."""
        off = self.landmark_offset
        if off is None:
            return np.asarray(landmarks68, dtype=np.float64)
        _, axis, iod = eye_frame(landmarks68)
        return landmarks68 + from_eye_frame(off, axis, iod)

    def _features_of(self, res, source: str) -> tuple[FaceFeatures, str]:
        if source == "calibrated":
            src = "calibrated" if self.landmark_offset is not None else "mesh (no calibration)"
            return extract_features(res.image, landmarks68=self.calibrated_landmarks(res.landmarks)), src
        if source == "detector":
            try:
                return extract_features(res.image), "detector"
            except ImageError:
                pass  # the HOG detector missed this CG face: use the mesh landmarks
            return extract_features(res.image, landmarks68=res.landmarks), "mesh (detector missed)"
        return extract_features(res.image, landmarks68=res.landmarks), "mesh"

    @staticmethod
    def mesh_features_batch(renders: Sequence, landmarks: Sequence | None = None) -> list[FaceFeatures]:
        """Features of renders from their projected landmarks: chips aligned one by one,
        then one batched descriptor pass (the torch port of dlib's network) and vectorised
        geometry.  Same numbers as :func:`extract_features` with ``landmarks68``."""

        if not renders:
            return []
        lms = np.stack([np.asarray(r.landmarks if landmarks is None else landmarks[i], dtype=np.float64)
                        for i, r in enumerate(renders)])
        chips = [face_chip(res.image, lm[list(FIVE_FROM_68)]) for res, lm in zip(renders, lms)]
        lo, hi = np.floor(lms.min(axis=1)).astype(int), np.ceil(lms.max(axis=1)).astype(int)
        rects = [(int(a[0]), int(a[1]), int(b[0]), int(b[1])) for a, b in zip(lo, hi)]
        desc = descriptors(np.stack(chips))
        geo = geometry_features(lms)
        return [FaceFeatures(desc[i], lms[i], geo[i], rects[i]) for i in range(len(renders))]

    # ------------------------------------------------------------ scoring
    def _results(self, feats: list[FaceFeatures], sources: list[str]) -> list[dict]:
        imp = self.impression
        probs = imp.probabilities(feats)
        scores = imp.type_scores(feats)
        attrs = imp.predict_attributes(feats)
        cg = self._cg_probabilities(scores)
        out = []
        for i, (f, src) in enumerate(zip(feats, sources)):
            out.append({
                "probability": {t: float(probs[i, k]) for k, t in enumerate(imp.types)},
                "probability_cg": None if cg is None else {t: float(cg[i, k]) for k, t in enumerate(imp.types)},
                "score": {t: float(scores[i, k]) for k, t in enumerate(imp.types)},
                "gender": float(attrs["gender"][i]),
                "age": float(attrs["age"][i]),
                "descriptor": f.descriptor,
                "landmarks68": f.landmarks68,
                "landmark_source": src,
            })
        return out

    def _cg_probabilities(self, scores: np.ndarray) -> np.ndarray | None:
        """CG-relative probabilities (see :mod:`crowdgen.impression.calibration`), if shipped."""
        try:
            cal = load_calibration()
        except (ImportError, AssetError):
            return None
        if tuple(cal.types) != tuple(self.impression.types):
            return None
        return cal.probabilities(scores)

    def score(self, face, framing=None, landmarks: str | None = None) -> dict:
        """Scores of one face: ``probability`` (photo-relative, the model's own),
        ``probability_cg`` (relative to random CG faces, or None), ``score`` (x1 − x2),
        ``gender`` and ``age`` (OMI 0-100), the 128-D ``descriptor``, ``landmarks68`` and
        ``landmark_source``."""
        feats, src, _ = self.features(face, framing, landmarks)
        return self._results([feats], [src])[0]

    def score_batch(self, faces: Iterable, framings: Sequence | None = None,
                    landmarks: str | None = None) -> list[dict]:
        """Scores of several faces; the impression heads run once on the stacked features."""
        faces = list(faces)
        framings = list(framings) if framings is not None else [None] * len(faces)
        if len(framings) != len(faces):
            raise ValueRangeError("framings must have one entry per face")
        source = landmarks or self.landmarks
        if source in ("mesh", "calibrated"):
            renders = [self.render(face, fr) for face, fr in zip(faces, framings)]
            if not renders:
                return []
            lms = None
            if source == "calibrated":
                lms = [self.calibrated_landmarks(r.landmarks) for r in renders]
                source = "calibrated" if self.landmark_offset is not None else "mesh (no calibration)"
            return self._results(self.mesh_features_batch(renders, lms), [source] * len(renders))
        feats, sources = [], []
        for face, fr in zip(faces, framings):
            f, src, _ = self.features(face, fr, landmarks)
            feats.append(f)
            sources.append(src)
        return self._results(feats, sources) if feats else []

    def probabilities(self, faces: Iterable, framings: Sequence | None = None) -> np.ndarray:
        """(N, 8) type probabilities of several faces."""
        return np.array([[r["probability"][t] for t in self.impression.types]
                         for r in self.score_batch(faces, framings)])

    def compare_landmarks(self, face, framing=None) -> dict:
        """Agreement of the mesh landmarks (raw and calibrated) with dlib's detector on one render.

        Returns mean / max pixel distance (all 68, jaw contour 0-16, inner 17-67), the largest
        and mean absolute probability difference over the 8 types, the descriptor distance
        between the two alignments (keys prefixed ``cal_`` for the calibrated landmarks),
        or ``{"detected": False}``.
        """
        res = self.render(face, framing)
        try:
            det = extract_features(res.image)
        except ImageError:
            return {"detected": False}
        out = {"detected": True}
        variants = {"": res.landmarks}
        if self.landmark_offset is not None:
            variants["cal_"] = self.calibrated_landmarks(res.landmarks)
        for prefix, lm in variants.items():
            mesh = extract_features(res.image, landmarks68=lm)
            d = np.linalg.norm(mesh.landmarks68 - det.landmarks68, axis=1)
            p = self.impression.probabilities([mesh, det])
            out.update({
                f"{prefix}mean_px": float(d.mean()), f"{prefix}max_px": float(d.max()),
                f"{prefix}contour_px": float(d[:17].mean()), f"{prefix}inner_px": float(d[17:].mean()),
                f"{prefix}max_abs_dp": float(np.abs(p[0] - p[1]).max()),
                f"{prefix}mean_abs_dp": float(np.abs(p[0] - p[1]).mean()),
                f"{prefix}descriptor_distance": float(np.linalg.norm(mesh.descriptor - det.descriptor)),
            })
        return out
