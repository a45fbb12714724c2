#!/usr/bin/env bash
# Create .venv with needle-ompl, its test tools and the docs site's builder (MkDocs), compile
# and cache every kernel the commands run, and install Debian's chromium for the browser tests
# when running as root. Safe to run again: what is done already takes a second.
#
# The steps overlap: chromium installs in the background while uv installs the Python packages
# and `needle-ompl warm` compiles the kernels on every core; a failed background install still
# fails the script.
set -euo pipefail
cd "$(dirname "$0")/.."
apt_pid=""
if [ "$(id -u)" = 0 ] && ! command -v chromium >/dev/null 2>&1; then
  apt_log=$(mktemp)
  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium fonts-dejavu-core) \
    >"$apt_log" 2>&1 &
  apt_pid=$!
fi
if [ ! -x .venv/bin/python ]; then
  python3 -m venv .venv
fi
if [ ! -x .venv/bin/uv ]; then
  .venv/bin/python -m pip install -q --disable-pip-version-check uv
fi
.venv/bin/uv pip install --python .venv/bin/python -q -e ".[test,docs]"
# Compile again only when a source file changed since the last warm (numba's cache is keyed by
# each source file's time stamp).
stamp=.venv/.warm
if [ ! -f "$stamp" ] || [ -n "$(find needle_ompl planners costs scenes -name '*.py' -newer "$stamp" -print -quit)" ]; then
  .venv/bin/needle-ompl warm
  touch "$stamp"
fi
if [ -n "$apt_pid" ] && ! wait "$apt_pid"; then
  cat "$apt_log" >&2
  echo "setup: installing chromium failed (log above)" >&2
  exit 1
fi
