"""The PyTorch port of dlib's ResNet descriptor against dlib itself."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

dlib = pytest.importorskip("dlib")
torch = pytest.importorskip("torch")

from crowdgen.impression import dlib_models, dlib_torch  # noqa: E402

OMI_IMAGES = Path("/work/shared/data/omi/images")
TOL = 1e-3


def _chip_from_five(img: np.ndarray, five: np.ndarray) -> np.ndarray:
    pts = np.asarray(five, dtype=np.float64)
    lo, hi = np.floor(pts.min(0)), np.ceil(pts.max(0))
    rect = dlib.rectangle(int(lo[0]), int(lo[1]), int(hi[0]), int(hi[1]))
    parts = dlib.points([dlib.point(int(round(x)), int(round(y))) for x, y in pts])
    shape = dlib.full_object_detection(rect, parts)
    return dlib.get_face_chip(img, shape, size=150, padding=0.25)


def _omi_chips(n: int) -> list[np.ndarray]:
    from PIL import Image

    if not OMI_IMAGES.is_dir():
        return []
    det, sp = dlib_models.detector(), dlib_models.shape_predictor_5()
    chips = []
    for path in sorted(OMI_IMAGES.glob("*.jpg"))[:3 * n]:
        img = np.asarray(Image.open(path).convert("RGB"))
        rects = list(det(img, 0)) or list(det(img, 1))
        if rects:
            chips.append(dlib.get_face_chip(img, sp(img, rects[0]), size=150, padding=0.25))
        if len(chips) == n:
            break
    return chips


@pytest.fixture(scope="module")
def chips(model, renderer):
    from crowdgen.face import Face

    res = renderer.render(model.geometry(Face()), model.texture(Face()))
    rendered = _chip_from_five(res.image, res.landmarks5)
    omi = _omi_chips(5)
    return np.stack(omi + [rendered]), len(omi)


def _dlib_descriptors(chips: np.ndarray) -> np.ndarray:
    enc = dlib_models.face_encoder()
    return np.array([np.asarray(enc.compute_face_descriptor(c)) for c in chips])


def test_parse_structure():
    parsed = dlib_torch.parse_dat()
    assert parsed.size == 150
    assert parsed.pattern == dlib_torch._expected_pattern()[0]
    net = dlib_torch.load_dlib_resnet()
    assert not net.training
    assert all(p.dtype == torch.float32 for p in net.parameters())
    assert sum(p.numel() for p in net.parameters()) == 5_614_592


def test_matches_dlib(chips):
    arr, n_omi = chips
    if n_omi == 0:
        pytest.skip(f"{OMI_IMAGES} absent: only the rendered face would be compared")
    ref = _dlib_descriptors(arr)
    got = dlib_torch.descriptors(arr)
    assert got.shape == (len(arr), 128) and got.dtype == np.float64
    assert np.abs(got - ref).max() <= TOL


def test_matches_dlib_rendered(chips):
    arr, _ = chips
    rendered = arr[-1:]
    assert np.abs(dlib_torch.descriptors(rendered) - _dlib_descriptors(rendered)).max() <= TOL


def test_batch_equals_singles(chips):
    arr, _ = chips
    batch = dlib_torch.descriptors(arr)
    singles = np.concatenate([dlib_torch.descriptors(c[None]) for c in arr])
    assert np.abs(batch - singles).max() <= 1e-5
    # a single (150,150,3) chip is accepted too
    assert np.allclose(dlib_torch.descriptors(arr[0]), singles[:1], atol=1e-6)


def test_rejects_wrong_size():
    with pytest.raises(ValueError):
        dlib_torch.descriptors(np.zeros((2, 100, 100, 3), np.uint8))
