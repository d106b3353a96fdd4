"""Face model (stage 1): the MakeHuman head as region PCA plus named attributes.

Public surface::

    from crowdgen.face import load_face_model, Face, Macro, REGIONS
    model = load_face_model()
    face = Face(Macro(gender=1.0, age=0.6), attributes={"mouth-angles-up": 0.5})
    vertices, albedo = model.geometry(face), model.texture(face)
    theta = model.encode(vertices, albedo)
"""
from crowdgen.face.catalogue import BETA_RANGE, AttributeSpec
from crowdgen.face.macro import Macro
from crowdgen.face.model import Face, FaceModel, load_face_model
from crowdgen.face.regions import REGIONS

__all__ = ["BETA_RANGE", "AttributeSpec", "Face", "FaceModel", "Macro", "REGIONS", "load_face_model"]
