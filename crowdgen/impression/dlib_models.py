"""Lazily loaded, cached dlib models from the ``face_recognition_models`` package.

The package's ``__init__`` imports ``pkg_resources`` (absent with setuptools 82+),
so its data files are located through :func:`importlib.util.find_spec` without
importing it.  Licences: the 5-point predictor, the ResNet descriptor and the
HOG detector are public domain; the 68-point predictor is trained on iBUG 300-W,
whose terms exclude commercial use (renders use projected mesh landmarks instead).
"""
from __future__ import annotations

import functools
import importlib.util
from pathlib import Path

from crowdgen.errors import AssetError

PREDICTOR_5 = "shape_predictor_5_face_landmarks.dat"
PREDICTOR_68 = "shape_predictor_68_face_landmarks.dat"
RESNET = "dlib_face_recognition_resnet_model_v1.dat"


def _dlib():
    try:
        import dlib  # noqa: PLC0415 - heavy optional import
    except ImportError as exc:  # pragma: no cover - dependency missing
        raise AssetError("dlib is not installed", hint="pip install dlib-bin==20.0.1") from exc
    return dlib


@functools.lru_cache(maxsize=None)
def models_dir() -> Path:
    """Folder holding the ``.dat`` files of ``face_recognition_models``."""
    spec = importlib.util.find_spec("face_recognition_models")
    if spec is None or not spec.submodule_search_locations:
        raise AssetError("package face_recognition_models is not installed",
                         hint="pip install face-recognition-models==0.3.0")
    return Path(list(spec.submodule_search_locations)[0]) / "models"


def model_path(name: str) -> Path:
    """Path of one model file; :class:`AssetError` naming it if missing."""
    path = models_dir() / name
    if not path.is_file():
        raise AssetError(f"dlib model file {name} not found", where=str(path),
                         hint="reinstall face-recognition-models==0.3.0")
    return path


@functools.lru_cache(maxsize=None)
def detector():
    """dlib's HOG frontal face detector."""
    return _dlib().get_frontal_face_detector()


@functools.lru_cache(maxsize=None)
def shape_predictor_5():
    """5-point (eye corners, nose base) shape predictor."""
    return _dlib().shape_predictor(str(model_path(PREDICTOR_5)))


@functools.lru_cache(maxsize=None)
def shape_predictor_68():
    """68-point iBUG shape predictor (non-commercial training data)."""
    return _dlib().shape_predictor(str(model_path(PREDICTOR_68)))


@functools.lru_cache(maxsize=None)
def face_encoder():
    """ResNet face descriptor (128-D)."""
    return _dlib().face_recognition_model_v1(str(model_path(RESNET)))
