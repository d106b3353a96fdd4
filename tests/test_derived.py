"""The disk cache of face-model-derived arrays (crowdgen.face.derived)."""
from __future__ import annotations

import os
import zipfile

import numpy as np
import pytest

from crowdgen import checked_npz
from crowdgen.face import derived
from damage import flip_byte


@pytest.fixture()
def derived_tmp(tmp_path, monkeypatch):
    folder = tmp_path / "derived"
    monkeypatch.setattr(derived, "derived_dir", lambda: folder)
    monkeypatch.delenv("CROWDGEN_DERIVED_CACHE", raising=False)
    return folder


def _counting(value):
    calls = []

    def compute():
        calls.append(1)
        return {"x": value}

    return compute, calls


def test_second_call_reads_the_file_and_returns_equal_arrays(model, derived_tmp):
    value = np.random.default_rng(0).standard_normal((50, 3))
    compute, calls = _counting(value)
    first = derived.cached_arrays(model, "probe", compute, params={"n": 50}, depends=(__name__,))
    second = derived.cached_arrays(model, "probe", compute, params={"n": 50}, depends=(__name__,))
    assert len(calls) == 1
    np.testing.assert_array_equal(first["x"], value)
    np.testing.assert_array_equal(second["x"], value)
    assert second["x"].dtype == value.dtype
    # other parameters are another entry
    derived.cached_arrays(model, "probe", compute, params={"n": 51}, depends=(__name__,))
    assert len(calls) == 2


def test_damaged_entry_is_recomputed_and_replaced(model, derived_tmp):
    compute, calls = _counting(np.arange(10.0))
    derived.cached_arrays(model, "probe", compute, depends=(__name__,))
    (path,) = derived_tmp.glob("probe-*.npz")
    flip_byte(path)
    out = derived.cached_arrays(model, "probe", compute, depends=(__name__,))
    assert len(calls) == 2
    np.testing.assert_array_equal(out["x"], np.arange(10.0))
    checked_npz.load_checked_npz(path, fmt=derived.DERIVED_FORMAT)  # replaced by a good file


def test_unwritable_cache_folder_still_returns_the_result(model, tmp_path, monkeypatch):
    blocker = tmp_path / "not_a_folder"
    blocker.write_text("a file where the cache folder would be")
    monkeypatch.setattr(derived, "derived_dir", lambda: blocker / "derived")
    compute, calls = _counting(np.ones(3))
    out = derived.cached_arrays(model, "probe", compute, depends=(__name__,))
    np.testing.assert_array_equal(out["x"], np.ones(3))


def test_disabled_by_environment(model, derived_tmp, monkeypatch):
    monkeypatch.setenv("CROWDGEN_DERIVED_CACHE", "0")
    compute, calls = _counting(np.ones(3))
    derived.cached_arrays(model, "probe", compute, depends=(__name__,))
    derived.cached_arrays(model, "probe", compute, depends=(__name__,))
    assert len(calls) == 2 and not derived_tmp.exists()


def test_failed_write_leaves_no_partial_file(tmp_path, monkeypatch):
    def full_disk(self, *a, **k):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(zipfile.ZipFile, "writestr", full_disk)
    with pytest.raises(OSError):
        checked_npz.save_checked_npz(tmp_path / "x.npz", {"a": np.ones(2)}, {"format": "t"})
    assert os.listdir(tmp_path) == []


def test_cached_eye_directions_equal_the_computed_ones(model, derived_tmp):
    """A real entry: the eyeball texel directions read back bit-identical (renders unchanged)."""
    from crowdgen.render import realism

    fresh = realism._eye_directions.__wrapped__(0, model)
    assert list(derived_tmp.glob("eye_texel_directions-*.npz"))
    again = realism._eye_directions.__wrapped__(0, model)
    for a, b in zip(fresh, again):
        np.testing.assert_array_equal(a, b)
        assert a.dtype == b.dtype
