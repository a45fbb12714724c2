#!/usr/bin/env bash
# Set up (if needed: scripts/setup.sh installs the docs extra) and build the documentation
# site from docs/ into site/ in strict mode: a broken link, a missing page or an unresolved API
# reference fails the build.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export NO_MKDOCS_2_WARNING=1
exec .venv/bin/mkdocs build --strict --site-dir site "$@"
