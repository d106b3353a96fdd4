"""Export stage: a face as OBJ (+MTL, PNG) or GLB, checked with the Khronos validator.

Public surface::

    from crowdgen.export import face_parts, export_obj, export_glb, validate_glb
    parts = face_parts(model, model.geometry(face), model.texture(face))
    export_obj(parts, "out", "face")            # out/face.obj, face.mtl, face_skin.png, face_eyes.png
    export_glb(parts, "out/face.glb", name_prefix="char_001")
    report = validate_glb("out/face.glb")       # report["numErrors"] == 0

Parts are in metres, Y up, the face toward +Z.
"""
from crowdgen.export.gltf import export_glb
from crowdgen.export.obj import export_obj
from crowdgen.export.parts import MeshPart, face_parts
from crowdgen.export.validate import validate_glb

__all__ = ["MeshPart", "export_glb", "export_obj", "face_parts", "validate_glb"]
