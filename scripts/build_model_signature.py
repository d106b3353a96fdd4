"""Write crowdgen/data/face_model_signature.json: the numerical identity of the face model.

Run it first after a deliberate change of the face model (build code, configuration or
MakeHuman assets), then rebuild every derived data file in the order docs/architecture.md
gives; they record the id written here. Refuses to replace a signature the model still
matches (pass --force to renumber anyway).

Usage: python scripts/build_model_signature.py [--force]
"""
from __future__ import annotations

import json
import re
import sys

from crowdgen.errors import AssetError
from crowdgen.face import load_face_model
from crowdgen.face.signature import SIGNATURE_PATH, compare, compute_signature, load_signature, signature_id


def main(argv: list[str]) -> int:
    model = load_face_model()
    sig = compute_signature(model)
    version = 1
    try:
        old = load_signature()
    except AssetError:
        old = None
    if old is not None:
        if not compare(sig, old) and "--force" not in argv:
            print(f"the face model matches the shipped signature {old.id}: nothing to do")
            return 0
        found = re.match(r"hm08-v(\d+)-", old.id)
        version = int(found.group(1)) + 1 if found else 1
    sig = type(sig)(signature_id(sig, version), sig.topology, sig.probe_theta, sig.probe_vertices, sig.probe_texels,
                    sig.appearance)
    SIGNATURE_PATH.write_text(json.dumps(sig.to_json(), separators=(",", ":")) + "\n")
    print(f"wrote {SIGNATURE_PATH} ({sig.id}); now rebuild the derived data files (docs/architecture.md)")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
