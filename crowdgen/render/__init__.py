"""Renderer (stage 2): frontal, ¾ and profile images of a face with 2-D landmarks."""
from crowdgen.render.camera import Framing, frame_face
from crowdgen.render.renderer import FaceRenderer, RenderResult
from crowdgen.render.sh import DEFAULT_SH, shade

__all__ = ["DEFAULT_SH", "FaceRenderer", "Framing", "RenderResult", "frame_face", "shade"]
