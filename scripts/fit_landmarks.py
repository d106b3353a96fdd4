"""Fit the landmark vertices of the face model (writes crowdgen/data/landmarks.json).

For several macro faces (men and women, three ethnicity mixes, young to old),
the frontal render at 512 px is given to dlib's HOG detector and 68-point
predictor. For each landmark, the chosen vertex is the front-facing skin
vertex whose projections lie nearest, summed over all faces, to the detections.
The agreement (mean pixel distance per landmark at 224 px) is stored as metadata.

Usage: python scripts/fit_landmarks.py
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from crowdgen.face import Face, Macro, load_face_model
from crowdgen.face.landmarks import FIVE_FROM_68, LANDMARK_FILE
from crowdgen.impression import dlib_models
from crowdgen.render import FaceRenderer, frame_face
from crowdgen.render.renderer import vertex_normals

RESOLUTION = 512


def main() -> None:
    model = load_face_model()
    renderer = FaceRenderer(model, RESOLUTION)
    detector, predictor = dlib_models.detector(), dlib_models.shape_predictor_68()
    faces = [
        Face(Macro(gender=g, age=a, african=e[0], asian=e[1], caucasian=e[2]))
        for g in (0.0, 1.0) for a in (0.5, 0.8) for e in ((1, 0, 0), (0, 1, 0), (0, 0, 1))
    ]
    skin = model.part == 0
    projected, detections = [], []
    for face in faces:
        vertices, albedo = model.geometry(face), model.texture(face)
        framing = frame_face(model, vertices)
        image = renderer.render(vertices, albedo, framing=framing).image
        rects = detector(image, 1)
        if not rects:
            print("no detection for", face.macro)
            continue
        rect = max(rects, key=lambda r: r.width() * r.height())
        shape = predictor(image, rect)
        detections.append(np.array([[p.x, p.y] for p in shape.parts()], dtype=np.float64))
        facing = vertex_normals(vertices, model.triangles)[:, 2] > 0.05
        points = framing.project(vertices, RESOLUTION)
        points[~(skin & facing)] = 1e6  # only visible skin vertices can be landmarks
        projected.append(points)
    projected = np.stack(projected)  # (K, n, 2)
    detections = np.stack(detections)  # (K, 68, 2)
    dist = np.linalg.norm(projected[:, None, :, :] - detections[:, :, None, :], axis=3)  # (K, 68, n)
    chosen = dist.mean(axis=0).argmin(axis=1)
    residual = dist[:, np.arange(68), chosen].mean(axis=0) * 224 / RESOLUTION
    out = {
        "ibug68": chosen.tolist(),
        "five": chosen[list(FIVE_FROM_68)].tolist(),
        "meta": {
            "method": "dlib 68-point predictor on frontal renders of the faces below; nearest visible skin vertex",
            "faces": [f.macro.to_dict() for f in faces],
            "faces_detected": int(len(detections)),
            "mean_residual_px_at_224": float(residual.mean()),
            "max_residual_px_at_224": float(residual.max()),
            "residual_px_at_224": np.round(residual, 2).tolist(),
        },
    }
    path = Path(__file__).resolve().parents[1] / "crowdgen" / "data" / LANDMARK_FILE
    path.write_text(json.dumps(out, indent=1) + "\n")
    print(f"wrote {path}: {len(detections)} faces, mean residual {residual.mean():.2f} px "
          f"(max {residual.max():.2f}) at 224 px")


if __name__ == "__main__":
    main()
