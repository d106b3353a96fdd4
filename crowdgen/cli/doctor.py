"""``crowdgen doctor``: the state of every model, cache and shipped data file.

Exit 0 only when all are usable; otherwise each problem is printed with its fix and the
exit code is 1. Builds the face model first when the cache holds none (~10 s), since
every other check needs it.
"""
from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

from crowdgen.datacheck import DataCheck
from crowdgen.errors import CrowdgenError
from crowdgen.face.build import cache_dir
from crowdgen.face.derived import derived_dir
from crowdgen.face.model import default_model_path, load_face_model
from crowdgen.face.signature import SIGNATURE_PATH, load_signature, mismatch
from crowdgen.impression import DEFAULT_MODEL_PATH, load_default_model
from crowdgen.impression import dlib_models
from crowdgen.impression.ensemble import POPULATION_PATH, load_ensemble
from crowdgen.synthesis.api import data_checks
from crowdgen.validation.model import DEFAULT_PATH as VALIDATOR_PATH, load_validator


def _guard(name: str, path, fix: str, probe) -> DataCheck:
    try:
        detail = probe()
    except CrowdgenError as exc:
        return DataCheck(name, str(path), False, exc.message, fix)
    except OSError as exc:
        return DataCheck(name, str(path), False, exc.strerror or str(exc), fix)
    return DataCheck(name, f"{path}{f' ({detail})' if detail else ''}", True)


def _writable(folder: Path) -> str:
    folder.mkdir(parents=True, exist_ok=True)
    with tempfile.NamedTemporaryFile(dir=folder, prefix=".doctor-"):
        pass
    return "writable"


def run_checks(progress=None) -> list[DataCheck]:
    """Every check, in the order a problem upstream explains the ones after it."""
    checks = [_guard("face-model signature", SIGNATURE_PATH, "git checkout -- crowdgen/data/face_model_signature.json",
                     lambda: load_signature().id)]
    model_path = default_model_path()
    built_now = not model_path.exists()
    try:
        model = load_face_model(progress=progress)
    except CrowdgenError as exc:
        return checks + [DataCheck("face model", str(model_path), False, exc.message, "crowdgen model build --force")]
    why = mismatch(model)
    checks.append(DataCheck("face model", f"{model_path}{' (built now)' if built_now else ''}", not why,
                            f"it does not match the shipped signature: {why}" if why else "",
                            "crowdgen model build --force; if it persists, report this output"))
    checks.append(_guard("cache folder", cache_dir(), "make it writable or set CROWDGEN_CACHE_DIR",
                         lambda: _writable(derived_dir())))
    checks.append(_guard("impression model", DEFAULT_MODEL_PATH, "git checkout -- crowdgen/data/impression_model.npz",
                         lambda: f"{len(load_default_model().types)} types"))
    checks.append(_guard("impression ensemble", POPULATION_PATH, "python scripts/build_impression_ensemble.py",
                         lambda: f"members {', '.join(load_ensemble().names)}"))
    checks.append(_guard("impression validator", VALIDATOR_PATH,
                         "git checkout -- crowdgen/data/impression_validator.npz",
                         lambda: f"{len(load_validator().types)} types"))
    for name in (dlib_models.PREDICTOR_5, dlib_models.PREDICTOR_68, dlib_models.RESNET):
        checks.append(_guard(f"dlib {name.split('.')[0]}", "face_recognition_models",
                             "bash scripts/setup.sh (installs face-recognition-models)",
                             lambda n=name: str(dlib_models.model_path(n))))
    checks.extend(data_checks(model))
    return checks


def cmd_doctor(args) -> int:
    checks = run_checks(progress=None if args.json else (lambda msg: print(f"[doctor] {msg}")))
    bad = [c for c in checks if not c.ok]
    if args.json:
        print(json.dumps({"ok": not bad, "checks": [c.to_dict() for c in checks],
                          "cache_dir": str(cache_dir()), "pid": os.getpid()}, indent=1))
    else:
        for c in checks:
            print(f"  {'ok ' if c.ok else 'BAD'}  {c.name:44s} {c.path}")
            if not c.ok:
                print(f"       problem: {c.problem}")
                if c.effect:
                    print(f"       effect:  {c.effect}")
                print(f"       fix:     {c.fix}")
        print(f"{len(checks) - len(bad)}/{len(checks)} usable" + ("" if not bad else "; see the fixes above"))
    return 1 if bad else 0


def register(sub) -> None:
    doctor = sub.add_parser("doctor", help="check every model, cache and shipped data file (exit 0: all usable)")
    doctor.add_argument("--json", action="store_true", help="print the checks as JSON")
    doctor.set_defaults(func=cmd_doctor)
