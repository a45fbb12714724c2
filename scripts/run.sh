#!/usr/bin/env bash
# Set up (if needed) and run the main job on the shipped default.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
exec .venv/bin/needle-ompl force needle_ompl/examples/three_segments.json "$@"
