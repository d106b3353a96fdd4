"""A single face written out: meshes, renders and a JSON record, all or nothing."""
from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np
from PIL import Image

from crowdgen.errors import CrowdgenError
from crowdgen.face.model import Face, FaceModel, appearance_for
from crowdgen.face.regions import REGIONS

VIEW_FILES = {"front": "front.png", "three_quarter": "three_quarter.png", "profile": "profile.png"}


def prepare_output_dir(out: Path) -> Path:
    """Create ``out`` (or accept an existing directory); refuse a file or an unwritable place."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise CrowdgenError("output path exists and is not a directory", where=str(out),
                            hint="choose a directory name for --out")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CrowdgenError(f"cannot create output directory: {exc.strerror}", where=str(out)) from exc
    if not os.access(out, os.W_OK):
        raise CrowdgenError("output directory is not writable", where=str(out))
    return out


def write_face_outputs(model: FaceModel, face: Face, out: Path, *, seed: int | None = None,
                       resolution: int = 224, stem: str = "face") -> list[Path]:
    """Write ``stem.obj/.mtl/.png``, ``stem.glb``, view PNGs and ``stem.json`` into ``out``.

    Files are first written to a temporary folder inside ``out`` and moved into
    place only when all of them succeeded, so a failure leaves nothing half-written.
    """
    from crowdgen.export import export_glb, export_obj, face_parts
    from crowdgen.render import FaceRenderer, frame_face

    out = prepare_output_dir(out)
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
        (staging / f"{stem}.json").write_text(json.dumps(record, indent=1) + "\n")
        written = []
        for item in sorted(staging.iterdir()):
            target = out / item.name
            os.replace(item, target)
            written.append(target)
        return written
    finally:
        shutil.rmtree(staging, ignore_errors=True)
