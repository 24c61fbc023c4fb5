#!/usr/bin/env bash
# One command from a fresh machine to a LeRobot dataset made from the bundled example:
#   1. Debian packages open3d / video encoding need (skipped when present),
#   2. the Python 3.12 environment from uv.lock into .venv (uv's cache makes a re-run or a fresh
#      clone take seconds; a stamp keyed on the dependency files skips even that when unchanged),
#      with the optional `ray` extra for `--engine ray` (docs/ray.md), whose tests start a real local
#      cluster (it adds ~7 s to a fresh set-up and ~250 MB to .venv),
#      with its bytecode compiled once here: where PYTHONDONTWRITEBYTECODE is set (as on CI and
#      in many containers) every `import lerobot` would otherwise compile torch and lerobot anew,
#      in every command and every worker (see docs/throughput.md),
#   3. the MediaPipe hand-landmarker bundle (built from the official mediapipe 0.10.21 wheel, sha256-checked),
#   4. the main job on examples/raw (skip with --no-example).
set -euo pipefail
cd "$(dirname "$0")/.."

RUN_EXAMPLE=1
for arg in "$@"; do
  case "$arg" in
    --no-example) RUN_EXAMPLE=0 ;;
    *) echo "usage: scripts/setup.sh [--no-example]" >&2; exit 2 ;;
  esac
done

log() { echo "[setup] $*"; }

# 1. System packages ---------------------------------------------------------------------------
APT_PACKAGES=(libusb-1.0-0 libgl1 libgomp1 ffmpeg)
missing=()
for pkg in "${APT_PACKAGES[@]}"; do
  dpkg -s "$pkg" >/dev/null 2>&1 || missing+=("$pkg")
done
if [ ${#missing[@]} -gt 0 ]; then
  log "installing Debian packages: ${missing[*]}"
  SUDO=""; [ "$(id -u)" -eq 0 ] || SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi

# 2. Python environment ------------------------------------------------------------------------
PY=python3
if ! "$PY" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 12))' 2>/dev/null; then
  if command -v python3.12 >/dev/null; then PY=python3.12; else
    echo "[setup] Python 3.12 is required (lerobot >= 0.5 needs it); .python-version asks pyenv for it" >&2; exit 1
  fi
fi
if ! "$PY" -m uv --version >/dev/null 2>&1; then
  log "installing uv"
  "$PY" -m pip install -q "uv>=0.13,<0.14"
fi
# "bytecode" in the key: environments synced before bytecode was compiled here are synced once more.
STAMP_KEY=$( (cat pyproject.toml uv.lock .python-version; echo bytecode) | sha256sum | cut -c1-16)
if [ -f .venv/.ved-data-stamp ] && [ "$(cat .venv/.ved-data-stamp)" = "$STAMP_KEY" ] && [ -x .venv/bin/ved-data ]; then
  log "environment up to date (.venv, key $STAMP_KEY)"
else
  log "syncing .venv from uv.lock (key $STAMP_KEY; uv's cache makes this fast after the first time)"
  start=$(date +%s)
  "$PY" -m uv sync --frozen --python "$PY" --quiet --compile-bytecode --extra ray
  echo "$STAMP_KEY" > .venv/.ved-data-stamp
  log "environment ready in $(( $(date +%s) - start )) s"
fi

# 3. Hand-landmarker model bundle --------------------------------------------------------------
.venv/bin/python -m ved_data.perception.hand_model install

# 4. The main job on the bundled example ------------------------------------------------------
if [ "$RUN_EXAMPLE" -eq 1 ]; then
  .venv/bin/ved-data ingest examples/raw --task pour_balls --workspace ved-work
  .venv/bin/ved-data canonicalize --cer gripper --workspace ved-work
fi
