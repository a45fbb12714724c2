#!/usr/bin/env bash
# Set up (if needed) and run the linter and the whole test suite.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
# The OpenIGTLink tests build the reference library's example programs (g++) and run them in a
# loopback-only network namespace (ip): install Debian's libopenigtlink-dev and
# openigtlink-examples when running as root and anything is missing.
if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1 \
   && ! { [ -d /usr/include/openigtlink ] && [ -d /usr/share/doc/openigtlink-examples/examples ] \
          && command -v g++ >/dev/null 2>&1 && command -v ip >/dev/null 2>&1; }; then
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libopenigtlink-dev openigtlink-examples g++ \
    iproute2 >/dev/null
fi
.venv/bin/ruff check .
.venv/bin/python -m pytest -q "$@"
