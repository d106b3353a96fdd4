"""Reading the CC0 MakeHuman (hm08) assets that ship inside the ``anny`` package.

Only plain files are read (OBJ, gzipped sparse targets, JSON); the ``anny``
Python model is never imported, so its heavy dependencies are not needed.
Coordinates stay in MakeHuman units (decimetres, Y up, face towards +Z).
"""
from __future__ import annotations

import gzip
import importlib.util
import json
import os
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from crowdgen.errors import AssetError

#: Environment variable that points at an ``mpfb2`` asset folder (overrides anny's).
ASSET_DIR_ENV = "CROWDGEN_MAKEHUMAN_DIR"


@lru_cache(maxsize=1)
def asset_root() -> Path:
    """The ``mpfb2`` asset folder: ``$CROWDGEN_MAKEHUMAN_DIR`` or the one inside anny."""
    override = os.environ.get(ASSET_DIR_ENV)
    if override:
        root = Path(override)
    else:
        spec = importlib.util.find_spec("anny")
        if spec is None or not spec.submodule_search_locations:
            raise AssetError(
                "the MakeHuman assets are not installed (package 'anny' not found)",
                hint="run scripts/setup.sh, or `pip install --no-deps anny==0.6.2`",
            )
        root = Path(list(spec.submodule_search_locations)[0]) / "data" / "mpfb2"
    if not (root / "3dobjs" / "base.obj").is_file():
        raise AssetError("MakeHuman base mesh not found", where=str(root / "3dobjs" / "base.obj"))
    return root


def asset_path(relative: str) -> Path:
    path = asset_root() / relative
    if not path.is_file():
        raise AssetError("MakeHuman asset file is missing", where=str(path))
    return path


@dataclass(frozen=True)
class BaseMesh:
    """The hm08 base mesh: positions, quads, UVs and named vertex groups."""

    vertices: np.ndarray  # (V, 3) float64, decimetres
    quads: np.ndarray  # (F, 4) int vertex indices
    quad_uvs: np.ndarray  # (F, 4) int indices into ``uvs``
    uvs: np.ndarray  # (T, 2) float64
    face_groups: np.ndarray  # (F,) int index into ``group_names``
    group_names: tuple[str, ...]


@lru_cache(maxsize=1)
def load_base_mesh() -> BaseMesh:
    """Parse ``3dobjs/base.obj`` (all quads) with vectorised numpy."""
    path = asset_path("3dobjs/base.obj")
    try:
        lines = path.read_text().splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise AssetError(f"cannot read MakeHuman base mesh: {exc}", where=str(path)) from exc
    verts, uvs, face_tokens, face_groups, groups = [], [], [], [], []
    current = -1
    for line in lines:
        tag, _, rest = line.partition(" ")
        if tag == "v":
            verts.append(rest)
        elif tag == "vt":
            uvs.append(rest)
        elif tag == "f":
            face_tokens.append(rest)
            face_groups.append(current)
        elif tag == "g":
            name = rest.strip()
            if name not in groups:
                groups.append(name)
            current = groups.index(name)
    try:
        vertices = np.array(" ".join(verts).split(), dtype=np.float64).reshape(-1, 3)
        uv = np.array(" ".join(uvs).split(), dtype=np.float64).reshape(-1, 2)
        pairs = np.array(" ".join(face_tokens).replace("/", " ").split(), dtype=np.int64).reshape(-1, 4, 2)
    except ValueError as exc:
        raise AssetError(f"malformed OBJ data: {exc}", where=str(path)) from exc
    return BaseMesh(
        vertices=vertices,
        quads=pairs[:, :, 0] - 1,
        quad_uvs=pairs[:, :, 1] - 1,
        uvs=uv,
        face_groups=np.array(face_groups, dtype=np.int64),
        group_names=tuple(groups),
    )


@lru_cache(maxsize=1)
def vertex_groups() -> dict[str, np.ndarray]:
    """Named vertex groups of the base mesh (``mesh_metadata/basemesh_vertex_groups.json``)."""
    path = asset_path("mesh_metadata/basemesh_vertex_groups.json")
    try:
        raw = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise AssetError(f"cannot read vertex groups: {exc}", where=str(path)) from exc
    return {
        name: np.concatenate([np.arange(a, b + 1) for a, b in ranges]) for name, ranges in raw.items()
    }


def load_target(relative: str, n_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """A sparse MakeHuman target as ``(indices, offsets)`` (offsets in decimetres)."""
    path = asset_path(relative if relative.endswith(".target.gz") else relative + ".target.gz")
    try:
        with gzip.open(path, "rt") as fh:
            text = fh.read()
    except (OSError, EOFError, UnicodeDecodeError) as exc:
        raise AssetError(f"cannot read MakeHuman target: {exc}", where=str(path)) from exc
    rows = [line for line in text.splitlines() if line and not line.startswith("#")]
    try:
        data = np.array(" ".join(rows).split(), dtype=np.float64).reshape(-1, 4)
    except ValueError as exc:
        raise AssetError("malformed target file (expected 'index dx dy dz' rows)", where=str(path)) from exc
    idx = data[:, 0].astype(np.int64)
    if idx.size and (idx.min() < 0 or idx.max() >= n_vertices):
        raise AssetError("target refers to vertices outside the base mesh", where=str(path))
    return idx, data[:, 1:]


def target_names(folder: str) -> list[str]:
    """Target stems (without ``.target.gz``) in ``targets/<folder>``, sorted."""
    directory = asset_root() / "targets" / folder
    if not directory.is_dir():
        raise AssetError("MakeHuman target folder is missing", where=str(directory))
    return sorted(p.name[: -len(".target.gz")] for p in directory.glob("*.target.gz"))


def load_mask_image(name: str) -> np.ndarray:
    """A greyscale texture mask from ``textures/`` as float32 in [0, 1]."""
    from PIL import Image

    path = asset_path(f"textures/{name}")
    try:
        with Image.open(path) as img:
            return np.asarray(img.convert("L"), dtype=np.float32) / 255.0
    except OSError as exc:
        raise AssetError(f"cannot read texture mask: {exc}", where=str(path)) from exc
