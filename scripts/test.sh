#!/usr/bin/env bash
# The test suite (what CI runs): real mediapipe, real open3d, real LeRobot datasets; no GPU needed.
set -euo pipefail
cd "$(dirname "$0")/.."
exec .venv/bin/python -m pytest "$@"
