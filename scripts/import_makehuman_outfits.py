"""Import MakeHuman's CC0 outfits and shoes (``.obj`` + ``.mhclo``) into ``crowdgen/data/outfits.npz``.

Each garment keeps what fitting it to any hm08 body needs (MakeHuman's proxy rule, see
``crowdgen.body.outfits``): per garment vertex three base-mesh vertices, their weights and an
offset; the three reference distances that scale the offsets; the garment's own UVs and faces
(quads split into triangles); and the body vertices it hides (``delete_verts``). The asset
files are CC0 (``../shared/assets/makehuman_cc0``, MakeHuman's ``makehuman-assets``), and so is
the output. The garment images are not in that copy; crowdgen paints its own.

Usage: .venv/bin/python scripts/import_makehuman_outfits.py [--assets DIR] [--out FILE]
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from crowdgen.body import assets as body_assets  # noqa: E402
from crowdgen.body import model as body_model  # noqa: E402
from crowdgen.body import outfits  # noqa: E402
from crowdgen.face import assets as face_assets  # noqa: E402
from crowdgen.checked_npz import save_checked_npz  # noqa: E402

DEFAULT_ASSETS = ROOT.parent / "shared" / "assets" / "makehuman_cc0" / "clothes"
SOURCE_COMMIT = "8cf9645b975a98eea056b140df11a1d278da0d10"


def read_obj(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(vertices (N, 3), uvs (T, 2), triangles (F, 3), triangle uv indices (F, 3)); polygons fanned."""
    verts, uvs, tris, tri_uv = [], [], [], []
    for line in path.read_text().splitlines():
        tag, _, rest = line.partition(" ")
        if tag == "v":
            verts.append([float(x) for x in rest.split()[:3]])
        elif tag == "vt":
            uvs.append([float(x) for x in rest.split()[:2]])
        elif tag == "f":
            corners = [c.split("/") for c in rest.split()]
            v = [int(c[0]) - 1 for c in corners]
            t = [int(c[1]) - 1 if len(c) > 1 and c[1] else 0 for c in corners]
            for k in range(1, len(v) - 1):
                tris.append([v[0], v[k], v[k + 1]])
                tri_uv.append([t[0], t[k], t[k + 1]])
    return (np.array(verts, np.float64), np.array(uvs, np.float64), np.array(tris, np.int32),
            np.array(tri_uv, np.int32))


def read_mhclo(path: Path) -> dict:
    """The fitting data of a ``.mhclo``: refs (N, 3), weights (N, 3), offsets (N, 3), the x/y/z
    scale references (3, 3: vertex A, vertex B, length), hidden body vertices, the obj file name."""
    refs, weights, offsets, hidden = [], [], [], []
    scales = {}
    obj_file = None
    mode = "header"
    for raw in path.read_text().splitlines():
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        tokens = line.split()
        key = tokens[0]
        if key == "verts":
            mode = "verts"
            continue
        if key == "delete_verts":
            mode = "delete"
            continue
        if mode == "delete" and (key[0].isdigit() or key == "-"):
            i = 0
            while i < len(tokens):
                if i + 2 < len(tokens) and tokens[i + 1] == "-":
                    hidden.extend(range(int(tokens[i]), int(tokens[i + 2]) + 1))
                    i += 3
                else:
                    hidden.append(int(tokens[i]))
                    i += 1
            continue
        if mode == "verts" and key[0].isdigit():
            if len(tokens) == 9:
                refs.append([int(t) for t in tokens[:3]])
                weights.append([float(t) for t in tokens[3:6]])
                offsets.append([float(t) for t in tokens[6:9]])
            elif len(tokens) == 1:  # the vertex follows one base vertex exactly
                refs.append([int(tokens[0])] * 3)
                weights.append([1.0, 0.0, 0.0])
                offsets.append([0.0, 0.0, 0.0])
            else:
                raise ValueError(f"{path}: a vertex line has {len(tokens)} fields: {raw!r}")
            continue
        if key in ("x_scale", "y_scale", "z_scale"):
            scales[key[0]] = (float(tokens[1]), float(tokens[2]), float(tokens[3]))
        elif key == "obj_file":
            obj_file = tokens[1]
    if set(scales) != {"x", "y", "z"} or obj_file is None:
        raise ValueError(f"{path}: missing x/y/z_scale or obj_file")
    return {"refs": np.array(refs, np.int32), "weights": np.array(weights, np.float32),
            "offsets": np.array(offsets, np.float32),
            "scale": np.array([scales[a] for a in "xyz"], np.float64),
            "hidden": np.array(sorted(set(hidden)), np.int32), "obj_file": obj_file}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--assets", type=Path, default=DEFAULT_ASSETS, help="MakeHuman clothes folder")
    ap.add_argument("--out", type=Path, default=outfits.OUTFITS_PATH)
    args = ap.parse_args()
    # each hm08 vertex's limb by its strongest rig bone: trunk 0, arm 1, leg 2
    rig = body_assets.load_rig(body_model.RIG)
    n = len(face_assets.load_base_mesh().vertices)
    strongest = body_assets.load_weight_matrix(rig, n).argmax(axis=1)
    limb_of = {"thigh": 2, "calf": 2, "foot": 2, "ball": 2, "upperarm": 1, "lowerarm": 1, "hand": 1}
    limb = np.array([limb_of.get(j.split("_")[0], 0) for j in rig.joints])[strongest]
    arrays, garments = {}, []
    for name in outfits.OUTFIT_NAMES + outfits.SHOE_NAMES:
        fit = read_mhclo(args.assets / name / f"{name}.mhclo")
        verts, uvs, tris, tri_uv = read_obj(args.assets / name / fit["obj_file"])
        if len(verts) != len(fit["refs"]):
            raise ValueError(f"{name}: {len(verts)} obj vertices but {len(fit['refs'])} fitting lines")
        arrays.update({f"{name}/refs": fit["refs"], f"{name}/weights": fit["weights"],
                       f"{name}/offsets": fit["offsets"], f"{name}/scale": fit["scale"],
                       f"{name}/hidden": fit["hidden"], f"{name}/uv": uvs.astype(np.float32),
                       f"{name}/triangles": tris, f"{name}/triangle_uv": tri_uv,
                       f"{name}/piece_kind": outfits.piece_kinds(name, tris, tri_uv, fit["refs"], fit["offsets"],
                                                                 limb)})
        garments.append({"name": name, "vertices": len(verts), "triangles": len(tris),
                         "hidden_body_vertices": len(fit["hidden"])})
        print(f"  {name}: {len(verts)} vertices, {len(tris)} triangles, hides {len(fit['hidden'])} body vertices")
    meta = {"format": outfits.OUTFITS_FORMAT, "licence": "CC0 1.0",
            "source": f"makehumancommunity/makehuman-assets {SOURCE_COMMIT} (clothes/*: .obj + .mhclo)",
            "built_by": "scripts/import_makehuman_outfits.py", "garments": garments}
    save_checked_npz(args.out, arrays, meta)
    print(f"wrote {args.out} ({args.out.stat().st_size / 1e6:.1f} MB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
