import os

import pytest

os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")


@pytest.fixture(scope="session")
def model():
    from crowdgen.face import load_face_model

    return load_face_model()


@pytest.fixture(scope="session")
def renderer(model):
    from crowdgen.render import FaceRenderer

    r = FaceRenderer(model, 224)
    yield r
    r.close()
