import numpy as np
import pytest

from crowdgen.errors import AssetError, UnknownNameError
from crowdgen.face import Face, Macro
from crowdgen.face.hair import LONG_STYLES
from crowdgen.reconstruct import Reconstructor, load_priors, reconstruct
from crowdgen.reconstruct.priors import PRIORS_PATH
from damage import damaged_copy


@pytest.fixture(scope="module")
def renders(model, renderer):
    out = {}
    for g in (0.0, 1.0):
        face = Face(Macro(gender=g, age=0.55, african=0.0, asian=0.0, caucasian=1.0), 0.5)
        out[g] = renderer.render(model.geometry(face), model.texture(face))
    return out


@pytest.mark.parametrize("gender", [0.0, 1.0])
def test_reconstruct_rendered_face_recovers_gender(model, renders, gender):
    # the render's exact (projected) landmarks: gender is told by the shape alone
    res = reconstruct(renders[gender].image, renders[gender].landmarks, model=model, detected=False)
    assert (res.face.macro.gender > 0.5) == (gender > 0.5)
    assert res.residual_px < 3.0
    assert res.theta.shape == (model.theta_size,) and np.isfinite(res.theta).all()
    assert 0.05 < res.texture_coverage < 0.5
    assert all(0.0 <= b <= 1.0 for b in res.face.attributes.values())


@pytest.mark.parametrize("gender", [0.0, 1.0])
def test_reconstruct_from_detected_landmarks(model, renders, gender):
    res = reconstruct(renders[gender].image, model=model)          # dlib detection on the render
    assert res.residual_px < 3.0
    assert abs(res.pose.yaw) < np.radians(10) and abs(res.pose.roll) < np.radians(5)
    # with a prior on gender (as the CLI takes from the photo) the side is kept
    res = reconstruct(renders[gender].image, model=model, macro_prior={"gender": (0.3 + 0.4 * gender, 0.2)})
    assert (res.face.macro.gender > 0.5) == (gender > 0.5)


def _bare_renderer(model):
    from crowdgen.render import FaceRenderer

    try:
        return FaceRenderer(model, 224, realism=False)
    except TypeError:  # a renderer without the realism layer
        return FaceRenderer(model, 224)


def test_exact_landmarks_fit_closely_and_texture_reproduces_the_image(model, renders):
    src = renders[1.0]
    res = Reconstructor(model)(src.image, src.landmarks, detected=False)
    assert res.residual_px < 1.0
    assert abs(res.pose.yaw) < np.radians(3)
    face = Face(Macro(gender=1.0, age=0.55, african=0.0, asian=0.0, caucasian=1.0), 0.5)
    with _bare_renderer(model) as bare:
        recon = bare.render(res.vertices, res.texture).image.astype(float)
        plain = bare.render(model.geometry(face), model.texture(face)).image.astype(float)
    x0, y0 = src.landmarks[17:].min(0).astype(int)
    x1, y1 = src.landmarks[17:].max(0).astype(int)
    inner = (slice(y0, y1), slice(x0, x1))
    err_recon = np.abs(recon[inner] - src.image[inner]).mean()
    err_plain = np.abs(plain[inner] - src.image[inner]).mean()
    # the light is fitted, not assumed, so the render's own light is recovered only approximately
    # (measured: 7.9 against 9.0 for the plain face of the same macro identity; 8.7 against 11.5
    # while full brow strips were drawn over the photo skin, which the plain face lacks)
    assert err_recon < 10 and err_recon < 0.9 * err_plain


def test_cli_reconstruct_and_bad_image(tmp_path, renders, capsys):
    import json

    from PIL import Image

    from crowdgen.cli.main import main

    photo = tmp_path / "render.png"
    Image.fromarray(renders[0.0].image).save(photo)
    out = tmp_path / "out"
    assert main(["reconstruct", str(photo), "--out", str(out), "--no-photo-prior"]) == 0
    record = json.loads((out / "face.json").read_text())
    assert record["format"] == "crowdgen.face/1" and len(record["reconstruction"]["theta"]) == 640
    assert (out / "compare.png").is_file()
    # the hair is a style of the length read from the photo, and the face keeps it
    hair = record["reconstruction"]["hair"]
    assert hair["asked"] == "photo" and hair["length"] in ("long", "short") and 0 <= hair["long_haired_rating"] <= 100
    assert record["face"]["hair"] == hair["style"] and (hair["style"] in LONG_STYLES) == (hair["length"] == "long")
    capsys.readouterr()
    assert main(["reconstruct", str(photo), "--out", str(tmp_path / "h"), "--hair", "curly"]) == 2
    assert "unknown hair style 'curly'" in capsys.readouterr().err and not (tmp_path / "h").exists()
    bad = tmp_path / "bad.jpg"
    bad.write_bytes(b"not an image")
    capsys.readouterr()
    assert main(["reconstruct", str(bad), "--out", str(tmp_path / "x")]) == 2
    assert "bad.jpg" in capsys.readouterr().err
    blank = tmp_path / "blank.png"
    Image.fromarray(np.full((120, 120, 3), 128, np.uint8)).save(blank)
    assert main(["reconstruct", str(blank), "--out", str(tmp_path / "y")]) == 2
    assert "no face" in capsys.readouterr().err


def test_priors_load_sample_and_refuse_corruption(tmp_path, model):
    pri = load_priors()
    assert pri.type_mean.shape == (8, model.theta_size) and np.all(pri.type_sd > 0)
    assert "CC BY-NC-SA" in pri.meta["licence"]
    v = pri.sample("friendly", "mouth", np.random.default_rng(0), part="v")
    assert v.shape == (model.n_components,)
    assert np.array_equal(v, pri.sample("friendly", "mouth", np.random.default_rng(0), part="v"))
    v_r, t_r = pri.sample("smart", "eyes", np.random.default_rng(1))
    assert v_r.shape == t_r.shape == (model.n_components,)
    np.testing.assert_allclose(pri.direction("friendly"), -pri.direction("hostile"))
    with pytest.raises(UnknownNameError):
        pri.mean("grumpy")
    bad = damaged_copy(PRIORS_PATH, tmp_path / "priors.npz", at=1 / 3, mask=0x5A)
    with pytest.raises(AssetError):
        load_priors(bad)
