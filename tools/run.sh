#!/usr/bin/env bash
# The main job: set up the venv (fast when done), then tools/demo_run.py: a 20 s real-time run of the simulator
# node recorded to bags/demo_<UTC time>/, a pinion-2 imbalance injected at 5 s and cleared at 15 s through the
# node's services, then a summary of the bag (counts, fault timeline, pinion-2 1X amplitude).
# Arguments go to tools/demo_run.py: --duration S --fault-at S --clear-at S --out-dir DIR --domain-id N --no-record
set -euo pipefail
REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$REPO"
bash tools/setup_venv.sh
# shellcheck disable=SC1091
source tools/ros_env.sh
mkdir -p bags
exec python tools/demo_run.py "$@"
