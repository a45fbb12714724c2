#!/usr/bin/env bash
# Set up (if needed) and run the main job on the shipped default.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
mkdir -p out
exec .venv/bin/needle-ompl plan scenes/default.yaml --time 10 --out out/plan.json "$@"
