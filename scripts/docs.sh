#!/usr/bin/env bash
# Set up (if needed) and build the documentation site from docs/ into site/ in strict mode:
# a broken link, a missing page or an unresolved API reference fails the build.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
if ! .venv/bin/python -c "import mkdocs, material, mkdocstrings_handlers.python" 2>/dev/null; then
  .venv/bin/python -m pip install -q -e ".[test,docs]"
fi
exec .venv/bin/mkdocs build --strict --site-dir site "$@"
