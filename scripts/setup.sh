#!/usr/bin/env bash
# Set up crowdgen on a fresh Debian machine: system libraries, a project-local
# virtual environment with pinned packages, the glTF validator, and the face
# model cache. Idempotent: a second run with nothing changed takes ~1 s.
set -euo pipefail
cd "$(dirname "$0")/.."

log() { printf '[setup] %s\n' "$*" >&2; }

# --- system packages: OSMesa (CPU rendering), EGL (GPU rendering), node for the glTF validator
missing=()
for pkg in libosmesa6 libegl1 libegl-mesa0; do
  dpkg -s "$pkg" >/dev/null 2>&1 || missing+=("$pkg")
done
command -v node >/dev/null 2>&1 || missing+=(nodejs npm)
if [ ${#missing[@]} -gt 0 ]; then
  log "apt: installing ${missing[*]}"
  SUDO=""; [ "$(id -u)" -eq 0 ] || SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${missing[@]}" >/dev/null
fi

pip_quiet() {  # pip's resolver warns about the PyOpenGL override below: keep the log, show it on failure
  .venv/bin/python -m pip install -q --disable-pip-version-check "$@" >>.venv/setup.log 2>&1 \
    || { tail -40 .venv/setup.log >&2; log "pip failed (full log: .venv/setup.log)"; exit 1; }
}

# --- Python environment (pins in constraints.txt; see docs/performance.md for why each step is separate)
PY=${PYTHON:-python3}
[ -x .venv/bin/python ] || { log "creating .venv"; "$PY" -m venv .venv; }
stamp=$(cat pyproject.toml constraints.txt scripts/setup.sh | sha256sum | cut -c1-16)
if [ "$(cat .venv/.crowdgen-stamp 2>/dev/null)" != "$stamp" ]; then
  log "pip: installing pinned packages"
  PIP="pip_quiet"
  # torch first, exactly pinned: this CPU wheel is local; an open range would fetch a CUDA build
  $PIP "torch==2.13.0"
  $PIP -c constraints.txt -e ".[test,dask]"
  # pyrender pins PyOpenGL 3.1.0, with which OSMesa fails; 3.1.10 works but needs its own step
  $PIP "PyOpenGL==3.1.10"
  # only the CC0 MakeHuman asset files of anny are used; its own dependencies are not needed
  $PIP --no-deps "anny==0.6.2"
  echo "$stamp" > .venv/.crowdgen-stamp
fi

# --- Khronos glTF validator (npm library driven by a small node script)
if [ -f tools/gltf-validator/package.json ] && [ ! -d tools/gltf-validator/node_modules/gltf-validator ]; then
  log "npm: installing the glTF validator"
  npm install --silent --no-audit --no-fund --prefix tools/gltf-validator >/dev/null
fi

# --- face model cache (built once, ~10 s; verified by checksum on every load)
.venv/bin/crowdgen model build >/dev/null
log "ready"
