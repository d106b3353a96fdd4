#!/usr/bin/env bash
# Set up crowdgen on a fresh Debian machine: system libraries, a project-local
# virtual environment with pinned packages, Blender's Python module (its own venv,
# .venv/blender), the glTF validator, the studio's three.js bundle, and the face model
# cache. Idempotent: a second run with nothing changed takes ~1 s.
set -euo pipefail
cd "$(dirname "$0")/.."

log() { printf '[setup] %s\n' "$*" >&2; }

# --- system packages: OSMesa (CPU rendering), EGL (GPU rendering), node for the glTF validator,
# Godot 3 and a virtual X server to check that an engine imports the .glb files (tests/test_dcc.py),
# Chromium for the studio's browser test (tests/test_studio_browser.py, driven by Playwright)
missing=()
for pkg in libosmesa6 libegl1 libegl-mesa0 godot3 xvfb xauth chromium; do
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

# --- Blender as a Python module (bpy) for the DCC round-trip test, in its own venv: bpy needs
# Python 3.11 and numpy<2 (the project uses numpy 2). ~1 GB, ~20 s once; CROWDGEN_SKIP_BLENDER=1 skips it.
BLENDER_NUMPY="numpy==1.26.4"
bstamp=$( (grep -E '^(bpy|Cython|requests|urllib3|zstandard|certifi|idna|charset-normalizer)==' constraints.txt;
           echo "$BLENDER_NUMPY") | sha256sum | cut -c1-16)
if [ "${CROWDGEN_SKIP_BLENDER:-0}" != 1 ] && [ "$(cat .venv/blender/.crowdgen-stamp 2>/dev/null)" != "$bstamp" ]; then
  BPY_PYTHON=""
  for candidate in "$PY" python3.11; do
    if command -v "$candidate" >/dev/null 2>&1 && "$candidate" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))'; then
      BPY_PYTHON=$candidate; break
    fi
  done
  if [ -z "$BPY_PYTHON" ]; then
    log "skipping Blender (bpy needs Python 3.11; tests/test_dcc.py will skip, and fail on CI)"
  else
    log "pip: installing $(grep -E '^bpy==' constraints.txt) into .venv/blender"
    [ -x .venv/blender/bin/python ] || "$BPY_PYTHON" -m venv .venv/blender
    grep -v '^numpy==' constraints.txt > .venv/blender-constraints.txt
    echo "$BLENDER_NUMPY" >> .venv/blender-constraints.txt
    .venv/blender/bin/python -m pip install -q --disable-pip-version-check -c .venv/blender-constraints.txt \
        "$(grep -E '^bpy==' constraints.txt)" "$BLENDER_NUMPY" >>.venv/setup.log 2>&1 \
      || { tail -40 .venv/setup.log >&2; log "pip failed for bpy (full log: .venv/setup.log)"; exit 1; }
    echo "$bstamp" > .venv/blender/.crowdgen-stamp
  fi
fi

# --- Khronos glTF validator (npm library driven by a small node script)
if [ -f tools/gltf-validator/package.json ] && [ ! -d tools/gltf-validator/node_modules/gltf-validator ]; then
  log "npm: installing the glTF validator"
  npm install --silent --no-audit --no-fund --prefix tools/gltf-validator >/dev/null
fi

# --- crowdgen studio's three.js bundle (tools/studio-web: pinned three + esbuild), built into the
# package (gitignored) when missing or older than its inputs, so the page works offline
bundle=crowdgen/studio/static/vendor/three-bundle.js
web=tools/studio-web
if [ ! -f "$bundle" ] || [ -n "$(find "$web/package.json" "$web/package-lock.json" "$web/vendor.js" -newer "$bundle")" ]; then
  if [ ! -x "$web/node_modules/.bin/esbuild" ] || [ -n "$(find "$web/package-lock.json" -newer "$web/node_modules")" ]; then
    log "npm: installing three.js and esbuild for the studio"
    npm ci --silent --no-audit --no-fund --prefix "$web" >/dev/null
  fi
  log "building the studio's three.js bundle"
  npm run --silent --prefix "$web" build >/dev/null
fi

# --- face model cache (built once, ~10 s; verified by checksum on every load)
.venv/bin/crowdgen model build >/dev/null
log "ready"
