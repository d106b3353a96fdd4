"""Fast tests of crowdgen.export: parts, OBJ and GLB files, the Khronos validator."""
from __future__ import annotations

import hashlib
import re

import numpy as np
import pytest
import trimesh

from crowdgen.errors import CrowdgenError
from crowdgen.export import MeshPart, export_glb, export_obj, face_parts, validate_glb
from crowdgen.export.validate import ENV_DIR, validator_available
from crowdgen.face import Face, Macro

needs_validator = pytest.mark.skipif(
    not validator_available(),
    reason="node or the Khronos glTF validator is not installed (npm install --prefix tools/gltf-validator)",
)
MODEL_KEYS = ("triangles", "triangle_uv", "uvs", "triangle_part", "eye_texture", "eye_uv_box")


def _digest(model) -> dict[str, str]:
    return {k: hashlib.sha256(np.ascontiguousarray(model.arrays[k]).tobytes()).hexdigest() for k in MODEL_KEYS}


@pytest.fixture(scope="module")
def exported(model, tmp_path_factory):
    """Parts of one face, exported once as OBJ and GLB; the model digest before export.

    ``model`` is the session fixture of conftest.py (the real default model).
    """
    before = _digest(model)
    face = Face(Macro(gender=1.0, age=0.6), attributes={"mouth-angles-up": 0.5})
    parts = face_parts(model, model.geometry(face), model.texture(face))
    directory = tmp_path_factory.mktemp("export")
    obj_files = export_obj(parts, directory, "face")
    glb = export_glb(parts, directory / "face.glb", name_prefix="char_001")
    return {"parts": parts, "dir": directory, "obj_files": obj_files, "glb": glb, "before": before}


def test_parts_are_metric_unit_normal_and_complete(model, exported):
    parts: list[MeshPart] = exported["parts"]
    assert [p.name for p in parts] == ["skin", "eyes", "teeth"]
    assert sum(len(p.triangles) for p in parts) == len(model.triangles)
    skin = parts[0]
    height = np.ptp(skin.positions[:, 1])
    assert 0.2 < height < 0.35, f"head height {height:.3f} m is not in metres"
    nose = skin.positions[:, 2].argmax()
    assert skin.normals[nose, 2] > 0.9  # the face looks toward +Z, normals point outward
    for p in parts:
        assert p.positions.shape == p.normals.shape == (p.n_vertices, 3)
        assert p.uv.shape == (p.n_vertices, 2)
        assert p.triangles.min() == 0 and p.triangles.max() == p.n_vertices - 1
        np.testing.assert_allclose(np.linalg.norm(p.normals, axis=1), 1.0, atol=1e-9)
        assert not p.positions.flags.writeable and not p.triangles.flags.writeable
    eyes = parts[1]
    assert eyes.uv.min() >= -1e-9 and eyes.uv.max() <= 1 + 1e-9  # remapped into the eye texture
    assert skin.texture.shape == (512, 512, 3) and eyes.texture.shape == (128, 128, 3)
    assert parts[2].texture is None and parts[2].base_colour != (1.0, 1.0, 1.0)


def test_export_does_not_modify_model(model, exported):
    assert _digest(model) == exported["before"]


def test_wrong_vertex_count_is_rejected(model):
    with pytest.raises(CrowdgenError, match="vertices must have shape"):
        face_parts(model, np.zeros((10, 3)), model.texture(Face()))


def test_obj_round_trip(exported):
    obj, mtl, *images = exported["obj_files"]
    assert obj.name == "face.obj" and mtl.name == "face.mtl"
    scene = trimesh.load(obj, process=False)
    for part in exported["parts"]:
        mesh = scene.geometry[part.name]
        np.testing.assert_allclose(mesh.vertices, part.positions, atol=1e-6)
        assert len(mesh.faces) == len(part.triangles)
        np.testing.assert_array_equal(mesh.faces, part.triangles)
        np.testing.assert_allclose(mesh.visual.uv, part.uv, atol=1e-6)
        textured = getattr(mesh.visual.material, "image", None) is not None
        assert textured == (part.texture is not None)
    text = obj.read_text()
    assert re.findall(r"^usemtl (\S+)$", text, re.M) == ["skin", "eyes", "teeth"]
    assert "mtllib face.mtl" in text


def test_mtl_references_existing_pngs(exported):
    directory = exported["dir"]
    maps = re.findall(r"^map_Kd (\S+)$", (directory / "face.mtl").read_text(), re.M)
    assert maps == ["face_skin.png", "face_eyes.png"]  # relative, beside the MTL
    for name in maps:
        assert (directory / name).is_file()
    assert sorted(p.name for p in exported["obj_files"][2:]) == sorted(maps)
    assert not list(directory.glob(".*.tmp"))  # atomic writes leave no temporaries


def test_invalid_stem_is_rejected(exported, tmp_path):
    for stem in ("../face", "a face", "", ".hidden"):
        with pytest.raises(CrowdgenError, match="invalid export name"):
            export_obj(exported["parts"], tmp_path, stem)


def test_glb_loads_with_three_textured_meshes(exported):
    scene = trimesh.load(exported["glb"])
    assert sorted(scene.geometry) == ["char_001_eyes", "char_001_skin", "char_001_teeth"]
    assert sorted(scene.graph.nodes_geometry) == sorted(scene.geometry)
    for part in exported["parts"]:
        mesh = scene.geometry[f"char_001_{part.name}"]
        assert len(mesh.faces) == len(part.triangles)
        np.testing.assert_allclose(mesh.vertices, part.positions, atol=1e-6)  # float32 in the file
        np.testing.assert_allclose(np.linalg.norm(mesh.vertex_normals, axis=1), 1.0, atol=1e-5)
        material = mesh.visual.material
        assert material.metallicFactor == 0.0 and material.roughnessFactor == pytest.approx(part.roughness)
        texture = material.baseColorTexture
        if part.texture is None:
            assert texture is None
        else:
            assert texture.size == part.texture.shape[1::-1]
            np.testing.assert_array_equal(np.asarray(texture.convert("RGB")), part.texture)


@needs_validator
def test_khronos_validator_accepts_glb(exported):
    report = validate_glb(exported["glb"])
    assert report["numErrors"] == 0, report["messages"]
    assert report["numWarnings"] == 0, report["messages"]
    assert report["info"]["totalTriangleCount"] == sum(len(p.triangles) for p in exported["parts"])


@needs_validator
def test_khronos_validator_reports_broken_file(tmp_path):
    broken = tmp_path / "broken.glb"
    broken.write_bytes(b"glTF\x02\x00\x00\x00" + b"\x00" * 12)
    assert validate_glb(broken)["numErrors"] > 0


def test_missing_validator_names_install_command(exported, tmp_path, monkeypatch):
    monkeypatch.setenv(ENV_DIR, str(tmp_path / "nowhere"))
    with pytest.raises(CrowdgenError, match="npm install --prefix"):
        validate_glb(exported["glb"])
