"""Full-body rigged characters around synthesized heads (MakeHuman hm08, CC0): arrays in, a
:class:`Body` out. Writing bodies to files is the export stage's (``crowdgen.export``).

Public surface::

    from crowdgen.face import load_face_model, Face, Macro
    from crowdgen.face.model import appearance_for
    from crowdgen.body import build_body, body_preset
    from crowdgen.export import write_body_glb
    from crowdgen.export.usd_skel import write_character_usd
    face_model = load_face_model()
    preset = body_preset("boss", seed=3)                 # role word → macro + BodyParams
    face = Face(preset.macro(Macro(caucasian=1.0)))
    body = build_body(face.macro, preset.body_params, face_model.geometry(face), seed=3,
                      albedo=face_model.texture(face), appearance=appearance_for(face))  # hair, brows
    write_body_glb(body, "boss.glb"); write_character_usd("boss.usda", body)

Positions are metres, Y up, the face toward +Z, soles on y = 0.
"""
from crowdgen.body.clothing import STYLES, Clothing, Garment, make_clothing
from crowdgen.body.model import Body, BodyModel, BodyParams, build_body, load_body_model, posed_bounds
from crowdgen.body.presets import ROLES, BodyPreset, body_preset, role_from_text
from crowdgen.body.skeleton import POSES

__all__ = ["POSES", "ROLES", "STYLES", "Body", "BodyModel", "BodyParams", "BodyPreset", "Clothing", "Garment",
           "body_preset", "build_body", "load_body_model", "make_clothing", "posed_bounds", "role_from_text"]
