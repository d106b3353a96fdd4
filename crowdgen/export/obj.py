"""Wavefront OBJ export: ``stem.obj`` + ``stem.mtl`` + one PNG per textured part."""
from __future__ import annotations

import io
import os
import re
from pathlib import Path
from typing import Sequence

import numpy as np

from crowdgen.errors import CrowdgenError
from crowdgen.fileio import png_bytes, write_atomic
from crowdgen.mesh.part import ROUGHNESS, MeshPart, part_name

#: Roughness written as the MTL PBR extension (``Pr``); matches the glTF export.
_SAFE_STEM = re.compile(r"[A-Za-z0-9._-]+")


def check_stem(stem: str) -> str:
    """A file stem without directories or spaces (MTL paths cannot quote them)."""
    if not isinstance(stem, str) or not _SAFE_STEM.fullmatch(stem) or stem.startswith("."):
        raise CrowdgenError(f"invalid export name {stem!r}",
                            hint="use letters, digits, '.', '_' or '-' only, with no directory part")
    return stem


def _rows(buffer: io.StringIO, fmt: str, array: np.ndarray) -> None:
    if len(array):
        np.savetxt(buffer, array, fmt=fmt)


def obj_text(parts: Sequence[MeshPart], mtl_name: str, name_prefix: str | None = None) -> str:
    """OBJ text of ``parts``: one object and ``usemtl`` group per part, faces as v/vt/vn."""
    out = io.StringIO()
    out.write("# crowdgen face export: metres, Y up, face toward +Z\n")
    out.write(f"mtllib {mtl_name}\n")
    offset = 0
    for part in parts:
        name = part_name(part, name_prefix)
        out.write(f"o {name}\n")
        _rows(out, "v %.6f %.6f %.6f", part.positions)
        _rows(out, "vt %.6f %.6f", part.uv)
        _rows(out, "vn %.6f %.6f %.6f", part.normals)
        out.write(f"usemtl {name}\ns 1\n")
        # position, UV and normal share one index per vertex
        index = np.repeat(part.triangles + (offset + 1), 3, axis=1)
        _rows(out, "f %d/%d/%d %d/%d/%d %d/%d/%d", index)
        offset += part.n_vertices
    return out.getvalue()


def mtl_text(parts: Sequence[MeshPart], textures: dict[str, str], name_prefix: str | None = None) -> str:
    """MTL text: one material per part; ``textures`` maps part names to image file names."""
    lines = ["# crowdgen face export materials"]
    for part in parts:
        r, g, b = part.base_colour
        lines += [
            f"newmtl {part_name(part, name_prefix)}",
            "Ka 0.000000 0.000000 0.000000",
            f"Kd {r:.6f} {g:.6f} {b:.6f}",
            "Ks 0.040000 0.040000 0.040000",
            "Ns 100.000000",
            "d 1.000000",
            "illum 2",
            f"Pr {ROUGHNESS:.6f}",
            "Pm 0.000000",
        ]
        if part.name in textures:
            lines.append(f"map_Kd {textures[part.name]}")
        lines.append("")
    return "\n".join(lines)


def export_obj(parts: Sequence[MeshPart], directory: str | os.PathLike, stem: str,
               *, name_prefix: str | None = None) -> list[Path]:
    """Write ``stem.obj``, ``stem.mtl`` and ``stem_<part>.png`` into ``directory``.

    Each file is written atomically; images and MTL before the OBJ, so an OBJ
    on disk always has its materials. Returns the paths written, OBJ first.
    """
    check_stem(stem)
    directory = Path(directory)
    textures = {p.name: f"{stem}_{p.name}.png" for p in parts if p.texture is not None}
    images = [write_atomic(directory / textures[p.name], png_bytes(p.texture)) for p in parts if p.texture is not None]
    mtl = write_atomic(directory / f"{stem}.mtl", mtl_text(parts, textures, name_prefix).encode())
    obj = write_atomic(directory / f"{stem}.obj", obj_text(parts, mtl.name, name_prefix).encode())
    return [obj, mtl, *images]
