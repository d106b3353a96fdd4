"""Fit the landmark vertices of the face model (writes crowdgen/data/landmarks.json).

For several macro faces (men and women, three ethnicity mixes, young to old),
the frontal render at 512 px is given to dlib's HOG detector and 68-point
predictor. For each landmark, the chosen vertex is the front-facing skin
vertex whose projections lie nearest, summed over all faces, to the detections.
The brow landmarks (17-26) are chosen among the vertices the brow attributes move
fully (eyebrows region, falloff >= 0.75), the same vertices the brow hair strips are
anchored to, so that a brow edit moves the drawn brow and its landmarks alike.
The head is left-right symmetric, and so are the landmarks: each left/right pair of
iBUG points is fitted jointly (a vertex and its mirror image) and midline points
are taken on the midline.
The agreement (mean pixel distance per landmark at 224 px) is stored as metadata.

Usage: python scripts/fit_landmarks.py
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from crowdgen.face import REGIONS, Face, Macro, load_face_model
from crowdgen.face.landmarks import FIVE_FROM_68, LANDMARK_FILE
from crowdgen.face.signature import topology_digest
from crowdgen.face.topology import vertex_normals
from crowdgen.impression import dlib_models
from crowdgen.render import FaceRenderer, frame_face

RESOLUTION = 512


#: iBUG-68 left/right pairs (the subject's right side first) and midline points.
MIRROR_PAIRS = ([(i, 16 - i) for i in range(8)] + [(17 + i, 26 - i) for i in range(5)]
                + [(36, 45), (37, 44), (38, 43), (39, 42), (40, 47), (41, 46), (31, 35), (32, 34),
                   (48, 54), (49, 53), (50, 52), (59, 55), (58, 56), (60, 64), (61, 63), (67, 65)])
MIDLINE = (8, 27, 28, 29, 30, 33, 51, 57, 62, 66)


def symmetric_choice(model, cost: np.ndarray) -> np.ndarray:
    """Landmark vertices from a (68, n) cost: pairs as a vertex and its mirror, midline on x = 0."""
    from scipy.spatial import cKDTree  # noqa: PLC0415

    v = model.v0
    d, mirror = cKDTree(v).query(v * np.array([-1.0, 1.0, 1.0]))
    has_mirror = d < 1e-3
    chosen = cost.argmin(axis=1)
    for i, j in MIRROR_PAIRS:
        pair = np.where(has_mirror, cost[i] + cost[j, mirror], np.inf)
        k = int(pair.argmin())
        chosen[i], chosen[j] = k, int(mirror[k])
    on_midline = np.abs(v[:, 0]) < 1e-3
    for i in MIDLINE:
        chosen[i] = int(np.where(on_midline, cost[i], np.inf).argmin())
    return chosen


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
    cost = dist.mean(axis=0)  # (68, n)
    brow_region = REGIONS.index("eyebrows")
    moves_with_brows = (model.region == brow_region) & (model.arrays["falloff"][:, brow_region] >= 0.75)
    cost[17:27, ~moves_with_brows] = np.inf
    chosen = symmetric_choice(model, cost)
    residual = dist[:, np.arange(68), chosen].mean(axis=0) * 224 / RESOLUTION
    out = {
        "ibug68": chosen.tolist(),
        "five": chosen[list(FIVE_FROM_68)].tolist(),
        "meta": {
            "topology": topology_digest(model),
            "method": "dlib 68-point predictor on frontal renders of the faces below; nearest visible skin vertex "
                      "(brows 17-26: among the eyebrows-region vertices with falloff >= 0.75)",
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
