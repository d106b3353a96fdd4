"""Reading stages back: USD validation, baked skinning, the θ a blend-shape stage encodes."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from pxr import Usd, UsdGeom, UsdSkel, UsdValidation

from crowdgen.errors import CrowdgenError
from crowdgen.fileio import prim_name


def geometry_coefficients(path: str | os.PathLike, character: str) -> np.ndarray:
    """θ's geometry coefficients ``v`` (regions × components, flattened: θ's first half) of a
    character, read back from a blend-shape stage: every shape of the character's head meshes
    carries customData ``crowdgen = {coefficient: "r{r}_c{c:02d}", scale: ±s}`` (its offsets are
    ``scale`` SDs of that component), and ``v = Σ weight · scale`` over the coefficient's shapes."""
    stage = Usd.Stage.Open(str(path))
    root = stage.GetPrimAtPath(f"/World/Characters/{prim_name(character)}")
    if not root:
        raise CrowdgenError(f"no character {character!r} in the stage", where=str(path))
    scale, coefficient, weights = {}, {}, None
    for prim in Usd.PrimRange(root):
        if prim.IsA(UsdSkel.BlendShape):
            data = prim.GetCustomDataByKey("crowdgen") or {}
            if "coefficient" in data:
                coefficient[prim.GetName()], scale[prim.GetName()] = data["coefficient"], float(data["scale"])
        elif prim.IsA(UsdSkel.Animation) and UsdSkel.Animation(prim).GetBlendShapesAttr().HasValue():
            anim = UsdSkel.Animation(prim)
            weights = dict(zip(anim.GetBlendShapesAttr().Get(), anim.GetBlendShapeWeightsAttr().Get(0.0)))
    if weights is None or not coefficient:
        raise CrowdgenError(f"character {character!r} has no face blend shapes (a mesh-mode stage?)", where=str(path))
    rc = {shape: tuple(int(x) for x in name[1:].split("_c")) for shape, name in coefficient.items()}
    v = np.zeros((max(r for r, _ in rc.values()) + 1, max(c for _, c in rc.values()) + 1))
    for shape, w in weights.items():
        if shape not in rc:
            raise CrowdgenError(f"blend shape {shape!r} of {character!r} has no crowdgen:coefficient", where=str(path))
        v[rc[shape]] += float(w) * scale[shape]
    return v.ravel()


def baked_points(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Skinned points (metres, character-local) at time 0 of every skinned mesh of a stage,
    by prim path: ``UsdSkel.BakeSkinning`` on a freshly opened stage, never saved."""
    stage = Usd.Stage.Open(str(path))
    stage.SetEditTarget(stage.GetSessionLayer())
    roots = [p for p in stage.Traverse() if p.IsA(UsdSkel.Root)]
    meshes = [str(m.GetPath()) for r in roots for m in Usd.PrimRange(r) if m.IsA(UsdGeom.Mesh)]
    if not UsdSkel.BakeSkinning(stage.Traverse()):
        raise CrowdgenError("UsdSkel could not bake the stage's skinning", where=str(path))
    return {m: np.array(UsdGeom.Mesh(stage.GetPrimAtPath(m)).GetPointsAttr().Get(0.0), dtype=np.float64)
            for m in meshes}


def validate_usd(path: str | os.PathLike) -> list[str]:
    """Errors from the ``pxr.UsdValidation`` validators (those ``usdchecker`` runs) on a
    stage, as ``"validator: message (site)"`` strings; empty when the stage is clean.
    The usdz validators run on ``.usdz`` files only."""
    path = Path(path)
    if not path.is_file():
        raise CrowdgenError("no such USD file to validate", where=str(path))
    registry = UsdValidation.ValidationRegistry()
    names = [m.name for m in registry.GetAllValidatorMetadata()
             if not m.isSuite and (path.suffix == ".usdz" or "UsdzValidators" not in list(m.GetKeywords()))]
    validators = registry.GetOrLoadValidatorsByName(sorted(names))
    stage = Usd.Stage.Open(str(path))
    if stage is None:
        return [f"cannot open {path}"]
    context = UsdValidation.ValidationContext(list(validators))
    errors = []
    for error in context.Validate(stage):
        if error.GetType() == UsdValidation.ValidationErrorType.Error or \
                error.GetType() == UsdValidation.ValidationErrorType.Warn:
            sites = "; ".join(str(s.GetPrim().GetPath()) if s.IsPrim() else str(s.GetLayer().identifier
                                                                                  if s.GetLayer() else "")
                              for s in error.GetSites())
            errors.append(f"{error.GetValidator().GetMetadata().name if error.GetValidator() else '?'}: "
                          f"{error.GetMessage()} ({sites})")
    return sorted(errors)
