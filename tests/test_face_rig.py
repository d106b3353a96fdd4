"""The facial rig: ARKit's 52 shapes on each character's own face, exported as named morph targets."""
from __future__ import annotations

import numpy as np
import pytest
from gltf_reading import read_glb

from crowdgen.body import BodyParams, build_body, load_body_model
from crowdgen.body.clothing import make_clothing
from crowdgen.body.crowd import with_face_rig
from crowdgen.export.gltf_skin import body_gltf, glb_bytes
from crowdgen.face import Face, Macro
from crowdgen.face.rig import ARKIT_SHAPES, arkit_deltas


@pytest.fixture(scope="module")
def face(model):
    f = Face(Macro(gender=0.3, african=0.6, asian=0.2, caucasian=0.2), 0.5, {"chin-width-incr": 0.4})
    return f, model.geometry(f)


def test_52_named_shapes_each_moving_its_part(model, face):
    f, head = face
    assert len(ARKIT_SHAPES) == len(set(ARKIT_SHAPES)) == 52
    d = arkit_deltas(model, f.macro, head)
    assert d.shape == (52, len(head), 3) and np.isfinite(d).all()
    moved = np.linalg.norm(d, axis=2)
    assert (moved.max(axis=1) > 0.01).all()  # every shape moves something by more than a millimetre
    x = head[:, 0]
    for name in ("jawLeft", "mouthLeft"):  # shifts of the whole jaw, the whole mouth: toward the side named
        k, m = ARKIT_SHAPES.index(name), ARKIT_SHAPES.index(name[:-4] + "Right")
        assert d[k][moved[k] > 0, 0].min() > 0 and d[m][moved[m] > 0, 0].max() < 0
    for name in ARKIT_SHAPES:
        if name.endswith("Left") and name not in ("jawLeft", "mouthLeft"):
            # the character's left (+x) moves; its mirror shape moves the right side as much
            k, m = ARKIT_SHAPES.index(name), ARKIT_SHAPES.index(name[:-4] + "Right")
            assert (moved[k] * (x > 0)).sum() > 3 * (moved[k] * (x < 0)).sum(), name
            assert moved[m].sum() == pytest.approx(moved[k].sum(), rel=0.25), name
    blink = d[ARKIT_SHAPES.index("eyeBlinkLeft")]
    assert blink[moved[0] > 0.5 * moved[0].max(), 1].mean() < 0  # the upper lid comes down
    jaw = d[ARKIT_SHAPES.index("jawOpen")]
    teeth = np.flatnonzero(model.part == 2)
    low = teeth[head[teeth, 1] < np.median(head[teeth, 1])]
    assert jaw[low, 1].mean() < -0.05  # the lower teeth drop with the jaw
    eye = model.arrays["eye_left_vertices"].astype(np.int64)
    turn = d[ARKIT_SHAPES.index("eyeLookUpLeft")][eye]
    # the eyeball turns rigidly: distances from its centre are kept
    centre = head[eye].mean(axis=0)
    np.testing.assert_allclose(np.linalg.norm(head[eye] + turn - centre, axis=1),
                               np.linalg.norm(head[eye] - centre, axis=1), atol=1e-9)


def test_rig_reaches_the_gltf_as_sparse_named_morph_targets(model, face):
    f, head = face
    body = build_body(f.macro, BodyParams(clothing=make_clothing("female_casualsuit01", np.random.default_rng(0)),
                                          pose="idle"), head, 0, face_model=model, model=load_body_model())
    rigged = with_face_rig(body, model, f.macro, head, {"smile": 0.4})
    assert [n for n, _ in rigged.expression] == ["smile", *ARKIT_SHAPES]
    doc, accessor = read_glb(glb_bytes(*body_gltf(rigged, "c")))
    skin = next(m for m in doc["meshes"] if m["name"] == "c_skin")
    assert skin["extras"]["targetNames"] == ["smile", *ARKIT_SHAPES]
    assert skin["weights"][0] == pytest.approx(0.4) and not any(skin["weights"][1:])  # the rig starts at rest
    targets = skin["primitives"][0]["targets"]
    blink = doc["accessors"][targets[1]["POSITION"]]
    assert "sparse" in blink and "bufferView" not in blink and blink["sparse"]["count"] < blink["count"] / 4
    # the stored offsets are the rig's, on the skin's head vertices
    rows = rigged.head_rows("skin")
    expected = np.zeros((len(rows), 3))
    expected[rows >= 0] = arkit_deltas(model, f.macro, head)[0][rows[rows >= 0]] * 0.1
    np.testing.assert_allclose(accessor(targets[1]["POSITION"]), expected, atol=1e-6)
    outfit = next(m for m in doc["meshes"] if m["name"] == "c_outfit")
    assert "targets" not in outfit["primitives"][0]  # clothes do not move with the face
