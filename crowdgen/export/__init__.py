"""Export stage: the only package that writes characters to files.

Public surface::

    from crowdgen.export import face_parts, export_obj, export_glb, validate_glb, write_body_glb
    parts = face_parts(model, model.geometry(face), model.texture(face))
    export_obj(parts, "out", "face")            # out/face.obj, face.mtl, face_skin.png, face_eyes.png
    export_glb(parts, "out/face.glb", name_prefix="char_001")
    report = validate_glb("out/face.glb")       # report["numErrors"] == 0
    write_body_glb(body, "out/boss.glb")        # a rigged crowdgen.body.Body

One format per module: ``obj``, ``gltf`` (faces, characters, scenes), ``gltf_skin`` (skinned
bodies), ``usd`` (a face, a crowd scene) with ``usd_stage``, ``usd_skel``, ``usd_assets`` and
``usd_check``; the USD modules import pxr and are imported on their own. Parts are in metres,
Y up, the face toward +Z.
"""
from crowdgen.export.gltf import export_glb
from crowdgen.export.gltf_skin import write_body_glb
from crowdgen.export.obj import export_obj
from crowdgen.export.validate import validate_glb
from crowdgen.mesh.face import face_parts
from crowdgen.mesh.part import MeshPart

__all__ = ["MeshPart", "export_glb", "export_obj", "face_parts", "validate_glb", "write_body_glb"]
