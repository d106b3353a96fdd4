"""A single face written out: meshes, renders and a JSON record, all or nothing."""
from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path

import numpy as np
from PIL import Image

from crowdgen.errors import ValueRangeError
from crowdgen.export import export_glb, export_obj, face_parts
from crowdgen.export.outdir import OutputDir, claim_output_dir, publish_staged
from crowdgen.face.model import Face, FaceModel, appearance_for
from crowdgen.face.regions import REGIONS
from crowdgen.render import FaceRenderer, frame_face

VIEW_FILES = {"front": "front.png", "three_quarter": "three_quarter.png", "profile": "profile.png"}


def write_face_outputs(model: FaceModel, face: Face, out, *, seed: int | None = None,
                       resolution: int = 224, stem: str = "face", force: bool = False, extra=None) -> list[Path]:
    """Write ``stem.obj/.mtl/.png``, ``stem.glb``, view PNGs and ``stem.json`` into ``out``
    (a folder path, claimed here, or an :class:`~crowdgen.export.outdir.OutputDir`).

    Files are first written to a temporary folder inside ``out`` and moved into
    place only when all of them succeeded, so a failure leaves nothing half-written.
    ``extra(staging, record)`` may add files and fields of ``stem.json`` before that.
    """
    if not isinstance(resolution, int) or not 16 <= resolution <= 2048:
        raise ValueRangeError(f"must be in [16, 2048] pixels, got {resolution!r}", where="--resolution")
    if not isinstance(out, OutputDir):
        with claim_output_dir(out, force=force) as folder:
            return write_face_outputs(model, face, folder, seed=seed, resolution=resolution, stem=stem, extra=extra)

    folder, out = out, out.path
    vertices, albedo = model.geometry(face), model.texture(face)
    theta = model.encode(vertices, albedo)
    appearance = appearance_for(face)  # hair, brows, eye colour of this character
    framing = frame_face(model, vertices, texture=albedo, appearance=appearance)
    staging = Path(tempfile.mkdtemp(prefix=".staging-", dir=out))
    try:
        with FaceRenderer(model, resolution) as renderer:
            front = None
            for view, name in VIEW_FILES.items():
                result = renderer.render(vertices, albedo, view=view, framing=framing)
                Image.fromarray(result.image).save(staging / name)
                front = front or result
        parts = face_parts(model, vertices, albedo, appearance=appearance)
        export_obj(parts, staging, stem)
        export_glb(parts, staging / f"{stem}.glb")
        record = {
            "format": "crowdgen.face/1",
            "seed": seed,
            "face": face.to_dict(),
            "age_years": face.macro.age_years,
            "theta": np.round(theta, 6).tolist(),
            "theta_layout": {"regions": list(REGIONS),
                             "components_per_region": model.n_components, "order": "v_1..v_8 then t_1..t_8"},
            "render": {"resolution": resolution, "landmarks68": None if front.landmarks is None
                       else np.round(front.landmarks, 3).tolist()},
        }
        if extra is not None:
            extra(staging, record)
        (staging / f"{stem}.json").write_text(json.dumps(record, indent=1) + "\n")
        return publish_staged(folder, staging, {"command": "face", "stem": stem})
    finally:
        shutil.rmtree(staging, ignore_errors=True)
