#!/usr/bin/env bash
# The main job with a useful default (placeholder until the ROS node's run replaces it):
# set up the venv (fast when done), then a 2 s model run written to bags/quick_run.npz.
# Extra arguments are passed to `python -m compander_model simulate`.
set -euo pipefail
REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$REPO"
bash tools/setup_venv.sh
# shellcheck disable=SC1091
source tools/ros_env.sh
mkdir -p bags
exec python -m compander_model simulate --duration 2 --out bags/quick_run.npz "$@"
