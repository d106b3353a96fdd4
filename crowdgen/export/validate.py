"""Check a glTF/GLB file with the Khronos glTF validator (npm ``gltf-validator``).

The validator is a JavaScript library; :func:`validate_glb` runs it through
node with the small script ``gltf_validate.mjs`` beside this module. It is
looked for in ``$CROWDGEN_GLTF_VALIDATOR_DIR`` (an ``npm install --prefix``
folder), by default ``<repo>/tools/gltf-validator``, whose ``package.json``
pins the version.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

from crowdgen.errors import CrowdgenError

SCRIPT = Path(__file__).with_name("gltf_validate.mjs")
DEFAULT_DIR = Path(__file__).resolve().parents[2] / "tools" / "gltf-validator"
ENV_DIR = "CROWDGEN_GLTF_VALIDATOR_DIR"
TIMEOUT_S = 120
#: The version tools/gltf-validator/package.json pins.
VALIDATOR_VERSION = "2.0.0-dev.3.10"


def validator_dir() -> Path:
    """The npm install folder that holds ``node_modules/gltf-validator``."""
    return Path(os.environ.get(ENV_DIR) or DEFAULT_DIR)


def _install_hint(folder: Path) -> str:
    package = "" if (folder / "package.json").is_file() else f" gltf-validator@{VALIDATOR_VERSION}"
    return (f"install Node.js (>= 18) and run `npm install --prefix {folder}{package}`, "
            f"or point {ENV_DIR} at a folder where it is installed")


def find_validator() -> tuple[str, Path]:
    """``(node executable, install folder)``; raises :class:`CrowdgenError` if either is missing."""
    folder = validator_dir()
    node = shutil.which("node")
    if node is None:
        raise CrowdgenError("node (Node.js) is not on PATH; it is needed to run the glTF validator",
                            hint=_install_hint(folder))
    if not (folder / "node_modules" / "gltf-validator" / "package.json").is_file():
        raise CrowdgenError("the Khronos glTF validator is not installed", where=str(folder),
                            hint=_install_hint(folder))
    return node, folder


def validator_available() -> bool:
    """Whether :func:`validate_glb` can run here."""
    try:
        find_validator()
    except CrowdgenError:
        return False
    return True


def validate_glb(path: str | os.PathLike) -> dict:
    """Validate a .glb (or .gltf) file and return the validator's report.

    The report is the validator's JSON with the counts of its ``issues`` block
    (``numErrors``, ``numWarnings``, ``numInfos``, ``numHints``) and its
    ``messages`` (each with ``code``, ``message``, ``severity`` 0 error … 3
    hint, ``pointer``) copied to the top level.
    """
    path = Path(path)
    if not path.is_file():
        raise CrowdgenError("no such file to validate", where=str(path))
    node, folder = find_validator()
    try:
        done = subprocess.run([node, str(SCRIPT), str(folder), str(path)], capture_output=True, text=True,
                              timeout=TIMEOUT_S, check=False)
    except subprocess.TimeoutExpired as exc:
        raise CrowdgenError(f"the glTF validator did not finish within {TIMEOUT_S} s", where=str(path)) from exc
    if done.returncode != 0:
        detail = done.stderr.strip().splitlines()[-1:] or [f"exit status {done.returncode}"]
        raise CrowdgenError(f"the glTF validator failed: {detail[0]}", where=str(path),
                            hint=_install_hint(folder) if done.returncode == 3 else None)
    try:
        report = json.loads(done.stdout)
    except json.JSONDecodeError as exc:
        raise CrowdgenError("the glTF validator printed no JSON report", where=str(path)) from exc
    issues = report.get("issues", {})
    for key in ("numErrors", "numWarnings", "numInfos", "numHints", "messages"):
        report[key] = issues.get(key, [] if key == "messages" else 0)
    return report
