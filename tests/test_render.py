import numpy as np
import pytest

from crowdgen.errors import ValueRangeError
from crowdgen.face import Face, Macro
from crowdgen.render import FaceRenderer, shade


@pytest.fixture(scope="module")
def face_arrays(model):
    face = Face(Macro(gender=1.0, age=0.6))
    return model.geometry(face), model.texture(face)


def test_front_render_is_centred_and_landmarks_fall_on_the_face(renderer, face_arrays):
    res = renderer.render(*face_arrays)
    assert res.image.shape == (224, 224, 3) and res.image.dtype == np.uint8
    ys, xs = np.nonzero(res.mask)
    assert 0.2 < res.mask.mean() < 0.8
    assert abs(xs.mean() - 112) < 6
    lm = np.round(res.landmarks).astype(int)
    assert lm.min() >= 0 and lm.max() < 224
    assert res.mask[lm[:, 1], lm[:, 0]].all()
    # eyes above the mouth, left/right in iBUG order (subject's right eye on image left)
    assert lm[36:42, 1].mean() < lm[48:68, 1].mean()
    assert lm[36:42, 0].mean() < lm[42:48, 0].mean()


def test_render_is_deterministic(renderer, face_arrays):
    a = renderer.render(*face_arrays).image
    b = renderer.render(*face_arrays).image
    assert np.array_equal(a, b)


def test_views_differ_and_profile_is_narrower(renderer, face_arrays):
    front = renderer.render(*face_arrays, view="front")
    side = renderer.render(*face_arrays, view="profile")
    quarter = renderer.render(*face_arrays, view="three_quarter")
    assert not np.array_equal(front.image, quarter.image)
    assert side.mask.sum() != front.mask.sum()
    with pytest.raises(ValueRangeError):
        renderer.render(*face_arrays, view="top")


def test_sh_light_uniform_environment_and_front_light():
    n = np.array([[0, 0, 1.0], [0, 0, -1.0], [1.0, 0, 0]])
    ambient = shade(n, np.r_[1.0, np.zeros(8)])
    np.testing.assert_allclose(ambient, 1.0)
    frontal = shade(n, np.r_[1.0, 0, 0.5, 0, 0, 0, 0, 0, 0])
    assert frontal[0, 0] > frontal[2, 0] > frontal[1, 0]
    with pytest.raises(ValueRangeError):
        shade(n, np.zeros(4))


def test_brighter_light_gives_brighter_face(renderer, face_arrays):
    dim = renderer.render(*face_arrays, sh=np.r_[0.5, np.zeros(8)])
    bright = renderer.render(*face_arrays, sh=np.r_[1.0, np.zeros(8)])
    m = dim.mask & bright.mask
    assert bright.image[m].mean() > dim.image[m].mean() + 20


def test_attribute_changes_the_render_locally(renderer, model, face_arrays):
    from crowdgen.render import frame_face

    v, t = face_arrays
    framing = frame_face(model, v)  # fixed per face, as during an optimisation
    base = renderer.render(v, t, framing=framing)
    dv, _ = model.attribute_delta("mouth-angles-up")
    edited = renderer.render(v + dv, t, framing=framing)
    diff = np.abs(base.image.astype(int) - edited.image.astype(int)).sum(axis=2) > 10
    assert diff.any()
    ys, xs = np.nonzero(diff)
    mouth = base.landmarks[48:68]
    assert abs(ys.mean() - mouth[:, 1].mean()) < 25


def test_bad_resolution_is_refused(model):
    with pytest.raises(ValueRangeError):
        FaceRenderer(model, 5)


def test_repeated_renders_reuse_compiled_shaders_and_gl_storage(renderer, face_arrays):
    # the GL context handle was a fresh ctypes pointer on every call, never equal to the last:
    # pyrender compiled new programs on every render (1-5 MB each) and PyOpenGL's per-context
    # storage grew a dictionary per call, slowing every lookup (crowdgen.render.gl_fixes)
    import OpenGL.contextdata as contextdata

    vertices, texture = face_arrays
    renderer.render(vertices, texture)
    cache = renderer._renderer._renderer._program_cache._program_cache
    size, storages = len(cache), len(contextdata.storedPointers) + len(contextdata.storedWeakPointers)
    for k in range(3):
        renderer.render(vertices + 1e-3 * k, texture)
    assert len(cache) == size
    assert len(contextdata.storedPointers) + len(contextdata.storedWeakPointers) == storages


_RENDER_HASH = """
import hashlib, json
import numpy as np
from crowdgen.face import Face, load_face_model
from crowdgen.face.expressions import expression_delta
from crowdgen.face.model import appearance_for
from crowdgen.render import FaceRenderer, frame_face
model = load_face_model()
d = json.load(open(%r))
face = Face.from_dict(d["face"])
v0, t0 = model.decode(np.array(d["theta_input"]))
v, t = model.decode(np.array(d["theta"]))
framing = frame_face(model, v0, texture=t0, appearance=appearance_for(face))
image = FaceRenderer(model, 256).render(v + expression_delta(model, d["expression"], face.macro), t, framing=framing)
print(hashlib.sha256(image.image.tobytes()).hexdigest())
"""


def test_renders_are_identical_from_process_to_process():
    # pyrender draws its meshes in the order of a set (object addresses): on this face (an office
    # build's silly man, eyelids closed onto the eyeballs) one pixel came out differently in about a
    # third of the processes, moving a detected landmark and so a score. The opaque parts are now one
    # mesh drawn in list order. (A probabilistic check: with the old order 4 processes agree by
    # chance about 1 time in 5.)
    import subprocess
    import sys
    from pathlib import Path

    code = _RENDER_HASH % str(Path(__file__).parent / "data" / "depth_tie_face.json")
    procs = [subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True) for _ in range(4)]
    digests = {p.communicate(timeout=300)[0].strip() for p in procs}
    assert all(p.returncode == 0 for p in procs) and len(digests) == 1, digests
