"""Mesh parts: the arrays every exporter writes and the body builder assembles.

Public surface::

    from crowdgen.mesh import MeshPart, face_parts
    parts = face_parts(model, model.geometry(face), model.texture(face), appearance)  # skin, eyes, teeth, hair

``part`` holds the part record and its small helpers (numpy only); ``face`` assembles a head's
parts from the face model and the render's skin overlay.
"""
from crowdgen.mesh.face import PARTS, face_parts, hair_part, hair_sheets, part_sources, realistic_albedo
from crowdgen.mesh.part import METRES_PER_UNIT, MeshPart, frozen_array, part_name, srgb_to_linear, texture_wraps

__all__ = ["METRES_PER_UNIT", "PARTS", "MeshPart", "face_parts", "frozen_array", "hair_part", "hair_sheets",
           "part_name", "part_sources", "realistic_albedo", "srgb_to_linear", "texture_wraps"]
